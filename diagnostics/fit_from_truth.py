"""Diagnostic: where does each objective's minimum lie? Fit every 6th walk frame *starting from the true posture*.

    python sweeps/fit_from_truth.py

This deliberately starts from the truth, so it measures the bias of an objective on our hulls (how far its
minimum lies from the true posture), not capture accuracy; nothing in torchcap's capture path does this.
"""

from torchcap import SimpleDummy
from torchcap.cameras import RigBatch
from torchcap.carving.carve import carve
from torchcap.fitting import FitConfig, fit, make_targets
from torchcap.carving.grid import VoxelGrid
from torchcap.metrics import posture_error
from torchcap.bodies.simple.motions import motion
from torchcap.cameras.presets import preset
from torchcap.bodies.simple.silhouettes import render


def main() -> None:
    body = SimpleDummy()
    poses = motion("walk", body)[::6]
    rig = preset("P1+top")
    sil = render(body, poses, rig)
    batch = RigBatch.stack([rig] * len(poses))
    print("| voxel (mm) | objective | posture error after fitting from the truth (mm), frames 0, 6, ..., 36 | mean |")
    print("| --- | --- | --- | --- |")
    for mm in (50, 20):
        hulls = carve(sil, batch, [VoxelGrid.from_bounds(voxel_size=mm / 1000)])
        targets = make_targets(hulls, sil, batch, list(range(len(poses))))
        for objective in ("paper", "improved"):
            config = FitConfig(objective=objective, max_iterations=400, rel_tol=1e-5, patience=30)
            err = posture_error(body, poses, fit(body, poses, targets, config).poses)
            print(f"| {mm} | {objective} | {', '.join(f'{e:.1f}' for e in err.tolist())} | {err.mean():.1f} |")


if __name__ == "__main__":
    main()
