"""Diagnostic: how much do the paper objective's walk errors depend on the dummy's limb widths?

    python diagnostics/limb_widths.py [--scales 0.8 0.9 1 1.25 --rigs P1+top P1 --voxels-mm 50 35 ...]

The paper gives its dummy's widths only as "the average measurements of the male population"; ours follow adult
male anthropometry (``torchcap.bodies.simple.model.SEGMENTS``). This scales every limb's radius (all segments but
the breast, whose section is set apart) by a factor, renders the walk with that body, carves it at 50 and 35 mm and
tracks it with the paper's objective, as capture does (from the standing posture; the truth is read only to
score). Thinner limbs leave gaps between the legs and beside the trunk that the hull can keep open. It prints a
markdown table, one row per scale, rig and voxel size: the mean and max posture error, and the arms' and legs'.
"""

import argparse

import torch

from torchcap import RigBatch, SimpleDummy
from torchcap.bodies.simple.motions import MOTIONS, motion
from torchcap.bodies.simple.silhouettes import render
from torchcap.cameras.presets import preset
from torchcap.carving.carve import carve
from torchcap.carving.grid import VoxelGrid
from torchcap.fitting import FitConfig, capture, make_targets
from torchcap.io import select_frames
from torchcap.metrics import part_errors, posture_error


def scaled_body(scale: float) -> SimpleDummy:
    """The dummy with every limb's radius (all segments but the breast) multiplied by ``scale``."""
    body = SimpleDummy()
    with torch.no_grad():
        body.radii[1:] *= scale
    return body


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--motion", default="walk", choices=list(MOTIONS), help="built-in motion (default: walk)")
    p.add_argument("--frames", help="frame range a:b[:step] tracked (b excluded; default: all)")
    p.add_argument("--scales", type=float, nargs="+", default=[0.8, 0.9, 1.0, 1.25],
                   help="factors on the limbs' radii (default: 0.8 0.9 1 1.25)")
    p.add_argument("--rigs", nargs="+", default=["P1+top", "P1"], help="preset rigs (default: P1+top P1)")
    p.add_argument("--voxels-mm", type=float, nargs="+", default=[50, 35], help="voxel sizes (default: 50 35)")
    return p


def main(argv: list[str] | None = None) -> None:
    args = parser().parse_args(argv)
    print("| limb radii | rig | voxel (mm) | mean / max posture error (mm) | arms | legs (thighs, shanks) |")
    print("| --- | --- | --- | --- | --- | --- |")
    for scale in args.scales:
        body = scaled_body(scale)
        walk = motion(args.motion, body)
        walk = walk[select_frames(list(range(len(walk))), args.frames)]
        for rig_name in args.rigs:
            rig = preset(rig_name)
            sil = render(body, walk, rig)
            for mm in args.voxels_mm:
                hulls = carve(sil, RigBatch.stack([rig] * len(walk)), [VoxelGrid.from_bounds(voxel_size=mm / 1000)])
                config = FitConfig(objective="paper")
                fitted = capture(body, (make_targets([h]) for h in hulls), float(walk[0, 3]), config).poses[:, 0]
                err, parts = posture_error(body, walk, fitted), part_errors(body, walk, fitted).mean(0)
                print(f"| x{scale:g} | {rig_name} | {mm:g} | {err.mean():.2f} / {err.max():.2f} | "
                      f"{parts[4:8].mean():.1f} | {parts[10:14].mean():.1f} |", flush=True)


if __name__ == "__main__":
    main()
