"""Scoring candidate rigs: the cheap screen that ranks every generation (:func:`screen`), and the full evaluation
that confirms the finalists (:func:`full_config`: a sweep over the search motions with honest tracking, as
``capture`` tracks).

The screen renders a few frames of each search motion (:func:`screen_frame_ids`, spread over the motion), degrades
them by the plan's condition, carves them and fits each frame for :attr:`PlanConfig.screen_iterations` Adam steps
from the *true* posture of the frame before, every candidate's frames in one batch. Its score is the mean posture
error: how far the hull and silhouettes pull a fit away from the truth when tracking has gone well so far. It is
cheap because its frames are independent (no tracking) and short; how well it ranks rigs against the full
evaluation is measured by :func:`torchcap.planner.search.check_screen` (Spearman's rho, docs/planner.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from torchcap.cameras import Rig, RigBatch
from torchcap.planner.config import PlanConfig

#: Posture error (mm) charged for a frame whose hull is empty (a candidate that loses the subject).
LOST_MM = 1000.0
#: Candidates per screening batch: a fixed size, so a candidate's score does not depend on how many workers share
#: a generation (the improved objective's rows depend on their batch in the last bits).
CHUNK = 4


@dataclass
class ScreenResult:
    """Per candidate: the screen's mean posture error and the mean volume ratio of its hulls' largest components."""

    error_mm: torch.Tensor  # (N,)
    volume_ratio: torch.Tensor  # (N,)


def screen_frame_ids(length: int, count: int) -> list[int]:
    """``count`` frames spread evenly over frames ``1 .. length - 1`` of a motion (each is fitted from the true
    posture of the frame before it)."""
    if count >= length - 1:
        return list(range(1, length))
    step = (length - 1) / count
    return [1 + int(step * (i + 0.5)) for i in range(count)]


def _views(config: PlanConfig, body, rigs: list[Rig], motion: str):
    """Silhouettes ``(K*F, C, H, W)`` as segmented, the rigs as calibrated, the missing masks ``(K*F, C)``, the
    true postures ``(K*F, P)`` and the starts (the true postures of the frames before) of ``K`` candidates at the
    motion's screen frames (candidate-major)."""
    from torchcap import conditions
    from torchcap.motions import poses as motion_poses
    from torchcap.sweep.run import _renders_differently

    condition = config.condition_set
    poses = motion_poses(body, config.motion(motion))
    ids = screen_frame_ids(poses.shape[0], config.screen_frames)
    masks, given, missing = [], [], []
    for rig in rigs:
        per_frame = [rig] * len(ids)
        if _renders_differently(condition):
            seen = conditions.render(body, poses, ids, per_frame, condition, "plan")
        else:
            seen = body.render(poses[ids], rig)
        out = conditions.apply(seen, per_frame, condition, "plan", motion, ids)
        masks.append(out.masks)
        given += out.rigs
        missing.append(out.missing)
    k = len(rigs)
    return (torch.cat(masks), given, torch.cat(missing), poses[ids].repeat(k, 1),
            poses[[i - 1 for i in ids]].repeat(k, 1))


def screen(config: PlanConfig, rigs: list[Rig], body=None) -> ScreenResult:
    """The screen's score of each of ``rigs`` (``N``), fitted in batches of :data:`CHUNK` candidates."""
    errors, volumes = [], []
    for i in range(0, len(rigs), CHUNK):
        part = _screen_batch(config, rigs[i:i + CHUNK], body)
        errors.append(part.error_mm)
        volumes.append(part.volume_ratio)
    return ScreenResult(torch.cat(errors), torch.cat(volumes))


def _screen_batch(config: PlanConfig, rigs: list[Rig], body=None) -> ScreenResult:
    from torchcap.bodies import make
    from torchcap.carving.carve import carve
    from torchcap.carving.grid import VoxelGrid
    from torchcap.fitting import FitConfig, fit, make_targets
    from torchcap.fitting import objective as objective_spec

    body = make(config.body) if body is None else body
    grid = VoxelGrid.from_bounds(config.active, config.voxel_mm / 1000.0)
    # the screen's cost and its measured ranking (docs/planner.md) are those of this many Adam steps
    fit_config = FitConfig(objective=config.objective, max_iterations=config.screen_iterations, optimiser="adam")
    needs_silhouettes = objective_spec(config.objective).needs_silhouettes
    k = len(rigs)
    error = torch.zeros(k, dtype=torch.float64)
    volume = torch.zeros(k, dtype=torch.float64)
    for motion in config.motions:
        masks, given, missing, truth, starts = _views(config, body, rigs, motion)
        batch = RigBatch.stack(given, list(missing))
        hulls = [h.connected() for h in carve(masks, batch, [grid])]
        targets = (make_targets(hulls, masks, batch, list(range(len(hulls))), connected=False,
                                tolerance_px=config.condition_set.tolerance_px) if needs_silhouettes
                   else make_targets(hulls, connected=False))
        fitted = fit(body, starts, targets, fit_config).poses
        per_view = body.errors(truth, fitted)["posture_error_mm"].to(torch.float64)
        lost = torch.tensor([h.boundary_voxels == 0 for h in hulls])
        per_view = torch.where(lost, torch.full_like(per_view, LOST_MM), per_view)
        ratio = torch.tensor([h.volume_m3 for h in hulls], dtype=torch.float64) / body.true_volume(truth)
        error += per_view.reshape(k, -1).mean(1) / len(config.motions)
        volume += ratio.reshape(k, -1).mean(1) / len(config.motions)
    return ScreenResult(error, volume)
