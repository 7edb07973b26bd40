"""Motion capture (section 3.5): track a sequence frame by frame, every row of a batch at once.

Frame 0 starts from the standing posture placed at the hull's centroid with the subject's initial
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
from torchcap.fitting.optimiser import fit_candidates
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
    iterations: torch.Tensor  # (T, B)
    fit_ms: list[float] = field(default_factory=list)  # (T,) wall time of each frame's batched fit


def capture(body, frames, heading, config: FitConfig = FitConfig(), progress=None,
            previous: torch.Tensor | None = None, before: torch.Tensor | None = None) -> CaptureResult:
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
        previous: ``(B, P)`` fitted postures of the frame before the first one yielded, to continue an
            interrupted capture; None starts from the standing posture (frame 0).
        before: the fitted postures of the frame before ``previous`` (for ``config.predict``).
    """
    poses, starts, Ds, its, ms = [], [], [], [], []
    held = None if previous is None else torch.arange(previous.shape[0])  # the rows of the frame before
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
        result = fit_candidates(body, _candidates(body, start, last, earlier, config), targets, config,
                                first=last is None)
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
    if not poses:
        raise TorchcapError("capture got no frames")
    return CaptureResult(torch.stack(poses), torch.stack(starts), torch.stack(Ds), torch.stack(its), ms)


def _check_rows(rows: torch.Tensor, held: torch.Tensor | None, n_targets: int) -> None:
    """The rows ``(R,)`` of a frame of :func:`capture`: one per target row, ascending, all of the first frame's,
    and among the rows ``held`` by the frame before."""
    if len(rows) != n_targets:
        raise TorchcapError(f"a frame names {len(rows)} rows for {n_targets} rows of targets")
    if held is None and not torch.equal(rows, torch.arange(n_targets)):
        raise TorchcapError("the first frame of a capture must hold every row")
    if len(rows) and (bool((rows.diff() <= 0).any()) or held is not None and not bool(torch.isin(rows, held).all())):
        raise TorchcapError("a frame's rows must be ascending and among the rows of the frame before")
