"""Exact silhouettes of a closed triangle mesh: a pixel is set iff the ray through its centre hits the mesh.

The test is done in each camera's *undistorted normalised plane* ``(x / z, y / z)``: a pinhole
maps every triangle in front of the camera to a straight-edged triangle there, and a pixel's ray
is the point its centre undistorts to (:func:`torchcap.cameras.pixel_rays`), so "the ray hits the
triangle" is exactly "the point lies in the projected triangle" (edges included), with or without
lens distortion. Pixels are tested in 16 x 16 tiles against the triangles whose bounding box meets
the tile's, every frame of a batch at once; a camera without distortion, whose pixels are an affine
image of that plane, tests each triangle against the pixels of its own bounding box instead (same
predicate, far fewer tests). Every vertex must lie in front of the camera (true for any camera that sees the
studio's active area); a mesh reaching behind a camera is refused.

A closed, consistently oriented mesh (``closed=True``, as the mesh dummy's) skips its back-facing triangles: of
a closed surface, even a self-intersecting one, the front-facing triangles' projections cover every point that the
back-facing ones cover (the ray of a point in general position crosses as many front-facing as back-facing
triangles, since it starts outside the surface, every vertex being in front of the camera, and ends outside it;
and each projection is closed), so the silhouette is the same with half the tests (tested to the pixel
on random postures; the argument holds for either orientation). A triangle is back-facing when its signed area in
the normalised plane, which has the sign of ``n . a`` for its normal ``n`` and corner ``a`` in camera coordinates,
is positive beyond any rounding (:data:`BACK_FACING_MARGIN`); nearly edge-on triangles are kept.
"""

from __future__ import annotations

import torch

from torchcap.cameras import DTYPE, Rig, perspective, pixel_coordinates, pixel_rays
from torchcap.errors import TorchcapError

TILE = 16

#: A triangle is skipped as back-facing (``closed=True``) when its signed area in the normalised plane exceeds this
#: fraction of the product of its two edges' lengths (rounding errs by about 1e-14 of it): a front-facing triangle is
#: never skipped, whatever the rounding.
BACK_FACING_MARGIN = 1e-9

#: Frames rendered per pass by :func:`render_dummy`: the bounding-box pass gains nothing from more, as its
#: tables outgrow the caches (measured: docs/performance.md).
FRAMES_PER_PASS = 2


def normalised_pixels(rig: Rig, camera: int) -> torch.Tensor:
    """``(H, W, 2)`` undistorted normalised coordinates of every pixel centre (a camera's rays; computed once per
    rig by :func:`render_dummy` and passed to every pass)."""
    _, d_world = pixel_rays(rig, camera)
    return perspective(d_world @ rig.R[camera].T)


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


