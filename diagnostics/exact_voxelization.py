"""Diagnostic: how much of the paper objective's walk error is the lattice's, and how much the cameras'?

    python sweeps/exact_voxelization.py

It voxelizes the *true body* instead of a visual hull: a lattice vertex is internal when it lies in one of the
dummy's solids (what infinitely many cameras would carve), and boundary voxels are the mixed ones, as the
carver's. On these hulls the bulges, phantoms and pixel effects of real views are gone and only the lattice's
quantization is left. For each voxel size it prints, beside the same figures for P1+top's hulls:

- the error after fitting every 6th frame *from the true posture* (where the minimum of D lies; nothing in
  torchcap's capture path starts from the truth), and
- the walk tracked as capture tracks it (standing start at the hull's centroid, then frame to frame), with
  capture's stopping rule and converged hard, and
- the ratio of D at the hard-tracked postures to D at the fits from the truth, on the same frames: near or below 1,
  the tracker found postures that D rates as well as the basin about the truth or better, so a better minimiser of
  D would not bring the tracked postures nearer the truth.

Tracking starts from the subject's true initial heading (frame 0's parameter 3), the one prior capture allows.
"""

import torch

from torchcap import SimpleDummy
from torchcap.cameras import RigBatch
from torchcap.carving.carve import Hull, carve, hull_from_vertices
from torchcap.bodies.simple.distances import bounding_radii, segment_sdf
from torchcap.fitting import FitConfig, Objective, capture, fit, make_targets
from torchcap.carving.grid import VoxelGrid
from torchcap.metrics import part_errors, posture_error
from torchcap.bodies.simple.motions import motion
from torchcap.report.paper import published
from torchcap.cameras.presets import preset
from torchcap.bodies.simple.silhouettes import render
from torchcap.bodies.simple.volume import union_volume

VOXELS_MM = (50, 35, 20)
CONVERGED = dict(max_iterations=400, rel_tol=1e-5, patience=30)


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


def main() -> None:
    body = SimpleDummy()
    walk = motion("walk", body)
    rig = preset("P1+top")
    sil = render(body, walk, rig)
    batch = RigBatch.stack([rig] * len(walk))
    every6 = list(range(0, len(walk), 6))
    converged = FitConfig(objective="paper", **CONVERGED)
    true_volume = union_volume(body, walk)
    print("| voxel (mm) | hull | volume ratio (mean) | from the truth, every 6th frame: mean / max (mm) | "
          "tracked: mean / max (mm) | tracked, converged hard | D tracked hard / D from the truth (median) | "
          "paper, P1+top (Table 1) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for mm in VOXELS_MM:
        grid = VoxelGrid.from_bounds(voxel_size=mm / 1000)
        exact = [body_hull(body, pose, grid) for pose in walk]
        carved = carve(sil, batch, [grid])
        for name, hulls in (("the body itself", exact), ("P1+top", carved)):
            ratio = torch.tensor([h.volume_m3 for h in hulls]) / true_volume
            sampled = make_targets([hulls[t] for t in every6])
            from_truth = fit(body, walk[every6], sampled, converged).poses
            tracked = {label: capture(body, (make_targets([h]) for h in hulls), float(walk[0, 3]), config).poses[:, 0]
                       for label, config in (("default", FitConfig(objective="paper")), ("hard", converged))}
            objective = Objective(body, sampled, converged)
            d_ratio = (objective.paper_D(tracked["hard"][every6].to(converged.dtype))
                       / objective.paper_D(from_truth.to(converged.dtype)))
            paper = published("walk", "P1+top", mm)
            paper = "-" if paper is None else f"{paper['mean']:.2f}"
            print(f"| {mm} | {name} | {ratio.mean():.3f} | {summary(body, walk[every6], from_truth)} | "
                  f"{summary(body, walk, tracked['default'])} | {summary(body, walk, tracked['hard'])} | "
                  f"{d_ratio.median():.3f} | {paper} |", flush=True)


if __name__ == "__main__":
    main()
