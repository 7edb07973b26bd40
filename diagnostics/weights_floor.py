"""Diagnostic: how close to the truth can segment weights bring the minimum of the paper's objective at 50 mm?

    python sweeps/weights_floor.py

Walk, P1+top, 50 mm voxels, every second frame. Each candidate weight set is fitted *starting from the true
posture* and converged hard (``rel_tol = 1e-5``, ``patience = 30``, ``max_iterations = 400``), so the posture
error it ends at measures how far the objective's minimum lies from the truth: a floor that no tracker using
those weights can be expected to beat. A coordinate search over eight groups of symmetric segments (each weight
multiplied or divided by 2, 2, 1.5 and 1.25 in turn, a change kept when it lowers the mean by 0.02 mm or more)
looks for the lowest floor. The weights it ends with are then used to track the whole walk at 50 and 35 mm as
capture does (from the standing posture, nothing read from the truth), next to uniform weights.

This reads the true posture by design; nothing in torchcap's capture path does.
"""

import time

from torchcap import SimpleDummy
from torchcap.cameras import RigBatch
from torchcap.carving.carve import carve
from torchcap.fitting import FitConfig, capture, fit, make_targets
from torchcap.carving.grid import VoxelGrid
from torchcap.metrics import posture_error
from torchcap.bodies.simple.motions import motion
from torchcap.cameras.presets import preset
from torchcap.bodies.simple.silhouettes import render

GROUPS = ("breast", "neck", "shoulders", "upper arms", "forearms", "pelvis", "thighs", "shanks")
GROUP_OF_SEGMENT = (0, 1, 2, 2, 3, 3, 4, 4, 5, 5, 6, 6, 7, 7)
STEPS = (2.0, 2.0, 1.5, 1.25)
CONVERGED = dict(max_iterations=400, rel_tol=1e-5, patience=30)


def segment_weights(group_weights) -> tuple[float, ...]:
    return tuple(float(group_weights[g]) for g in GROUP_OF_SEGMENT)


def main() -> None:
    started = time.time()
    body = SimpleDummy()
    walk = motion("walk", body)
    rig = preset("P1+top")
    sil = render(body, walk, rig)
    hulls = {mm: carve(sil, RigBatch.stack([rig] * len(walk)), [VoxelGrid.from_bounds(voxel_size=mm / 1000)])
             for mm in (50, 35)}
    frames = list(range(0, len(walk), 2))
    truth = walk[frames]
    targets = make_targets([hulls[50][f] for f in frames])

    def floor(group_weights) -> float:
        config = FitConfig(objective="paper", weights=segment_weights(group_weights), **CONVERGED)
        return float(posture_error(body, truth, fit(body, truth, targets, config).poses).mean())

    def track(group_weights, mm) -> float:
        config = FitConfig(objective="paper", weights=segment_weights(group_weights))
        result = capture(body, (make_targets([h]) for h in hulls[mm]), 0.0, config)
        return float(posture_error(body, walk, result.poses[:, 0]).mean())

    best = [1.0] * len(GROUPS)
    best_floor = floor(best)
    print(f"uniform weights: the minimum lies {best_floor:.2f} mm from the truth (mean over frames 0, 2, ..., 40)")
    for step in STEPS:
        for g, name in enumerate(GROUPS):
            for factor in (step, 1.0 / step):
                trial = list(best)
                trial[g] *= factor
                value = floor(trial)
                if value <= best_floor - 0.02:
                    best, best_floor = trial, value
                    print(f"  {name} x{factor:.3g}: {value:.2f} mm", flush=True)
                    break
    print("lowest floor found: " + ", ".join(f"{n} {w:.3g}" for n, w in zip(GROUPS, best)) + f": {best_floor:.2f} mm")
    print("| weights | tracked, 50 mm | tracked, 35 mm |")
    print("| --- | --- | --- |")
    for label, weights in (("uniform", [1.0] * len(GROUPS)), ("lowest floor", best)):
        print(f"| {label} | {track(weights, 50):.2f} | {track(weights, 35):.2f} |", flush=True)
    print(f"({time.time() - started:.0f} s)")


if __name__ == "__main__":
    main()