def _inside(corners: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """Do points ``x`` ``(Q, N, 2)`` lie in triangles ``corners`` ``(Q, 3, 2)`` (edges included, either winding)?"""
    a, b, c = (corners[:, k, None] for k in range(3))  # (Q, 1, 2)
    e0, e1, e2 = _cross(b - a, x - a), _cross(c - b, x - b), _cross(a - c, x - c)
    return ((e0 >= 0) & (e1 >= 0) & (e2 >= 0)) | ((e0 <= 0) & (e1 <= 0) & (e2 <= 0))


def back_facing(tri: torch.Tensor) -> torch.Tensor:
    """``(*)`` True for the triangles ``(*, 3, 2)`` of an outward-oriented mesh in the normalised plane that face
    away from the camera beyond any rounding (module docstring)."""
    e1, e2 = tri[..., 1, :] - tri[..., 0, :], tri[..., 2, :] - tri[..., 0, :]
    return _cross(e1, e2) > BACK_FACING_MARGIN * e1.norm(dim=-1) * e2.norm(dim=-1)


def _boxes_pass(out: torch.Tensor, tri: torch.Tensor, q_flat: torch.Tensor, K: torch.Tensor, h: int, w: int,
                max_tests: int, keep: torch.Tensor | None = None) -> None:
    """Without lens distortion pixels are an affine image of the normalised plane, so each triangle need only
    test the pixels of its own bounding box (widened by a pixel against rounding) with the same predicate.
    ``keep`` ``(T, F)``: the triangles to test (default all)."""
    u, v = pixel_coordinates(tri, K)  # (T, F, 3) each
    u0 = (u.amin(-1).floor() - 1).clamp(0, w - 1).long()
    u1 = (u.amax(-1).ceil() + 1).clamp(0, w - 1).long()
    v0 = (v.amin(-1).floor() - 1).clamp(0, h - 1).long()
    v1 = (v.amax(-1).ceil() + 1).clamp(0, h - 1).long()
    seen = (u.amax(-1) >= -1) & (u.amin(-1) <= w) & (v.amax(-1) >= -1) & (v.amin(-1) <= h)
    if keep is not None:
        seen &= keep
    frame_id, face_id = seen.nonzero(as_tuple=True)
    width = (u1 - u0 + 1)[frame_id, face_id]
    count = width * (v1 - v0 + 1)[frame_id, face_id]
    ends = count.cumsum(0)
    start = 0
    while start < len(count):  # chunks of about max_tests pixel tests
        base = int(ends[start - 1]) if start else 0
        stop = max(start + 1, int(torch.searchsorted(ends, base + max_tests, right=True)))
        sel = torch.arange(start, stop)
        n = count[sel]
        owner = torch.repeat_interleave(sel, n)  # (Q,) which (frame, face) each test belongs to
        k = torch.arange(len(owner)) - torch.repeat_interleave(ends[sel] - n - base, n)  # test index within its box
        fr, fa = frame_id[owner], face_id[owner]
        pix = (v0[fr, fa] + k // width[owner]) * w + u0[fr, fa] + k % width[owner]
        hit = _inside(tri[fr, fa], q_flat[pix][:, None])[:, 0]
        out[fr[hit] * (h * w) + pix[hit]] = True
        start = stop


def render_mesh_camera(vertices: torch.Tensor, faces: torch.Tensor, rig: Rig, camera: int,
                       max_tests: int = 4_000_000, tiles_only: bool = False, closed: bool = False,
                       pixels: torch.Tensor | None = None) -> torch.Tensor:
    """Silhouettes ``(T, H, W)`` of ``T`` posed meshes (``vertices`` ``(T, V, 3)``, ``faces`` ``(F, 3)``) in one camera.

    All frames are tested together: every (frame, tile, triangle) whose bounding boxes meet is one
    test of the tile's pixels, done in chunks of ``max_tests`` pixel tests; without distortion (and
    unless ``tiles_only``) each triangle tests the pixels of its own bounding box instead. ``closed``: the mesh
    is closed and consistently oriented, so its back-facing triangles are skipped (module docstring).
    ``pixels``: the camera's :func:`normalised_pixels`, if already computed.
    """
    q = normalised_pixels(rig, camera) if pixels is None else pixels
    h, w, _ = q.shape
    q_flat = q.reshape(-1, 2)
    x_cam = vertices.to(DTYPE) @ rig.R[camera].T + rig.t[camera]  # (T, V, 3)
    if bool((x_cam[..., 2] <= 1e-9).any()):
        raise TorchcapError(f"camera {rig.names[camera]}: the mesh reaches behind the camera; cannot render it")
    p = perspective(x_cam)  # (T, V, 2)
    n_frames, n_faces = vertices.shape[0], faces.shape[0]
    out = torch.zeros(n_frames * h * w, dtype=torch.bool)
    tri = p[:, faces]  # (T, F, 3, 2)
    keep = ~back_facing(tri) if closed else None  # (T, F)
    if not tiles_only and not rig[camera].has_distortion:
        _boxes_pass(out, tri, q_flat, rig.K[camera], h, w, max_tests, keep)
        return out.reshape(-1, h, w)
    tiles, boxes = _tiles(q)
    t_lo, t_hi = tri.amin(2), tri.amax(2)  # (T, F, 2)
    frames_per_pass = max(1, 2**26 // max(1, boxes.shape[0] * n_faces))  # bounds the (T, tiles, F) table
    step = max(1, max_tests // (TILE * TILE))
    for f0 in range(0, n_frames, frames_per_pass):
        lo, hi = t_lo[f0:f0 + frames_per_pass, None], t_hi[f0:f0 + frames_per_pass, None]  # (t, 1, F, 2)
        meets = ((lo <= boxes[None, :, None, 2:]) & (hi >= boxes[None, :, None, :2])).all(-1)  # (t, nT, F)
        if keep is not None:
            meets &= keep[f0:f0 + frames_per_pass, None]
        frame_id, tile_id, face_id = meets.nonzero(as_tuple=True)
        frame_id = frame_id + f0
        for s in range(0, len(tile_id), step):
            pix = tiles[tile_id[s:s + step]]  # (Q, 256)
            corners = tri[frame_id[s:s + step], face_id[s:s + step]]  # (Q, 3, 2)
            hit = _inside(corners, q_flat[pix.clamp_min(0)]) & (pix >= 0)
            flat = frame_id[s:s + step, None] * (h * w) + pix
            out[flat[hit]] = True
    return out.reshape(-1, h, w)


def render_mesh(vertices: torch.Tensor, faces: torch.Tensor, rig: Rig, closed: bool = False,
                pixels: list[torch.Tensor] | None = None) -> torch.Tensor:
    """Silhouettes ``(T, C, H, W)`` of posed meshes in every camera of a fixed rig (padded to the largest image);
    ``closed`` and ``pixels`` (one per camera) as in :func:`render_mesh_camera`."""
    w, h = (int(v) for v in rig.sizes.max(0).values)
    out = torch.zeros(vertices.shape[0], len(rig), h, w, dtype=torch.bool)
    for c in range(len(rig)):
        sil = render_mesh_camera(vertices, faces, rig, c, closed=closed, pixels=None if pixels is None else pixels[c])
        out[:, c, :sil.shape[1], :sil.shape[2]] = sil
    return out


def render_dummy(dummy, poses: torch.Tensor, rigs: Rig | list[Rig], chunk: int = FRAMES_PER_PASS) -> torch.Tensor:
    """Silhouettes ``(T, C, H, W)`` of the mesh dummy's ``(T, 32)`` postures (:meth:`MeshDummy.render`); each
    rig's pixel rays are computed once for all its passes (the dummy's surface is closed and outward-oriented)."""
    from torchcap.bodies.base import render_by_rig

    poses = poses.to(DTYPE)
    pixels: dict[int, list[torch.Tensor]] = {}

    def draw(part: torch.Tensor, rig: Rig) -> torch.Tensor:
        if id(rig) not in pixels:
            pixels[id(rig)] = [normalised_pixels(rig, c) for c in range(len(rig))]
        return render_mesh(dummy.vertices(poses[part]), dummy.faces, rig, closed=True, pixels=pixels[id(rig)])

    return render_by_rig(poses, rigs, chunk, draw)
