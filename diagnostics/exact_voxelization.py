"""Diagnostic: how much of the paper objective's walk error is the lattice's, and how much the cameras'?

    python diagnostics/exact_voxelization.py [--voxels-mm 50 35 20 --frames 0:42 --every 6 ...]

It voxelizes the *true body* instead of a visual hull: a lattice vertex is internal when it lies in one of the
dummy's solids (what infinitely many cameras would carve), and boundary voxels are the mixed ones, as the
carver's. On these hulls the bulges, phantoms and pixel effects of real views are gone and only the lattice's
quantization is left. It prints a markdown table with two rows per voxel size, the body's own hulls and the
rig's (P1+top's) carved ones, each giving the mean volume ratio to the true body and

- the error after fitting every 6th frame *from the true posture* (where the minimum of D lies; nothing in
  torchcap's capture path starts from the truth), and
- the walk tracked as capture tracks it (standing start at the hull's centroid, then frame to frame), with
  capture's stopping rule and converged hard, and
- the ratio of the paper's D at the hard-tracked postures to D at the fits from the truth, on the same frames:
  near or below 1, the tracker found postures that D rates as well as the basin about the truth or better, so a
  better minimiser of D would not bring the tracked postures nearer the truth,

beside the paper's figure for the rig and voxel size (Table 1) where it has one. Tracking starts from the
subject's true initial heading (the first frame's parameter 3), the one prior capture allows.
"""

import argparse

import torch
from _args import add_converged_fit, converged_fit, positive_int

from torchcap import RigBatch, SimpleDummy
from torchcap.bodies.simple.distances import bounding_radii, segment_sdf
from torchcap.bodies.simple.motions import MOTIONS, motion
from torchcap.bodies.simple.silhouettes import render
from torchcap.bodies.simple.volume import union_volume
from torchcap.cameras.presets import preset
from torchcap.carving.carve import Hull, carve, hull_from_vertices
from torchcap.carving.grid import VoxelGrid
from torchcap.fitting import FitConfig, capture, fit, make_targets
from torchcap.io import select_frames
from torchcap.metrics import part_errors, posture_error
from torchcap.report.paper import published


def body_hull(body: SimpleDummy, pose: torch.Tensor, grid: VoxelGrid) -> Hull:
    """The hull of the dummy itself at ``pose`` ``(32,)`` on ``grid``'s lattice (cut to a box about the body).

    A vertex is internal when its signed distance to some solid is <= 0; voxels are classified by
    :func:`torchcap.carving.carve.hull_from_vertices`, the carver's reference rule.
    """
    sk = body(pose[None])
    reach = float(bounding_radii(body).max())
    ends = torch.cat([sk.starts[0], sk.ends[0]])
    s, origin = grid.voxel_size, torch.tensor(grid.origin, dtype=torch.float64)
    lo = torch.floor((ends.min(0).values - reach - origin) / s).long() - 1
    hi = torch.ceil((ends.max(0).values + reach - origin) / s).long() + 1
    shape = tuple((hi - lo).tolist())
    sub = VoxelGrid(tuple((origin + s * lo.double()).tolist()), s, shape)
    axes = [torch.arange(n + 1, dtype=torch.float64) for n in shape]
    idx = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    points = sub.origin_tensor() + s * idx
    inside = torch.zeros(len(points), dtype=torch.bool)
    for chunk in torch.arange(len(points)).split(200_000):
        inside[chunk] = (segment_sdf(body, sk, points[chunk][None])[0] <= 0).any(-1)
    return hull_from_vertices(inside.reshape(*(n + 1 for n in shape)), sub)


def summary(body, truth, fitted) -> str:
    err, parts = posture_error(body, truth, fitted), part_errors(body, truth, fitted).mean(0)
    return f"{err.mean():.2f} / {err.max():.2f} (arms {parts[4:8].mean():.1f}, legs {parts[10:14].mean():.1f})"


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--motion", default="walk", choices=list(MOTIONS), help="built-in motion (default: walk)")
    p.add_argument("--frames", help="frame range a:b[:step] tracked (b excluded; default: all)")
    p.add_argument("--every", type=positive_int, default=6,
                   help="fit every n-th of the tracked frames from the truth (default: 6)")
    p.add_argument("--rig", default="P1+top", help="preset rig whose carved hulls are compared (default: P1+top)")
    p.add_argument("--voxels-mm", type=float, nargs="+", default=[50, 35, 20], help="voxel sizes (default: 50 35 20)")
    add_converged_fit(p)
    return p


def main(argv: list[str] | None = None) -> None:
    args = parser().parse_args(argv)
    body = SimpleDummy()
    walk = motion(args.motion, body)
    walk = walk[select_frames(list(range(len(walk))), args.frames)]
    rig = preset(args.rig)
    sil = render(body, walk, rig)
    batch = RigBatch.stack([rig] * len(walk))
    converged = converged_fit(args)
    true_volume = union_volume(body, walk)
    print(f"| voxel (mm) | hull | volume ratio (mean) | from the truth, every {ordinal(args.every)} frame: "
          "mean / max (mm) | tracked: mean / max (mm) | tracked, converged hard | D tracked hard / D from the truth "
          f"(median) | paper, {args.rig} (Table 1) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for mm in args.voxels_mm:
        grid = VoxelGrid.from_bounds(voxel_size=mm / 1000)
        exact = [body_hull(body, pose, grid) for pose in walk]
        carved = carve(sil, batch, [grid])
        paper = published(args.motion, args.rig, mm)
        paper = "-" if paper is None else f"{paper['mean']:.2f}"
        for name, hulls in (("the body itself", exact), (args.rig, carved)):
            ratio = float((torch.tensor([h.volume_m3 for h in hulls]) / true_volume).mean())
            figures = " | ".join(fits(body, walk, hulls, args.every, converged))
            print(f"| {mm:g} | {name} | {ratio:.3f} | {figures} | {paper} |", flush=True)


def fits(body: SimpleDummy, walk: torch.Tensor, hulls: list[Hull], every: int, converged: FitConfig) -> list[str]:
    """The table's fit columns for one motion ``walk`` ``(T, 32)`` and its hulls: every ``every``-th frame fitted
    from the truth, the whole motion tracked (capture's stopping rule and ``converged``), the median D ratio."""
    rows = list(range(0, len(walk), every))
    from_truth = fit(body, walk[rows], make_targets([hulls[t] for t in rows]), converged)
    tracked = {label: capture(body, (make_targets([h]) for h in hulls), float(walk[0, 3]), config)
               for label, config in (("default", FitConfig(objective="paper")), ("hard", converged))}
    # both report the paper's D at their postures, each frame's on its own hull
    d_ratio = tracked["hard"].objective_D[rows, 0] / from_truth.objective_D
    return [summary(body, walk[rows], from_truth.poses), summary(body, walk, tracked["default"].poses[:, 0]),
            summary(body, walk, tracked["hard"].poses[:, 0]), f"{d_ratio.median():.3f}"]


def ordinal(n: int) -> str:
    """``1st``, ``2nd``, ``6th``, ``11th``, ..."""
    suffix = "th" if 10 <= n % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(n % 10, "th")
    return f"{n}{suffix}"


if __name__ == "__main__":
    main()
