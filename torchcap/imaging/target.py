"""A surveyed calibration object and the pixels where each camera detects its markers.

The object is a cube frame: markers at its 8 corners and evenly along its 12 edges, :data:`PER_EDGE` inside each
edge, 44 in all, so that every camera sees points at many depths (a non-planar object, as a linear estimate of a
full camera needs). The studio sets it down on a 3 x 3 grid of surveyed floor marks (:func:`studio_object`),
one shot per mark: one placement pins a camera's distance and focal length poorly (measured over 6 noise draws
on P1+top with a lens: a 2.4 m box frame leaves centres up to 27 mm off, focal 0.52 %; the nine placements at
most 4.6 mm and 0.16 %, docs/real-cameras.md). Detected pixels are the exact projections through each camera's
lens plus Gaussian noise; markers outside a camera's image (with a small margin) or behind it are not detected.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import torch

from torchcap.cameras import DTYPE, Rig, RigBatch, project

PER_EDGE = 3
#: the cube's edge and the spacing of its floor marks (m)
EDGE_M, SPACING_M = 1.2, 1.5
#: detections closer than this to the image's border (pixels) are dropped, as a detector would
MARGIN_PX = 4.0


def box_frame(low: tuple[float, float, float], high: tuple[float, float, float]) -> torch.Tensor:
    """``(M, 3)`` marker positions on the corners and edges of the box ``low`` to ``high`` (metres)."""
    lo, hi = np.asarray(low, float), np.asarray(high, float)
    corners = [np.where(np.asarray(bits) > 0, hi, lo) for bits in itertools.product((0, 1), repeat=3)]
    points = list(corners)
    for a, b in itertools.combinations(range(8), 2):
        if bin(a ^ b).count("1") == 1:  # an edge joins corners differing in one coordinate
            for k in range(1, PER_EDGE + 1):
                s = k / (PER_EDGE + 1)
                points.append((1 - s) * corners[a] + s * corners[b])
    return torch.tensor(np.asarray(points), dtype=DTYPE)


def studio_object(middle: tuple[float, float]) -> torch.Tensor:
    """``(9 M, 3)`` the markers of the cube frame at each of 9 floor marks around ``middle`` ``(x, y)``."""
    half = EDGE_M / 2
    return torch.cat([box_frame((x - half, y - half, 0.0), (x + half, y + half, EDGE_M))
                      for x in (middle[0] - SPACING_M, middle[0], middle[0] + SPACING_M)
                      for y in (middle[1] - SPACING_M, middle[1], middle[1] + SPACING_M)])


def detect(points: torch.Tensor, rig: Rig, noise_px: float, seed: int = 0) -> list[dict[int, tuple[float, float]]]:
    """Per camera, ``{marker index: (u, v)}`` of the markers it detects, with ``noise_px`` Gaussian noise."""
    uv, depth = project(points[None], RigBatch.stack([rig]))
    rng = np.random.default_rng(seed)
    out = []
    for c in range(len(rig)):
        w, h = (float(s) for s in rig.sizes[c])
        noisy = uv[0, c].numpy() + rng.normal(0.0, noise_px, size=(len(points), 2))
        seen = (depth[0, c].numpy() > 0) & (noisy[:, 0] >= MARGIN_PX) & (noisy[:, 0] <= w - 1 - MARGIN_PX) \
            & (noisy[:, 1] >= MARGIN_PX) & (noisy[:, 1] <= h - 1 - MARGIN_PX)
        out.append({i: (float(noisy[i, 0]), float(noisy[i, 1])) for i in np.flatnonzero(seen).tolist()})
    return out


def write_target(folder: Path, points: torch.Tensor, rig: Rig, detections: list[dict[int, tuple[float, float]]]
                 ) -> None:
    """``folder/world.csv`` (``id,x,y,z``) and ``folder/pixels/<camera>.csv`` (``id,u,v``), ids ``m00``..."""
    (folder / "pixels").mkdir(parents=True, exist_ok=True)
    lines = ["id,x,y,z"] + [f"m{i:03d},{x:.6f},{y:.6f},{z:.6f}" for i, (x, y, z) in enumerate(points.tolist())]
    (folder / "world.csv").write_text("\n".join(lines) + "\n")
    for name, seen in zip(rig.names, detections):
        rows = ["id,u,v"] + [f"m{i:03d},{u:.4f},{v:.4f}" for i, (u, v) in sorted(seen.items())]
        (folder / "pixels" / f"{name}.csv").write_text("\n".join(rows) + "\n")
