"""Motion capture (section 3.5): track a sequence frame by frame, every row of a batch at once.

Two trackers (``FitConfig.tracking``): ``"hypotheses"`` (the default, :mod:`torchcap.fitting.hypotheses`)
keeps several postures per row and decides a path over the frames; ``"paper"`` is the paper's procedure,
described here. Frame 0 starts from the standing posture placed at the hull's centroid with the subject's initial
heading (and from the body's further first-frame starts); every later frame starts from the previous
frame's result. With ``predict`` a tracked frame is fitted, in the same batch, from the constant-velocity
prediction ``2 x[t-1] - x[t-2]`` too, and each row keeps the fit with the lower objective. Nothing here
ever sees a true posture.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import torch

from torchcap.errors import TorchcapError
from torchcap.fitting.config import FitConfig
from torchcap.fitting.hypotheses import Hypothesis, Tracked, track
from torchcap.fitting.optimiser import FitResult, fit_candidates
from torchcap.fitting.targets import FitTargets, hull_centroid


def _candidates(body, start: torch.Tensor, previous, before, config: FitConfig) -> torch.Tensor:
    """The ``(K, B, P)`` starts of one frame's fit: ``start``, with ``predict`` the constant-velocity
    prediction from the two previous results, and on the first frame the body's further starts
    (:meth:`~torchcap.bodies.base.Body.first_frame_starts`)."""
    out = [start]
    if previous is not None and before is not None and config.resolved(body.name).predict:
        out.append(body.clamp(2 * previous - before))
    if previous is None:
        out += body.first_frame_starts(start)
    return torch.stack(out)


def initial_posture(body, targets: FitTargets, heading) -> torch.Tensor:
    """The standard standing posture at each hull's centroid, facing ``heading`` (radians; one for every row,
    or a ``(B,)`` tensor, one per row): ``(B, P)``.

    The standing dummy's own boundary-like centroid (its surface samples' mean) is
    placed on the hull's centroid.
    """
    centre = hull_centroid(targets)
    headings = heading.tolist() if isinstance(heading, torch.Tensor) else [float(heading)] * centre.shape[0]
    samples = body.surface_samples(48)
    placed = {}
    for h in dict.fromkeys(headings):
        stand = body.standing_pose(heading=h)[None]
        sk = body(stand)
        pts = torch.einsum("bjck,jmk->bjmc", sk.frames, samples) + sk.starts[:, :, None]
        placed[h] = (stand, pts.reshape(-1, 3).mean(0))
    stand = torch.cat([placed[h][0] for h in headings])
    own = torch.stack([placed[h][1] for h in headings])
    poses = stand.clone()
    poses[:, 0:3] = poses[:, 0:3] + (centre - own)
    return poses


@dataclass
class CaptureResult:
    """Motion capture of ``T`` frames for ``B`` rows (NaN postures and D, 0 iterations, for the frames a row
    does not have: see :func:`capture`)."""

    poses: torch.Tensor  # (T, B, P)
    starts: torch.Tensor  # (T, B, P): the posture each frame's fit started from
    objective_D: torch.Tensor  # (T, B)
    iterations: torch.Tensor  # (T, B) steps of all the row's fits at the frame (its cost)
    fit_ms: list[float] = field(default_factory=list)  # (T,) wall time of each frame's batched fit
    recoveries: torch.Tensor | None = None  # (T, B) long: 1 where the chosen posture re-fitted a lost limb
    hypotheses: torch.Tensor | None = None  # (T, B) long: postures the row kept at the frame


def capture(body, frames, heading, config: FitConfig = FitConfig(), progress=None,
            previous: torch.Tensor | None = None, before: torch.Tensor | None = None,
            checkpoint=None) -> CaptureResult:
    """Track a sequence: ``frames`` yields the :class:`FitTargets` of frames 0, 1, ... (rows aligned).

    The rows may be sequences of different lengths (several motions in one batch): a frame is then yielded as
    ``(rows, targets)``, the ascending indices ``(R,)`` of the rows it holds, each among the rows of the frame
    before, and their targets. With the paper's and the axis objective a row's fit does not depend on the
    other rows of its batch: it is the same, to the last bit, as when fitted alone (tested; the sweeps batch
    motions on it). With the improved objective it may differ in the last bits.

    Args:
        frames: an iterable of per-frame targets (built from that frame's hulls and silhouettes only); the
            first frame holds every row unless ``previous`` is given.
        heading: the subject's initial heading (radians), the one prior the paper allows; a ``(B,)`` tensor
            gives one per row.
        progress: optional callable ``(frame_index, result: FitResult, fit_ms) -> None`` run after each
            frame (the command line writes each frame's result as soon as it exists); ``result`` holds the
            frame's rows only.
        checkpoint: optional callable ``() -> None`` run whenever every frame reported so far is final and the
            capture could go on from the last two alone (``previous``, ``before``): after every frame with
            ``tracking = "paper"``, after every decision (``window``) with ``"hypotheses"``.
        previous: ``(B, P)`` fitted postures of the frame before the first one yielded, to continue an
            interrupted capture; None starts from the standing posture (frame 0).
        before: the fitted postures of the frame before ``previous`` (for ``config.predict``).
    """
    if config.resolved(body.name).tracking == "hypotheses":
        return _capture_hypotheses(body, frames, heading, config, progress, previous, before, checkpoint)
    poses, starts, Ds, its, ms = [], [], [], [], []
    held = None if previous is None else torch.arange(previous.shape[0])  # the rows of the frame before
    lost: set[int] = set()  # rows whose last frame had an empty hull: searched afresh at their next hull
    for t, item in enumerate(frames):
        rows, targets = item if isinstance(item, tuple) else (None, item)
        if rows is None:
            rows = held if held is not None else torch.arange(targets.valid.shape[0])
        rows = torch.as_tensor(rows, dtype=torch.long)
        _check_rows(rows, held, targets.valid.shape[0])
        if previous is None:
            start = initial_posture(body, targets, heading[rows] if isinstance(heading, torch.Tensor) else heading)
            last = earlier = None
        else:
            last, earlier = previous[rows], None if before is None else before[rows]
            start = last
        t0 = time.perf_counter()
        again = [i for i, r in enumerate(rows.tolist()) if r in lost and int(targets.counts[i]) > 0]
        if last is None or not again:
            result = fit_candidates(body, _candidates(body, start, last, earlier, config), targets, config,
                                    first=last is None, prior=_prediction(body, last, earlier))
        else:
            result = _refind(body, start, last, earlier, targets, config, again)
            start = start.clone()
            start[again] = last[again]  # (the starts reported are the tracked ones)
        lost = {r for i, r in enumerate(rows.tolist()) if int(targets.counts[i]) == 0} | \
            (lost - set(rows.tolist()))
        ms.append(1000 * (time.perf_counter() - t0))
        size = len(rows) if previous is None else previous.shape[0]
        frame = {}
        for key, value in (("poses", result.poses), ("start", start), ("D", result.objective_D),
                           ("iterations", result.iterations)):
            frame[key] = torch.full((size,) + value.shape[1:], 0 if key == "iterations" else float("nan"),
                                    dtype=value.dtype).index_copy_(0, rows, value)
        starts.append(frame["start"])
        poses.append(frame["poses"])
        Ds.append(frame["D"])
        its.append(frame["iterations"])
        before, previous, held = previous, frame["poses"], rows
        if progress is not None:
            progress(t, result, ms[-1])
        if checkpoint is not None:
            checkpoint()
    if not poses:
        raise TorchcapError("capture got no frames")
    stacked = torch.stack(its)
    return CaptureResult(torch.stack(poses), torch.stack(starts), torch.stack(Ds), stacked, ms,
                         torch.zeros_like(stacked), torch.ones_like(stacked))


def _prediction(body, last: torch.Tensor | None, earlier: torch.Tensor | None) -> torch.Tensor | None:
    """``(B, P)`` the temporal prior's posture: the constant-velocity prediction, or the last posture at the second
    frame; None at the first."""
    if last is None:
        return None
    return last if earlier is None else body.clamp(2 * last - earlier)


def _refind(body, start: torch.Tensor, last: torch.Tensor, earlier, targets: FitTargets, config: FitConfig,
            again: list[int]) -> FitResult:
    """One tracked frame where the rows ``again`` (indices among the frame's) had an empty hull at their last
    frame: those are searched afresh as a first frame (the standing posture at the hull's centroid, facing as
    their last posture did), the others tracked as usual, in two batches."""
    n = start.shape[0]
    fresh = torch.tensor(again)
    keep = torch.tensor([i for i in range(n) if i not in set(again)], dtype=torch.long)
    found = fit_candidates(body, _candidates(body, initial_posture(body, targets.select(fresh),
                                                                   body.heading(last[fresh])), None, None, config),
                           targets.select(fresh), config, first=True)
    parts = [(fresh, found)]
    if len(keep):
        earlier_kept = None if earlier is None else earlier[keep]
        parts.append((keep, fit_candidates(body, _candidates(body, start[keep], last[keep], earlier_kept, config),
                                           targets.select(keep), config,
                                           prior=_prediction(body, last[keep], earlier_kept))))
    out = {}
    for key in ("poses", "objective_D", "iterations", "loss"):
        first = getattr(parts[0][1], key)
        merged = torch.zeros((n,) + first.shape[1:], dtype=first.dtype)
        for index, part in parts:
            merged[index] = getattr(part, key)
        out[key] = merged
    return FitResult(out["poses"], out["objective_D"], out["iterations"], out["loss"])


def _capture_hypotheses(body, frames, heading, config: FitConfig, progress, previous, before,
                        checkpoint) -> CaptureResult:
    """:func:`capture` with the multi-hypothesis tracker (:func:`torchcap.fitting.hypotheses.track`)."""
    config = config.resolved(body.name)
    size: list[int] = []  # the batch's rows, known at the first frame

    def checked():
        held = None if previous is None else torch.arange(previous.shape[0])
        for item in frames:
            rows, targets = item if isinstance(item, tuple) else (None, item)
            if rows is None:
                rows = held if held is not None else torch.arange(targets.valid.shape[0])
            rows = torch.as_tensor(rows, dtype=torch.long)
            _check_rows(rows, held, targets.valid.shape[0])
            if not size:
                size.append(len(rows) if previous is None else previous.shape[0])
            held = rows
            yield rows, targets

    def initial(targets, rows, facing=None):
        h = heading[torch.tensor(rows)] if isinstance(heading, torch.Tensor) else heading
        if facing:  # rows searched afresh face as they last did
            h = torch.tensor([facing.get(r, float(h[i]) if isinstance(h, torch.Tensor) else float(h))
                              for i, r in enumerate(rows)], dtype=torch.float64)
        start = initial_posture(body, targets, h)
        return _candidates(body, start, None, None, config)

    seeds = None
    if previous is not None:
        seeds = {r: Hypothesis(previous[r].to(torch.float64), None if before is None else before[r].to(torch.float64))
                 for r in range(previous.shape[0])}
    items = checked()
    first = next(items, None)
    if first is None:
        raise TorchcapError("capture got no frames")
    if config.direction == "both" and previous is None:
        return _both_directions(body, [first, *items], initial, config, size[0], progress, checkpoint)
    return _result(track(body, _chain(first, items), initial, config, size[0], progress, seeds, checkpoint))


def _result(out: Tracked) -> CaptureResult:
    return CaptureResult(torch.stack(out.poses), torch.stack(out.starts), torch.stack(out.D),
                         torch.stack(out.iterations), out.fit_ms, torch.stack(out.recoveries),
                         torch.stack(out.hypotheses))


def anchor_frame(frames: list[tuple[torch.Tensor, FitTargets]]) -> int:
    """The frame, among those that hold every row, whose hulls spread furthest from their vertical axis: the
    root mean square horizontal distance of the boundary centres from their centroid, over each row's median
    over those frames, averaged over the rows (limbs held away from the trunk are the least ambiguous)."""
    n = frames[0][0].shape[0]
    spans = []
    for rows, targets in frames:
        if len(rows) < n:
            break
        w = targets.valid.to(torch.float64)
        xy = targets.points[..., :2]
        centre = (xy * w[..., None]).sum(1) / w.sum(1, keepdim=True).clamp_min(1)
        spans.append((((xy - centre[:, None]) ** 2).sum(-1) * w).sum(1).div(w.sum(1).clamp_min(1)).sqrt())
    spread = torch.stack(spans)  # (T', B)
    return int((spread / spread.median(0).values.clamp_min(1e-9)).mean(1).argmax())


def _both_directions(body, frames: list, initial, config: FitConfig, size: int, progress,
                     checkpoint) -> CaptureResult:
    """Track forwards from :func:`anchor_frame` to the end, then backwards from it to frame 0 (seeded with the
    anchor's decided posture, the frame after it giving the reversed prediction); frames are reported in order
    once both passes are done."""
    anchor = anchor_frame(frames)
    ahead = track(body, frames[anchor:], initial, config, size)
    if anchor == 0:
        out = ahead
    else:
        after = ahead.poses[1] if len(ahead.poses) > 1 else None
        seeds = {r: Hypothesis(ahead.poses[0][r], None if after is None else after[r])
                 for r in frames[anchor][0].tolist()}
        back = track(body, [frames[t] for t in range(anchor - 1, -1, -1)], initial, config, size, seeds=seeds)
        out = Tracked(**{k: getattr(back, k)[::-1] + getattr(ahead, k) for k in Tracked.__dataclass_fields__})
    if progress is not None:
        for t, (rows, _) in enumerate(frames):
            progress(t, FitResult(out.poses[t][rows], out.D[t][rows], out.iterations[t][rows],
                                  torch.full((len(rows),), float("nan"), dtype=torch.float64),
                                  out.recoveries[t][rows], out.hypotheses[t][rows]), out.fit_ms[t])
    if checkpoint is not None:
        checkpoint()
    return _result(out)


def _chain(first, rest):
    yield first
    yield from rest


def _check_rows(rows: torch.Tensor, held: torch.Tensor | None, n_targets: int) -> None:
    """The rows ``(R,)`` of a frame of :func:`capture`: one per target row, ascending, all of the first frame's,
    and among the rows ``held`` by the frame before."""
    if len(rows) != n_targets:
        raise TorchcapError(f"a frame names {len(rows)} rows for {n_targets} rows of targets")
    if held is None and not torch.equal(rows, torch.arange(n_targets)):
        raise TorchcapError("the first frame of a capture must hold every row")
    if len(rows) and (bool((rows.diff() <= 0).any()) or held is not None and not bool(torch.isin(rows, held).all())):
        raise TorchcapError("a frame's rows must be ascending and among the rows of the frame before")
