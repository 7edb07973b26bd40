"""Diagnostic: how much do the paper objective's walk errors depend on the dummy's limb widths?

    python sweeps/limb_widths.py

The paper gives its dummy's widths only as "the average measurements of the male population"; ours follow
adult male anthropometry (``torchcap.bodies.simple.model.SEGMENTS``). This scales every limb's radius (all segments but the
breast, whose section is set apart) by a factor, renders the walk with that body, carves it at 50 and 35 mm and
tracks it with the paper's objective, as capture does (from the standing posture; the truth is read only to
score). Thinner limbs leave gaps between the legs and beside the trunk that the hull can keep open.
"""

import torch

from torchcap import SimpleDummy
from torchcap.cameras import RigBatch
from torchcap.carving.carve import carve
from torchcap.fitting import FitConfig, capture, make_targets
from torchcap.carving.grid import VoxelGrid
from torchcap.metrics import part_errors, posture_error
from torchcap.bodies.simple.motions import motion
from torchcap.cameras.presets import preset
from torchcap.bodies.simple.silhouettes import render

SCALES = (0.8, 0.9, 1.0, 1.25)
RIGS = ("P1+top", "P1")
VOXELS_MM = (50, 35)


def main() -> None:
    print("| limb radii | rig | voxel (mm) | mean / max posture error (mm) | arms | legs (thighs, shanks) |")
    print("| --- | --- | --- | --- | --- | --- |")
    for scale in SCALES:
        body = SimpleDummy()
        with torch.no_grad():
            body.radii[1:] *= scale
        walk = motion("walk", body)
        for rig_name in RIGS:
            rig = preset(rig_name)
            sil = render(body, walk, rig)
            for mm in VOXELS_MM:
                hulls = carve(sil, RigBatch.stack([rig] * len(walk)), [VoxelGrid.from_bounds(voxel_size=mm / 1000)])
                result = capture(body, (make_targets([h]) for h in hulls), 0.0, FitConfig(objective="paper"))
                err = posture_error(body, walk, result.poses[:, 0])
                parts = part_errors(body, walk, result.poses[:, 0]).mean(0)
                print(f"| x{scale:g} | {rig_name} | {mm} | {err.mean():.2f} / {err.max():.2f} | {parts[4:8].mean():.1f} "
                      f"| {parts[10:14].mean():.1f} |", flush=True)


if __name__ == "__main__":
    main()
