"""Diagnostic: how close to the truth can segment weights bring the minimum of the paper's objective at 50 mm?

    python diagnostics/weights_floor.py [--every 2 --floor-voxel-mm 50 --track-voxels-mm 50 35 --steps 2 2 1.5 1.25 ...]

Walk, P1+top, 50 mm voxels, every second frame. Each candidate weight set is fitted *starting from the true
posture* and converged hard (``rel_tol = 1e-5``, ``patience = 30``, ``max_iterations = 400``), so the posture
error it ends at measures how far the objective's minimum lies from the truth: a floor that no tracker using
those weights can be expected to beat. A coordinate search over eight groups of symmetric segments (each weight
multiplied or divided by 2, 2, 1.5 and 1.25 in turn, a change kept when it lowers the mean by 0.02 mm or more)
looks for the lowest floor. The weights it ends with are then used to track the whole walk at 50 and 35 mm as
capture does (from the standing posture, nothing read from the truth), next to uniform weights.

It prints the uniform weights' floor, each change the search keeps, the weights it ends with and their floor, then
a markdown table of the tracked mean posture errors with uniform and with those weights, and the time taken.
This reads the true posture by design; nothing in torchcap's capture path does.
"""

import argparse
import time
from collections.abc import Callable, Sequence

import torch
from _args import add_converged_fit, frame_list, positive_int

from torchcap import RigBatch, SimpleDummy
from torchcap.bodies.simple.motions import MOTIONS, motion
from torchcap.bodies.simple.silhouettes import render
from torchcap.cameras.presets import preset
from torchcap.carving.carve import carve
from torchcap.carving.grid import VoxelGrid
from torchcap.fitting import FitConfig, FitTargets, capture, fit, make_targets
from torchcap.io import select_frames
from torchcap.metrics import posture_error

GROUPS = ("breast", "neck", "shoulders", "upper arms", "forearms", "pelvis", "thighs", "shanks")
GROUP_OF_SEGMENT = (0, 1, 2, 2, 3, 3, 4, 4, 5, 5, 6, 6, 7, 7)  # the simple dummy's 14 segments, in order


def segment_weights(group_weights: Sequence[float]) -> tuple[float, ...]:
    """One weight per segment from one per group of :data:`GROUPS`."""
    return tuple(float(group_weights[g]) for g in GROUP_OF_SEGMENT)


def floor_mm(body: SimpleDummy, truth: torch.Tensor, targets: FitTargets, group_weights: Sequence[float],
             converged: dict) -> float:
    """Mean posture error (mm) after fitting ``truth`` ``(B, 32)`` to ``targets`` from the truth itself."""
    config = FitConfig(objective="paper", weights=segment_weights(group_weights), **converged)
    return float(posture_error(body, truth, fit(body, truth, targets, config).poses).mean())


def tracked_mm(body: SimpleDummy, walk: torch.Tensor, hulls: list, group_weights: Sequence[float]) -> float:
    """Mean posture error (mm) of capturing ``walk`` ``(T, 32)`` from its hulls with these weights."""
    config = FitConfig(objective="paper", weights=segment_weights(group_weights))
    result = capture(body, (make_targets([h]) for h in hulls), float(walk[0, 3]), config)
    return float(posture_error(body, walk, result.poses[:, 0]).mean())


def search(floor: Callable[[list[float]], float], start: list[float], start_floor: float, steps: Sequence[float],
           min_gain_mm: float, on_change: Callable[[str, float, float], None] | None = None
           ) -> tuple[list[float], float]:
    """Coordinate search from the group weights ``start`` (whose floor is ``start_floor``): for each step in turn
    and each group, multiply its weight by the step, else divide it, keeping the first change that lowers
    ``floor`` by ``min_gain_mm`` or more (``on_change(group, factor, floor)`` hears of each).

    Returns the weights it ends with and their floor.
    """
    best, best_floor = list(start), start_floor
    for step in steps:
        for g, name in enumerate(GROUPS):
            for factor in (step, 1.0 / step):
                trial = list(best)
                trial[g] *= factor
                value = floor(trial)
                if value <= best_floor - min_gain_mm:
                    best, best_floor = trial, value
                    if on_change is not None:
                        on_change(name, factor, value)
                    break
    return best, best_floor


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--motion", default="walk", choices=list(MOTIONS), help="built-in motion (default: walk)")
    p.add_argument("--frames", help="frame range a:b[:step] tracked (b excluded; default: all)")
    p.add_argument("--every", type=positive_int, default=2,
                   help="fit every n-th of the tracked frames from the truth (default: 2)")
    p.add_argument("--rig", default="P1+top", help="preset rig (default: P1+top)")
    p.add_argument("--floor-voxel-mm", type=float, default=50, help="voxel size of the search (default: 50)")
    p.add_argument("--track-voxels-mm", type=float, nargs="+", default=[50, 35],
                   help="voxel sizes the found weights are tracked at (default: 50 35)")
    p.add_argument("--steps", type=float, nargs="+", default=[2.0, 2.0, 1.5, 1.25],
                   help="the search's factors, in turn (default: 2 2 1.5 1.25)")
    p.add_argument("--min-gain-mm", type=float, default=0.02,
                   help="a change is kept when it lowers the floor by this much (default: 0.02)")
    add_converged_fit(p)
    return p


def main(argv: list[str] | None = None) -> tuple[list[float], float]:
    """Run the search and the tracking; returns the group weights found and their floor (mm), as printed."""
    args = parser().parse_args(argv)
    started = time.time()
    body = SimpleDummy()
    walk = motion(args.motion, body)
    frames = select_frames(list(range(len(walk))), args.frames)
    walk = walk[frames]
    rig = preset(args.rig)
    sil = render(body, walk, rig)
    hulls = {mm: carve(sil, RigBatch.stack([rig] * len(walk)), [VoxelGrid.from_bounds(voxel_size=mm / 1000)])
             for mm in dict.fromkeys([args.floor_voxel_mm, *args.track_voxels_mm])}
    rows = list(range(0, len(walk), args.every))
    truth, targets = walk[rows], make_targets([hulls[args.floor_voxel_mm][t] for t in rows])
    converged = dict(max_iterations=args.max_iterations, rel_tol=args.rel_tol, patience=args.patience)

    def floor(group_weights: list[float]) -> float:
        return floor_mm(body, truth, targets, group_weights, converged)

    uniform = [1.0] * len(GROUPS)
    uniform_floor = floor(uniform)
    print(f"uniform weights: the minimum lies {uniform_floor:.2f} mm from the truth (mean over frames "
          f"{frame_list([frames[t] for t in rows])})", flush=True)
    best, best_floor = search(floor, uniform, uniform_floor, args.steps, args.min_gain_mm,
                              lambda name, factor, value: print(f"  {name} x{factor:.3g}: {value:.2f} mm", flush=True))
    found = ", ".join(f"{name} {w:.3g}" for name, w in zip(GROUPS, best, strict=True))
    print(f"lowest floor found: {found}: {best_floor:.2f} mm")
    print("| weights | " + " | ".join(f"tracked, {mm:g} mm" for mm in args.track_voxels_mm) + " |")
    print("| --- |" + " --- |" * len(args.track_voxels_mm))
    for label, weights in (("uniform", uniform), ("lowest floor", best)):
        errors = [tracked_mm(body, walk, hulls[mm], weights) for mm in args.track_voxels_mm]
        print(f"| {label} | " + " | ".join(f"{e:.2f}" for e in errors) + " |", flush=True)
    print(f"({time.time() - started:.0f} s)")
    return best, best_floor


if __name__ == "__main__":
    main()
