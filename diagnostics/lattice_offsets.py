"""Diagnostic: how much do the paper objective's walk errors depend on where the voxel lattice falls?

    python diagnostics/lattice_offsets.py [--rigs P1+top P1 --voxels-mm 50 35 --shifts 8 --seed 0 ...]

torchcap's grids start at the studio's corner (``torchcap.cameras.presets.STUDIO_BOUNDS``), so every voxel size has
one fixed lattice. The paper's tracker anchors its lattice at a random internal point of the first frame (section
3.3), so its Table 1 is one draw over lattice placements. This carves the walk on the fixed lattice and on eight
lattices shifted by random fractions of a voxel along each axis (seeded, so the same on every run), and tracks each
with the paper's objective as capture does. It prints a markdown table, one row per rig and voxel size: the mean
posture error on the fixed lattice, the mean, min and max of the shifted lattices' mean errors, and the paper's.
"""

import argparse
import statistics

import torch

from torchcap import RigBatch, SimpleDummy
from torchcap.bodies.simple.motions import MOTIONS, motion
from torchcap.bodies.simple.silhouettes import render
from torchcap.cameras.presets import STUDIO_BOUNDS, preset
from torchcap.carving.carve import carve
from torchcap.carving.grid import VoxelGrid
from torchcap.fitting import FitConfig, capture, make_targets
from torchcap.io import select_frames
from torchcap.metrics import posture_error
from torchcap.report.paper import published


def offsets(n_random: int = 8, seed: int = 0) -> list[tuple[float, float, float]]:
    """The fixed lattice's zero offset, then ``n_random`` random ones, as fractions of a voxel per axis."""
    draws = torch.rand(n_random, 3, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    return [(0.0, 0.0, 0.0)] + [tuple(row) for row in draws.tolist()]


def shifted_grid(fraction: tuple[float, float, float], voxel_size: float) -> VoxelGrid:
    """The studio's grid with its corner moved down by ``fraction`` of a voxel along each axis."""
    lower = [b - f * voxel_size for b, f in zip(STUDIO_BOUNDS[:3], fraction, strict=True)]
    return VoxelGrid.from_bounds((*lower, *STUDIO_BOUNDS[3:]), voxel_size=voxel_size)


def tracked_error(body: SimpleDummy, walk: torch.Tensor, hulls: list) -> float:
    """Mean posture error (mm) of the paper objective's capture of ``walk`` ``(T, 32)`` from its hulls."""
    result = capture(body, (make_targets([h]) for h in hulls), float(walk[0, 3]), FitConfig(objective="paper"))
    return float(posture_error(body, walk, result.poses[:, 0]).mean())


def table_row(rig_name: str, voxel_mm: float, errors: list[float], paper: dict | None) -> str:
    """The fixed lattice's mean error (``errors[0]``), the mean, min and max of the shifted lattices' (the rest) and
    the paper's figure, as a row of the table."""
    fixed, shifted = errors[0], errors[1:]
    spread = f"{statistics.mean(shifted):.2f}, {min(shifted):.2f}, {max(shifted):.2f}" if shifted else "-"
    return (f"| {rig_name} | {voxel_mm:g} | {fixed:.2f} | {spread} | "
            f"{'-' if paper is None else format(paper['mean'], '.2f')} |")


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--motion", default="walk", choices=list(MOTIONS), help="built-in motion (default: walk)")
    p.add_argument("--frames", help="frame range a:b[:step] tracked (b excluded; default: all)")
    p.add_argument("--rigs", nargs="+", default=["P1+top", "P1"], help="preset rigs (default: P1+top P1)")
    p.add_argument("--voxels-mm", type=float, nargs="+", default=[50, 35], help="voxel sizes (default: 50 35)")
    p.add_argument("--shifts", type=int, default=8, help="randomly shifted lattices (default: 8)")
    p.add_argument("--seed", type=int, default=0, help="seed of the shifts (default: 0)")
    return p


def main(argv: list[str] | None = None) -> dict[tuple[str, float], list[float]]:
    """Print the table; returns each rig's and voxel size's mean posture errors, the fixed lattice's first."""
    args = parser().parse_args(argv)
    body = SimpleDummy()
    walk = motion(args.motion, body)
    walk = walk[select_frames(list(range(len(walk))), args.frames)]
    fractions = offsets(args.shifts, args.seed)
    print(f"| rig | voxel (mm) | fixed lattice | {args.shifts} shifted lattices: mean, min, max | paper (Table 1) |")
    print("| --- | --- | --- | --- | --- |")
    errors = {}
    for rig_name in args.rigs:
        rig = preset(rig_name)
        sil = render(body, walk, rig)
        batch = RigBatch.stack([rig] * len(walk))
        for mm in args.voxels_mm:
            runs = [tracked_error(body, walk, carve(sil, batch, [shifted_grid(f, mm / 1000)])) for f in fractions]
            errors[rig_name, mm] = runs
            print(table_row(rig_name, mm, runs, published(args.motion, rig_name, mm)), flush=True)
    return errors


if __name__ == "__main__":
    main()
