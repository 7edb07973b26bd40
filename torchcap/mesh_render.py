"""Exact silhouettes of a closed triangle mesh: a pixel is set iff the ray through its centre hits the mesh.

The test is done in each camera's *undistorted normalised plane* ``(x / z, y / z)``: a pinhole
maps every triangle in front of the camera to a straight-edged triangle there, and a pixel's ray
is the point its centre undistorts to (:func:`torchcap.cameras.pixel_rays`), so "the ray hits the
triangle" is exactly "the point lies in the projected triangle" (edges included), with or without
lens distortion. Pixels are tested in 16 x 16 tiles against the triangles whose bounding box meets
the tile's. Every vertex must lie in front of the camera (true for any camera that sees the
studio's active area); a mesh reaching behind a camera is refused.
"""

from __future__ import annotations

import torch

from torchcap.cameras import DTYPE, Rig, pixel_rays
from torchcap.errors import TorchcapError

TILE = 16


def _normalised_pixels(rig: Rig, camera: int) -> torch.Tensor:
    """``(H, W, 2)`` undistorted normalised coordinates of every pixel centre."""
    _, d_world = pixel_rays(rig, camera)
    d_cam = d_world @ rig.R[camera].T
    return d_cam[..., :2] / d_cam[..., 2:]


def _tiles(q: torch.Tensor):
    """Tile tables: ``(nT, TILE * TILE)`` flat pixel indices (-1 outside) and ``(nT, 4)`` bounding boxes."""
    h, w, _ = q.shape
    th, tw = -(-h // TILE), -(-w // TILE)
    jj, ii = torch.meshgrid(torch.arange(th * TILE), torch.arange(tw * TILE), indexing="ij")
    flat = torch.where((jj < h) & (ii < w), jj * w + ii, torch.full_like(jj, -1))
    tiles = flat.reshape(th, TILE, tw, TILE).permute(0, 2, 1, 3).reshape(th * tw, TILE * TILE)
    pts = q.reshape(-1, 2)[tiles.clamp_min(0)]  # (nT, 256, 2)
    valid = (tiles >= 0)[..., None]
    lo = torch.where(valid, pts, torch.full_like(pts, float("inf"))).amin(1)
    hi = torch.where(valid, pts, torch.full_like(pts, float("-inf"))).amax(1)
    return tiles, torch.cat([lo, hi], -1)


def _cross(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def render_mesh_camera(vertices: torch.Tensor, faces: torch.Tensor, rig: Rig, camera: int,
                       max_tests: int = 4_000_000) -> torch.Tensor:
    """Silhouettes ``(T, H, W)`` of ``T`` posed meshes (``vertices`` ``(T, V, 3)``, ``faces`` ``(F, 3)``) in one camera."""
    q = _normalised_pixels(rig, camera)
    h, w, _ = q.shape
    tiles, boxes = _tiles(q)
    q_flat = q.reshape(-1, 2)
    x_cam = vertices.to(DTYPE) @ rig.R[camera].T + rig.t[camera]  # (T, V, 3)
    if bool((x_cam[..., 2] <= 1e-9).any()):
        raise TorchcapError(f"camera {rig.names[camera]}: the mesh reaches behind the camera; cannot render it")
    p = x_cam[..., :2] / x_cam[..., 2:]  # (T, V, 2)
    out = torch.zeros(vertices.shape[0], h * w, dtype=torch.bool)
    for t in range(vertices.shape[0]):
        tri = p[t][faces]  # (F, 3, 2)
        t_lo, t_hi = tri.amin(1), tri.amax(1)  # (F, 2)
        meets = ((t_lo[None] <= boxes[:, None, 2:]) & (t_hi[None] >= boxes[:, None, :2])).all(-1)  # (nT, F)
        tile_id, face_id = meets.nonzero(as_tuple=True)
        step = max(1, max_tests // (TILE * TILE))
        for s in range(0, len(tile_id), step):
            pix = tiles[tile_id[s:s + step]]  # (P, 256)
            a, b, c = (tri[face_id[s:s + step], k][:, None] for k in range(3))  # (P, 1, 2)
            x = q_flat[pix.clamp_min(0)]  # (P, 256, 2)
            e0, e1, e2 = _cross(b - a, x - a), _cross(c - b, x - b), _cross(a - c, x - c)
            hit = (((e0 >= 0) & (e1 >= 0) & (e2 >= 0)) | ((e0 <= 0) & (e1 <= 0) & (e2 <= 0))) & (pix >= 0)
            out[t, pix[hit]] = True
    return out.reshape(-1, h, w)


def render_mesh(vertices: torch.Tensor, faces: torch.Tensor, rig: Rig) -> torch.Tensor:
    """Silhouettes ``(T, C, H, W)`` of posed meshes in every camera of a fixed rig (padded to the largest image)."""
    w, h = (int(v) for v in rig.sizes.max(0).values)
    out = torch.zeros(vertices.shape[0], len(rig), h, w, dtype=torch.bool)
    for c in range(len(rig)):
        sil = render_mesh_camera(vertices, faces, rig, c)
        out[:, c, :sil.shape[1], :sil.shape[2]] = sil
    return out
