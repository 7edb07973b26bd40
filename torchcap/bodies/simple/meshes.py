"""Triangle meshes of the dummies' solids (trimesh): posed for looking at them (PLY/OBJ/GLB export), and sampled."""

from __future__ import annotations

import logging
import math

import numpy as np
import torch
import trimesh

from torchcap.bodies.simple.model import SimpleDummy


def _rounded_rectangle(half_x: float, half_y: float, corner: float, per_corner: int) -> np.ndarray:
    """``(4 * per_corner, 2)`` counter-clockwise outline of a rounded rectangle."""
    pts = []
    centres = [(half_x - corner, half_y - corner), (-half_x + corner, half_y - corner),
               (-half_x + corner, -half_y + corner), (half_x - corner, -half_y + corner)]
    for q, (cx, cy) in enumerate(centres):
        for i in range(per_corner):
            a = q * math.pi / 2 + i * (math.pi / 2) / (per_corner - 1)
            pts.append((cx + corner * math.cos(a), cy + corner * math.sin(a)))
    return np.asarray(pts)


def prism(outline: np.ndarray, length: float) -> trimesh.Trimesh:
    """Closed prism over a convex counter-clockwise ``outline`` ``(P, 2)``, z from 0 to ``length``."""
    p = len(outline)
    bottom = np.c_[outline, np.zeros(p)]
    top = np.c_[outline, np.full(p, length)]
    verts = np.vstack([bottom, top, [[0, 0, 0], [0, 0, length]]])
    faces = []
    for i in range(p):
        n = (i + 1) % p
        faces += [[i, n, p + n], [i, p + n, p + i]]  # side
        faces += [[2 * p, n, i], [2 * p + 1, p + i, p + n]]  # caps
    return trimesh.Trimesh(verts, np.asarray(faces), process=True)


def solid_meshes(body: SimpleDummy, sections: int = 24) -> list[trimesh.Trimesh]:
    """The 14 solids in their local frames (axis along z from 0 to the length)."""
    meshes = []
    half_depth, half_width, corner = body.trunk
    meshes.append(prism(_rounded_rectangle(half_depth, half_width, corner, sections // 4 + 1), float(body.lengths[0])))
    for j in range(1, len(body.segment_names)):
        circle = np.stack([np.cos(np.linspace(0, 2 * np.pi, sections, endpoint=False)),
                           np.sin(np.linspace(0, 2 * np.pi, sections, endpoint=False))], -1)
        meshes.append(prism(float(body.radii[j]) * circle, float(body.lengths[j])))
    return meshes


def even_surface_samples(mesh: trimesh.Trimesh, count: int, seed: int) -> np.ndarray:
    """Up to ``count`` roughly evenly spaced points on ``mesh``, ``(n, 3)`` with ``n <= count`` (deterministic).

    trimesh's rejection sampler (``sample_surface_even``) with its warning when it keeps fewer than ``count``
    held back: callers ask for more points than they keep and handle a short answer themselves."""
    quiet = _DropShortSampleWarning()
    logger = logging.getLogger(trimesh.sample.__name__)  # the sampler's own logger
    logger.addFilter(quiet)
    try:
        points, _ = trimesh.sample.sample_surface_even(mesh, count, seed=seed)
    finally:
        logger.removeFilter(quiet)
    return points


class _DropShortSampleWarning(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return not record.getMessage().startswith("only got ")


def posture_mesh(body: SimpleDummy, pose: torch.Tensor, sections: int = 24) -> trimesh.Trimesh:
    """One triangle mesh of the posed dummy (its 14 closed solids, not merged by boolean union).

    Args:
        pose: ``(32,)`` posture.
    """
    sk = body(pose.reshape(1, -1).to(torch.float64))
    parts = []
    for j, mesh in enumerate(solid_meshes(body, sections)):
        transform = np.eye(4)
        transform[:3, :3] = sk.frames[0, j].numpy()
        transform[:3, 3] = sk.starts[0, j].numpy()
        parts.append(mesh.copy().apply_transform(transform))
    return trimesh.util.concatenate(parts)  # type: ignore[return-value]  # Trimesh parts concatenate to a Trimesh
