"""Diagnostic: how much do the paper objective's walk errors depend on where the voxel lattice falls?

    python sweeps/lattice_offsets.py

torchcap's grids start at the studio's corner (``torchcap.cameras.presets.STUDIO_BOUNDS``), so every voxel size has one
fixed lattice. The paper's tracker anchors its lattice at a random internal point of the first frame (section
3.3), so its Table 1 is one draw over lattice placements. This carves the walk on the fixed lattice and on eight
lattices shifted by random fractions of a voxel along each axis (seeded, so the same on every run), tracks each
with the paper's objective as capture does, and prints the spread of the mean posture error.
"""

import statistics

import torch

from torchcap import SimpleDummy
from torchcap.cameras import RigBatch
from torchcap.carving.carve import carve
from torchcap.fitting import FitConfig, capture, make_targets
from torchcap.carving.grid import VoxelGrid
from torchcap.metrics import posture_error
from torchcap.bodies.simple.motions import motion
from torchcap.report.paper import published
from torchcap.cameras.presets import STUDIO_BOUNDS, preset
from torchcap.bodies.simple.silhouettes import render

RIGS = ("P1+top", "P1")
VOXELS_MM = (50, 35)
N_RANDOM = 8


def offsets() -> list[tuple[float, float, float]]:
    """The fixed lattice's zero offset, then ``N_RANDOM`` random ones, as fractions of a voxel per axis."""
    draws = torch.rand(N_RANDOM, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    return [(0.0, 0.0, 0.0)] + [tuple(row) for row in draws.tolist()]


def main() -> None:
    body = SimpleDummy()
    walk = motion("walk", body)
    print("| rig | voxel (mm) | fixed lattice | 8 shifted lattices: mean, min, max | paper (Table 1) |")
    print("| --- | --- | --- | --- | --- |")
    for rig_name in RIGS:
        rig = preset(rig_name)
        sil = render(body, walk, rig)
        batch = RigBatch.stack([rig] * len(walk))
        for mm in VOXELS_MM:
            s = mm / 1000
            means = []
            for fraction in offsets():
                lower = [b - f * s for b, f in zip(STUDIO_BOUNDS[:3], fraction)]
                grid = VoxelGrid.from_bounds((*lower, *STUDIO_BOUNDS[3:]), voxel_size=s)
                hulls = carve(sil, batch, [grid])
                result = capture(body, (make_targets([h]) for h in hulls), 0.0, FitConfig(objective="paper"))
                means.append(float(posture_error(body, walk, result.poses[:, 0]).mean()))
            shifted = means[1:]
            paper = published("walk", rig_name, mm)["mean"]
            print(f"| {rig_name} | {mm} | {means[0]:.2f} | {statistics.mean(shifted):.2f}, {min(shifted):.2f}, "
                  f"{max(shifted):.2f} | {paper:.2f} |", flush=True)


if __name__ == "__main__":
    main()
