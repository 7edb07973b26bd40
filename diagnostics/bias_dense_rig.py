"""Diagnostic: the paper's objective's bias (fitted from the *true* posture, as `fit_from_truth.py` does) with
P1+top against a dense rig (24 cameras on a 3 m ring at three heights, and the overhead one), at 50 and 20 mm, and
with P1+top at 1024 x 1024 pixels instead of 512 x 512, at 50 mm.

    python diagnostics/bias_dense_rig.py [--frames 0:42 --every 6 --voxels-mm 50 20 ...]

It prints a markdown table, one row per rig and voxel size: each hull's mean volume, how many boundary centres lie
nearest the arms at the true posture, and the posture error after the fit (per frame, mean, arms, legs). Nothing
in torchcap's capture path starts from the truth.
"""

import argparse
import math

import torch
from _args import add_converged_fit, converged_fit, frame_list, positive_int

from torchcap import RigBatch, SimpleDummy
from torchcap.bodies.simple.distances import nearest_surface
from torchcap.bodies.simple.motions import MOTIONS, motion
from torchcap.bodies.simple.silhouettes import render
from torchcap.cameras import look_at_rotation, make_rig
from torchcap.cameras.presets import DTYPE, box_corners, fit_focal, preset
from torchcap.carving.carve import carve
from torchcap.carving.grid import VoxelGrid
from torchcap.fitting import fit, make_targets
from torchcap.io import select_frames
from torchcap.metrics import part_errors, posture_error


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


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--motion", default="walk", choices=list(MOTIONS), help="built-in motion (default: walk)")
    p.add_argument("--frames", help="frame range a:b[:step] of the motion (b excluded; default: all)")
    p.add_argument("--every", type=positive_int, default=6, help="fit every n-th of those frames (default: 6)")
    p.add_argument("--rig", default="P1+top", help="the preset rig compared against the dense one (default: P1+top)")
    p.add_argument("--voxels-mm", type=float, nargs="+", default=[50, 20],
                   help="voxel sizes of the preset and the dense rig (default: 50 20)")
    p.add_argument("--ring-cameras", type=int, default=24,
                   help="cameras on the dense rig's ring; 0 skips it (default: 24)")
    p.add_argument("--ring-radius", type=float, default=3.0, help="the ring's radius, metres (default: 3)")
    p.add_argument("--hires-px", type=int, default=1024,
                   help="image side of the high-resolution preset rig; 0 skips it (default: 1024)")
    p.add_argument("--hires-voxels-mm", type=float, nargs="+", default=[50],
                   help="voxel sizes of the high-resolution rig (default: 50)")
    add_converged_fit(p)
    return p


def main(argv: list[str] | None = None) -> None:
    args = parser().parse_args(argv)
    body = SimpleDummy()
    walk = motion(args.motion, body)
    frames = select_frames(list(range(len(walk))), args.frames)[::args.every]
    poses = walk[frames]
    config = converged_fit(args)
    print("| rig | voxel (mm) | hull volume (m^3, mean) | centres nearest the arms (mean) | error after fitting from "
          f"the truth (mm), frames {frame_list(frames)} | mean | arms | legs |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    runs = [(args.rig, preset(args.rig), args.voxels_mm)]
    if args.ring_cameras > 0:
        ring = dense_rig(args.ring_cameras, args.ring_radius)
        runs.append((f"ring of {args.ring_cameras} + top", ring, args.voxels_mm))
    if args.hires_px > 0:
        runs.append((f"{args.rig}, {args.hires_px} x {args.hires_px}", preset(args.rig, size=(args.hires_px,) * 2),
                     args.hires_voxels_mm))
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
            print(f"| {name} | {mm:g} | {volume:.4f} | {arms:.0f} | {', '.join(f'{e:.1f}' for e in err.tolist())} | "
                  f"{err.mean():.1f} | {parts[4:8].mean():.1f} | {parts[10:14].mean():.1f} |", flush=True)


if __name__ == "__main__":
    main()
