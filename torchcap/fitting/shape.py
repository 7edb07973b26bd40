"""The self-adjusting model (the paper's concluding remarks): a subject's dimensions estimated from the sequence
itself, with no measurement (``[fit] shape = "estimate"``, ``torchcap capture --estimate-shape``).

Per row of a capture (:func:`capture_estimating_shape`):

1. a first guess: the first frame fitted with the nominal body, then with one factor on all its dimensions
   (:func:`fit_shape` with ``uniform``);
2. the first :attr:`ShapeConfig.track_frames` frames tracked with that guess;
3. among them, :attr:`ShapeConfig.frames` frames whose tracked postures spread furthest (:func:`spread_frames`):
   a bent limb tells its segments' lengths apart, a straight one only their sum;
4. every dimension fitted jointly with those frames' postures (:func:`fit_shape`): Adam over both, the capture's
   objective summed over the frames, the shape kept within anatomical bounds
   (:meth:`torchcap.bodies.shape.ShapeLayout.bounds`) and the postures within the joint limits;
5. the whole sequence tracked with the estimated body, as any capture is.

Nothing here reads a true posture or dimension (the guard test covers it): the hulls, silhouettes and
cameras are all it sees. The estimate is deterministic (seedless, and with PyTorch's deterministic kernels).
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, replace

import torch

from torchcap.errors import TorchcapError
from torchcap.fitting.config import FitConfig
from torchcap.fitting.objectives import get
from torchcap.fitting.optimiser import deterministic
from torchcap.fitting.targets import FitTargets, concat_targets


@dataclass(frozen=True)
class ShapeConfig:
    """Options of the shape estimate."""

    frames: int = 6
    """Frames fitted jointly with the shape, chosen for the spread of their tracked postures."""
    iterations: int = 300
    """Adam steps of the joint fit."""
    lr: float = 0.002
    """Adam step of the shape (m), decaying to a tenth of it over the steps; the postures' is the fit's ``lr``."""
    track_frames: int = 14
    """Frames tracked with the first guess, among which the joint fit's are chosen (0: all): a third of the walk
    covers half a stride, arms and legs both ways."""
    band_px: float = 0.5
    """The containment band of the joint fit (pixels, the improved objective's ``containment_band_px``): a
    silhouette holds the pixels whose centres the body covers, so its true outline lies half a pixel beyond its
    last pixel centres on average; without the band every width came out about a pixel thin."""
    containment_scale: float = 4.0
    """The joint fit's containment weight, times the objective's: the hull term pulls the surface out into the
    visual hull's excess. At 1x (with a refit in place of the re-track) the twelve subjects' trunks came out 16 mm
    too wide and 21 mm too deep on average (8 and 15 at 4x); on random subject 5, 4x took the widths' mean error
    from +8.9 to +1.5 mm and the lengths' median error from 6.3 to 2.8 mm."""

    def validate(self) -> None:
        if int(self.frames) < 1 or int(self.iterations) < 1 or int(self.track_frames) < 0:
            raise TorchcapError("shape_frames and shape_iterations must be at least 1, shape_track_frames 0 or more")
        if not self.lr > 0 or not self.containment_scale > 0:
            raise TorchcapError("shape_lr and the containment scale must be positive")


def spread_frames(body, poses: torch.Tensor, count: int, usable: torch.Tensor | None = None) -> list[int]:
    """``count`` frames of postures ``(T, P)`` far apart in pose (ascending): farthest-point sampling over the
    segment end points relative to the root, from the frame furthest from the mean pose; ``usable`` ``(T,)``
    booleans leaves out frames (empty hulls)."""
    usable = torch.ones(poses.shape[0], dtype=torch.bool) if usable is None else usable
    ids = usable.nonzero()[:, 0]
    if len(ids) == 0:
        return []
    with torch.no_grad():
        sk = body(poses[ids].to(torch.float64))
        rel = (sk.ends - poses[ids, None, 0:3].to(torch.float64)).reshape(len(ids), -1)  # (T', J * 3)
    chosen = [int((rel - rel.mean(0)).norm(dim=1).argmax())]
    nearest = (rel - rel[chosen[0]]).norm(dim=1)
    while len(chosen) < min(count, len(ids)):
        pick = int(nearest.argmax())
        chosen.append(pick)
        nearest = torch.minimum(nearest, (rel - rel[pick]).norm(dim=1))
    return sorted(int(ids[c]) for c in chosen)


@dataclass
class ShapeFit:
    """One row's estimate: its dimensions ``(S,)``, the postures ``(K, P)`` of its chosen frames and the final
    objective (the sum over them), and the Adam steps taken."""

    shape: torch.Tensor
    poses: torch.Tensor
    loss: float
    iterations: int


def fit_shape(body, targets: FitTargets, poses: torch.Tensor, config: FitConfig,
              settings: ShapeConfig = ShapeConfig(), uniform: bool = False) -> ShapeFit:
    """Fit one shape jointly with ``K`` postures ``(K, P)`` of one row (its ``K`` frames' ``targets``), from the
    body's own shape; deterministic. The objective is ``config``'s, summed over the frames. ``uniform``: one
    factor on every dimension (the body's proportions kept), for a single frame's first guess."""
    if not body.estimates_shape or body.shape_layout is None:
        raise TorchcapError(f"the {body.name} body cannot estimate its shape (it is not differentiable in it)")
    config = config.resolved(body.name)
    if not uniform:  # (the first guess stays strict: a body a little small is the safer start for tracking)
        config = replace(config, containment_band_px=max(config.containment_band_px, settings.band_px),
                         containment_weight=(config.containment_weight or 0.0) * settings.containment_scale)
    with deterministic():
        return _fit_shape(body, targets, poses, config, settings, uniform)


def _fit_shape(body, targets: FitTargets, poses: torch.Tensor, config: FitConfig, settings: ShapeConfig,
               uniform: bool) -> ShapeFit:
    dt = config.dtype
    layout = body.shape_layout
    lower, upper = (b.to(dt) for b in layout.bounds())
    frame_loss = get(config.objective).loss(body, targets, config)
    base = body.shape.to(dt)
    # the free variable: the shape in metres, or one factor on the body's (whose step is five times the metres')
    free = (torch.ones(1, dtype=dt) if uniform else base.clone()).requires_grad_(True)
    params = body.clamp(poses.to(torch.float64)).to(dt).requires_grad_(True)
    assert config.lr is not None
    opt = torch.optim.Adam([{"params": [params], "lr": config.lr},
                            {"params": [free], "lr": settings.lr * (5.0 if uniform else 1.0)}],
                           eps=config.adam_eps or 1e-8)
    if uniform:
        lower, upper = lower / base, upper / base
        lower, upper = lower.max().reshape(1), upper.min().reshape(1)
    n = int(settings.iterations)
    decay = torch.optim.lr_scheduler.LambdaLR(opt, [lambda k: 1.0, lambda k: 0.1 ** (k / max(1, n - 1))])
    limits = body.lower_limits.to(dt), body.upper_limits.to(dt)
    best, best_free, best_poses, steps = float("inf"), free.detach().clone(), params.detach().clone(), 0
    for _ in range(n):
        opt.zero_grad(set_to_none=True)
        shaped = body.with_shape((base * free if uniform else free).to(torch.float64))
        loss = frame_loss.with_body(shaped)(params).sum()
        value = float(loss.detach())
        if value < best:
            best, best_free, best_poses = value, free.detach().clone(), params.detach().clone()
        loss.backward()
        opt.step()
        decay.step()
        steps += 1
        with torch.no_grad():
            free.copy_(torch.maximum(torch.minimum(free, upper), lower))
            params.copy_(torch.maximum(torch.minimum(params, limits[1]), limits[0]))
    with torch.no_grad():
        final = float(frame_loss.with_body(body.with_shape((base * free if uniform else free).to(torch.float64)))
                      (params).sum())
    if final < best:
        best, best_free, best_poses = final, free.detach().clone(), params.detach().clone()
    out = base * best_free if uniform else best_free
    return ShapeFit(out.to(torch.float64), best_poses.to(torch.float64), best, steps)


@dataclass
class EstimatedCapture:
    """A capture with the shape estimated: per row its dimensions and the final tracking, plus what it took."""

    shapes: torch.Tensor  # (B, S) the estimates
    first_guess: torch.Tensor  # (B, S) the first frame's proportional guess
    poses: torch.Tensor  # (T, B, P) tracked with each row's estimated body
    objective_D: torch.Tensor  # (T, B)
    iterations: torch.Tensor  # (T, B) the final tracking's steps
    recoveries: torch.Tensor  # (T, B) the final tracking's
    hypotheses: torch.Tensor  # (T, B)
    chosen: list[list[int]]  # per row, the frames of the joint fit
    fit_ms: list[float]  # (T,) the final tracking's wall time per frame plus the estimate's spread evenly
    estimate_ms: float  # the first guess, its tracking and the joint fits, wall time
    timings: dict  # ms of each part: guess, guess_tracking, joint, tracking


def _row_frames(make_frames, b: int, count: int = 0):
    """The frames of row ``b`` alone, as a capture of one row takes them (the first ``count``; 0: all)."""
    frames = ((torch.zeros(1, dtype=torch.long), targets.select((rows == b).nonzero()[:, 0]))
              for rows, targets in make_frames() if bool((rows == b).any()))
    return itertools.islice(frames, count) if count else frames


def capture_estimating_shape(body, make_frames, heading, config: FitConfig = FitConfig(),
                             settings: ShapeConfig = ShapeConfig()) -> EstimatedCapture:
    """Capture ``B`` rows estimating each one's shape (module docstring): ``make_frames()`` yields every frame's
    ``(rows, targets)`` as :func:`torchcap.fitting.capture` takes them, and is called again for each pass;
    ``heading`` the initial heading (radians, or ``(B,)``)."""
    from torchcap.fitting.tracking import capture

    settings.validate()
    t0 = time.perf_counter()
    rows0, first = next(iter(make_frames()))
    n_rows = len(rows0)
    start = capture(body, [(rows0, first)], heading, config)
    guesses = body.shape.to(torch.float64)[None].repeat(n_rows, 1)
    for b in range(n_rows):
        if int(first.counts[b]) > 0:
            guesses[b] = fit_shape(body, first.select(torch.tensor([b])), start.poses[0, b:b + 1], config, settings,
                                   uniform=True).shape
    t1 = time.perf_counter()
    facing = [heading[b:b + 1] if isinstance(heading, torch.Tensor) else heading for b in range(n_rows)]
    shapes, chosen = guesses.clone(), []
    t_joint = 0.0
    for b in range(n_rows):
        guess = body.with_shape(guesses[b])
        frames = list(_row_frames(make_frames, b, settings.track_frames))  # (kept for the joint fit's frames)
        early = capture(guess, frames, facing[b], config).poses[:, 0]
        t2 = time.perf_counter()
        usable = ~torch.isnan(early).any(-1)
        picked = spread_frames(guess, early.nan_to_num(), settings.frames, usable)
        chosen.append(picked)
        kept = [t for t in picked if int(frames[t][1].counts[0]) > 0]
        if kept:
            shapes[b] = fit_shape(guess, concat_targets([frames[t][1] for t in kept]), early[kept], config,
                                  settings).shape
        t_joint += time.perf_counter() - t2
    t3 = time.perf_counter()
    results = [capture(body.with_shape(shapes[b]), _row_frames(make_frames, b), facing[b], config)
               for b in range(n_rows)]
    t4 = time.perf_counter()
    n_frames = max(r.poses.shape[0] for r in results)
    out = {"poses": torch.full((n_frames, n_rows, results[0].poses.shape[-1]), float("nan"), dtype=torch.float64),
           "D": torch.full((n_frames, n_rows), float("nan"), dtype=torch.float64),
           **{k: torch.zeros(n_frames, n_rows, dtype=torch.long) for k in ("iterations", "recoveries", "hypotheses")}}
    for b, r in enumerate(results):
        n = r.poses.shape[0]
        out["poses"][:n, b], out["D"][:n, b], out["iterations"][:n, b] = r.poses[:, 0], r.objective_D[:, 0], \
            r.iterations[:, 0]
        out["recoveries"][:n, b] = 0 if r.recoveries is None else r.recoveries[:, 0]
        out["hypotheses"][:n, b] = 1 if r.hypotheses is None else r.hypotheses[:, 0]
    estimate_ms = 1000 * (t3 - t0)
    tracking = [sum(r.fit_ms[t] for r in results if t < len(r.fit_ms)) for t in range(n_frames)]
    timings = {"guess": 1000 * (t1 - t0), "guess_tracking": 1000 * (t3 - t1 - t_joint), "joint": 1000 * t_joint,
               "tracking": 1000 * (t4 - t3)}
    return EstimatedCapture(shapes, guesses, out["poses"], out["D"], out["iterations"], out["recoveries"],
                            out["hypotheses"], chosen, [ms + estimate_ms / n_frames for ms in tracking], estimate_ms,
                            timings)
