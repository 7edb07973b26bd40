"""What the viewer shows, as plain arrays: dummies, hulls, cameras and per-frame figures of one sequence.

A :class:`Sequence` is a run of frames of one configuration (a sweep row, or a ``render`` folder with an
optional ``capture`` result); the page (:mod:`torchcap.view.page`) holds one or several of them. Positions
are stored in whole millimetres as int16 (the studio spans a few metres), hull voxels as their uint16 lattice
indices: a 42-frame walk stays well under a megabyte before compression.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from torchcap.cameras import Rig
from torchcap.carving.carve import Hull

#: a frustum is drawn to this fraction of its camera's distance from the active area's centre
FRUSTUM_FRACTION = 0.12


@dataclass
class Sequence:
    """One configuration's frames as the page draws them.

    Attributes:
        title: the row's name (motion, rig, voxel, objective).
        frames: ``T`` frame numbers.
        faces: ``(F, 3)`` int32 triangles of the body's mesh (the same at every frame).
        true_mm: ``(T, V, 3)`` int16 true dummy vertices, mm.
        fitted_mm: ``(T, V, 3)`` int16 fitted dummy vertices, mm, or None (no fit to show).
        voxel_m: voxel size, metres; ``origin_m`` the grid's lower corner.
        voxels: per frame, ``(N_t, 3)`` uint16 lattice indices of the hull's boundary voxels.
        cameras: camera names; ``frusta_mm`` ``(T, C, 5, 3)`` int16: each camera's centre, then the four image
            corners (:func:`frusta`; per frame: a moving rig's cameras move).
        active: the active area ``(x0, y0, z0, x1, y1, z1)``, metres.
        figures: per-frame readouts, name -> ``T`` floats (NaN where unknown), e.g. posture error and volume ratio.
    """

    title: str
    frames: list[int]
    faces: np.ndarray
    true_mm: np.ndarray
    fitted_mm: np.ndarray | None
    voxel_m: float
    origin_m: tuple[float, float, float]
    voxels: list[np.ndarray]
    cameras: list[str]
    frusta_mm: np.ndarray
    active: tuple[float, ...]
    figures: dict[str, list[float]] = field(default_factory=dict)


def to_mm(points: np.ndarray | torch.Tensor) -> np.ndarray:
    """Metres ``(*, 3)`` to int16 millimetres (rounded; the studio is within +-32 m)."""
    mm = np.rint(np.asarray(points, dtype=np.float64) * 1000.0)
    return np.clip(mm, -32767, 32767).astype(np.int16)


def posed_vertices(body, poses: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """The body's mesh at every posture ``(T, P)``: faces ``(F, 3)`` int32 and vertices ``(T, V, 3)`` int16 mm."""
    faces = None
    vertices = []
    for pose in poses:
        mesh = body.posed_mesh(pose)
        if faces is None:
            faces = np.asarray(mesh.faces, dtype=np.int32)
        vertices.append(to_mm(mesh.vertices))
    assert faces is not None, "no postures"
    return faces, np.stack(vertices)


def frusta(rig: Rig, centre, fraction: float = FRUSTUM_FRACTION) -> np.ndarray:
    """``(C, 5, 3)`` metres: each camera's centre, then its image corners (pinhole, distortion ignored) at a depth
    along the optical axis of ``fraction`` of its distance to the point ``centre`` ``(3,)``, in the order
    top-left, top-right, bottom-right, bottom-left (a far camera's frustum stays visible)."""
    k_inv = torch.linalg.inv(rig.K.to(torch.float64))  # (C, 3, 3)
    w, h = rig.sizes[:, 0].to(torch.float64), rig.sizes[:, 1].to(torch.float64)
    lo, ones = torch.full_like(w, -0.5), torch.ones_like(w)  # pixel centres are whole: the image spans -0.5..W-0.5
    corners = torch.stack([torch.stack([lo, lo, ones], -1), torch.stack([w - 0.5, lo, ones], -1),
                           torch.stack([w - 0.5, h - 0.5, ones], -1), torch.stack([lo, h - 0.5, ones], -1)], 1)
    rays = corners @ k_inv.transpose(1, 2)  # camera frame, z = 1
    centres = rig.centres.to(torch.float64)
    depth = fraction * (centres - torch.as_tensor(centre, dtype=torch.float64)).norm(dim=1)  # (C,)
    world = (depth[:, None, None] * rays) @ rig.R.to(torch.float64)  # R^T ray, row vectors
    return torch.cat([centres[:, None], centres[:, None] + world], 1).numpy()


def hull_voxels(hull: Hull) -> np.ndarray:
    """``(N, 3)`` uint16 lattice indices of the hull's boundary voxels (its surface layer: what one sees)."""
    return hull.boundary_index.numpy().astype(np.uint16)


def build_sequence(title: str, body, frames: list[int], true_poses: torch.Tensor, fitted_poses: torch.Tensor | None,
                   rigs: list[Rig], hulls: list[Hull], active: tuple[float, ...],
                   figures: dict[str, list[float]] | None = None) -> Sequence:
    """A :class:`Sequence` from postures ``(T, P)``, per-frame rigs and hulls (``T`` of each)."""
    if not (len(frames) == true_poses.shape[0] == len(rigs) == len(hulls)):
        raise ValueError("frames, postures, rigs and hulls must have one entry per frame")
    faces, true_mm = posed_vertices(body, true_poses)
    fitted_mm = None if fitted_poses is None else posed_vertices(body, fitted_poses)[1]
    grid = hulls[0].grid
    middle = [(active[k] + active[k + 3]) / 2 for k in range(3)]
    return Sequence(title=title, frames=list(frames), faces=faces, true_mm=true_mm, fitted_mm=fitted_mm,
                    voxel_m=grid.voxel_size, origin_m=grid.origin, voxels=[hull_voxels(h) for h in hulls],
                    cameras=list(rigs[0].names), frusta_mm=np.stack([to_mm(frusta(r, middle)) for r in rigs]),
                    active=tuple(float(a) for a in active), figures=dict(figures or {}))
