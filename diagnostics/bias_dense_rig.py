"""Diagnostic: the paper's objective's bias (fitted from the *true* posture, as `fit_from_truth.py` does) with
P1+top against a dense rig (24 cameras on a 3 m ring at three heights, and the overhead one), at 50 and 20 mm, and
with P1+top at 1024 x 1024 pixels instead of 512 x 512, at 50 mm.

    python sweeps/bias_dense_rig.py

It prints each hull's mean volume, how many boundary centres lie nearest the arms at the true posture, and the
posture error after the fit. Nothing in torchcap's capture path starts from the truth.
"""

import math

import torch

from torchcap import SimpleDummy
from torchcap.cameras import RigBatch, look_at_rotation, make_rig
from torchcap.carving.carve import carve
from torchcap.bodies.simple.distances import nearest_surface
from torchcap.fitting import FitConfig, fit, make_targets
from torchcap.carving.grid import VoxelGrid
from torchcap.metrics import part_errors, posture_error
from torchcap.bodies.simple.motions import motion
from torchcap.cameras.presets import DTYPE, box_corners, fit_focal, preset
from torchcap.bodies.simple.silhouettes import render


def dense_rig(n_ring: int = 24, radius: float = 3.0):
    """``n_ring`` cameras on a ring about the gait centre at heights 0.4, 1.1 and 1.8 m, and one overhead; every
    focal length sees the whole studio, as the presets'."""
    centres, targets, ups = [], [], []
    for k in range(n_ring):
        angle = 2 * math.pi * k / n_ring
        centres.append((radius * math.cos(angle), radius * math.sin(angle), (0.4, 1.1, 1.8)[k % 3]))
        targets.append((0.0, 0.0, 1.0))
        ups.append((0.0, 0.0, 1.0))
    centres.append((0.0, 0.0, 4.0))
    targets.append((0.0, 0.0, 0.0))
    ups.append((1.0, 0.0, 0.0))
    c = torch.tensor(centres, dtype=DTYPE)
    rot = look_at_rotation(c, torch.tensor(targets, dtype=DTYPE), torch.tensor(ups, dtype=DTYPE))
    return make_rig([f"ring_{k}" for k in range(n_ring)] + ["top"], centres, targets, ups,
                    fit_focal(c, rot, box_corners()).tolist())


def main() -> None:
    body = SimpleDummy()
    poses = motion("walk", body)[::6]
    config = FitConfig(objective="paper", max_iterations=400, rel_tol=1e-5, patience=30)
    print("| rig | voxel (mm) | hull volume (m^3, mean) | centres nearest the arms (mean) | error after fitting from the "
          "truth (mm), frames 0, 6, ..., 36 | mean | arms | legs |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    runs = (("P1+top", preset("P1+top"), (50, 20)), ("ring of 24 + top", dense_rig(), (50, 20)),
            ("P1+top, 1024 x 1024", preset("P1+top", size=(1024, 1024)), (50,)))
    for name, rig, voxels in runs:
        sil = render(body, poses, rig)
        for mm in voxels:
            hulls = carve(sil, RigBatch.stack([rig] * len(poses)), [VoxelGrid.from_bounds(voxel_size=mm / 1000)])
            targets = make_targets(hulls)
            nearest = nearest_surface(body, body(poses), targets.points)
            arms = (((nearest >= 4) & (nearest <= 7)) & targets.valid).sum(-1).double().mean()
            fitted = fit(body, poses, targets, config).poses
            err, parts = posture_error(body, poses, fitted), part_errors(body, poses, fitted).mean(0)
            volume = sum(h.volume_m3 for h in hulls) / len(hulls)
            print(f"| {name} | {mm} | {volume:.4f} | {arms:.0f} | {', '.join(f'{e:.1f}' for e in err.tolist())} | "
                  f"{err.mean():.1f} | {parts[4:8].mean():.1f} | {parts[10:14].mean():.1f} |", flush=True)


if __name__ == "__main__":
    main()
