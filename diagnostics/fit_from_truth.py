"""Diagnostic: where does each objective's minimum lie? Fit every 6th walk frame *starting from the true posture*.

    python diagnostics/fit_from_truth.py [--frames 0:42 --every 6 --voxels-mm 50 20 --objectives paper improved ...]

This deliberately starts from the truth, so it measures the bias of an objective on our hulls (how far its
minimum lies from the true posture), not capture accuracy; nothing in torchcap's capture path does this. It prints
a markdown table, one row per voxel size and objective: the posture error of each fitted frame and their mean.
"""

import argparse

from _args import add_converged_fit, converged_fit, frame_list, positive_int

from torchcap import RigBatch, SimpleDummy
from torchcap.bodies.simple.motions import MOTIONS, motion
from torchcap.bodies.simple.silhouettes import render
from torchcap.cameras.presets import preset
from torchcap.carving.carve import carve
from torchcap.carving.grid import VoxelGrid
from torchcap.fitting import fit, make_targets
from torchcap.io import select_frames
from torchcap.metrics import posture_error


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--motion", default="walk", choices=list(MOTIONS), help="built-in motion (default: walk)")
    p.add_argument("--frames", help="frame range a:b[:step] of the motion (b excluded; default: all)")
    p.add_argument("--every", type=positive_int, default=6, help="fit every n-th of those frames (default: 6)")
    p.add_argument("--rig", default="P1+top", help="preset rig (default: P1+top)")
    p.add_argument("--voxels-mm", type=float, nargs="+", default=[50, 20], help="voxel sizes (default: 50 20)")
    p.add_argument("--objectives", nargs="+", default=["paper", "improved"],
                   help="objectives fitted (default: paper improved)")
    add_converged_fit(p)
    return p


def main(argv: list[str] | None = None) -> None:
    args = parser().parse_args(argv)
    body = SimpleDummy()
    walk = motion(args.motion, body)
    frames = select_frames(list(range(len(walk))), args.frames)[::args.every]
    poses = walk[frames]
    configs = [converged_fit(args, objective) for objective in args.objectives]
    rig = preset(args.rig)
    sil = render(body, poses, rig)
    batch = RigBatch.stack([rig] * len(poses))
    print(f"| voxel (mm) | objective | posture error after fitting from the truth (mm), frames {frame_list(frames)} "
          "| mean |")
    print("| --- | --- | --- | --- |")
    for mm in args.voxels_mm:
        hulls = carve(sil, batch, [VoxelGrid.from_bounds(voxel_size=mm / 1000)])
        targets = make_targets(hulls, sil, batch, list(range(len(poses))))
        for config in configs:
            err = posture_error(body, poses, fit(body, poses, targets, config).poses)
            print(f"| {mm:g} | {config.objective} | {', '.join(f'{e:.1f}' for e in err.tolist())} | {err.mean():.1f} |",
                  flush=True)


if __name__ == "__main__":
    main()
