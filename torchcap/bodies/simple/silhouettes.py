"""Exact binary silhouettes by ray casting against the dummy's analytic solids.

A pixel is set iff the ray through its centre (u = i, v = j, distortion
inverted) meets a solid in front of the camera. Solids are unions of
*primitives* in their segment's solid frame, each a finite prism over z in
[0, L]: a cylinder (radius r about a local offset) or a box (half extents).
The trunk's rounded-rectangle prism is exactly the union of two boxes and four
corner cylinders. A ray meets a primitive iff the intersection of its
parameter intervals (radial or slab in x and y, slab in z, and t >= 0) is not
empty: closed form, no sampling.

Speed comes from culling, which never changes the result: the image is cut
into 16 x 16 tiles, each tile's rays lie in a cone (axis, half angle measured
over the tile's own rays), and only (tile, segment) pairs whose cone meets the
segment's bounding sphere are cast exactly.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import torch

from torchcap.bodies.simple.distances import bounding_radii
from torchcap.bodies.simple.model import SimpleDummy
from torchcap.cameras import DTYPE, Rig, pixel_rays

TILE = 16
CYLINDER, BOX = 0, 1


@dataclass
class Primitives:
    """Static description of ``P`` primitives attached to ``J`` segments.

    Attributes:
        segment: ``(P,)`` long, the segment each primitive belongs to.
        kind: ``(P,)`` long, :data:`CYLINDER` or :data:`BOX`.
        offset: ``(P, 2)`` local xy offset of a cylinder's axis (0 for boxes).
        size: ``(P, 2)`` cylinder radius (both entries) or box half extents (x, y).
        length: ``(J,)`` segment lengths (the prisms span local z in [0, length]).
        reach: ``(J,)`` bounding-sphere radii about the segment midpoints.
    """

    segment: torch.Tensor
    kind: torch.Tensor
    offset: torch.Tensor
    size: torch.Tensor
    length: torch.Tensor
    reach: torch.Tensor


def dummy_primitives(body: SimpleDummy) -> Primitives:
    """The simple dummy as 19 primitives: 13 limb cylinders and the trunk's 2 boxes + 4 cylinders."""
    hd, hw, rc = body.trunk
    seg, kind, offset, size = [], [], [], []
    seg += [0, 0]
    kind += [BOX, BOX]
    offset += [(0.0, 0.0), (0.0, 0.0)]
    size += [(hd, hw - rc), (hd - rc, hw)]
    for sx in (-1, 1):
        for sy in (-1, 1):
            seg.append(0)
            kind.append(CYLINDER)
            offset.append((sx * (hd - rc), sy * (hw - rc)))
            size.append((rc, rc))
    for j in range(1, len(body.segment_names)):
        r = float(body.radii[j])
        seg.append(j)
        kind.append(CYLINDER)
        offset.append((0.0, 0.0))
        size.append((r, r))
    return Primitives(
        torch.tensor(seg), torch.tensor(kind), torch.tensor(offset, dtype=DTYPE), torch.tensor(size, dtype=DTYPE),
        body.lengths.to(DTYPE), bounding_radii(body).to(DTYPE),
    )


def _slab(o: torch.Tensor, d: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Parameter interval where ``lo <= o + t d <= hi`` (empty as lo > hi)."""
    parallel = d.abs() < 1e-15
    safe = torch.where(parallel, torch.ones_like(d), d)
    ta, tb = (lo - o) / safe, (hi - o) / safe
    inside = (o >= lo) & (o <= hi)
    inf = torch.full_like(o, float("inf"))
    t0 = torch.where(parallel, torch.where(inside, -inf, inf), torch.minimum(ta, tb))
    t1 = torch.where(parallel, torch.where(inside, inf, -inf), torch.maximum(ta, tb))
    return t0, t1


def _disc(ox, oy, dx, dy, radius) -> tuple[torch.Tensor, torch.Tensor]:
    """Parameter interval where ``(ox + t dx)^2 + (oy + t dy)^2 <= radius^2``."""
    a = dx * dx + dy * dy
    b = ox * dx + oy * dy
    c = ox * ox + oy * oy - radius * radius
    disc = b * b - a * c
    parallel = a < 1e-30
    inf = torch.full_like(ox, float("inf"))
    root = torch.sqrt(disc.clamp_min(0))
    safe_a = torch.where(parallel, torch.ones_like(a), a)
    t0 = torch.where(disc < 0, inf, (-b - root) / safe_a)
    t1 = torch.where(disc < 0, -inf, (-b + root) / safe_a)
    t0 = torch.where(parallel, torch.where(c <= 0, -inf, inf), t0)
    t1 = torch.where(parallel, torch.where(c <= 0, inf, -inf), t1)
    return t0, t1


def ray_hits(origin: torch.Tensor, direction: torch.Tensor, kind: torch.Tensor, offset: torch.Tensor,
             size: torch.Tensor, length: torch.Tensor) -> torch.Tensor:
    """Whether rays meet primitives, everything already in the primitive's local frame.

    Args:
        origin, direction: ``(K, 3)`` local ray origins and directions.
        kind: ``(K,)``; offset, size: ``(K, 2)``; length: ``(K,)``.

    Returns:
        ``(K,)`` booleans: some ``t >= 0`` lies inside the primitive.
    """
    ox, oy, oz = (origin[:, i] for i in range(3))
    dx, dy, dz = (direction[:, i] for i in range(3))
    ox, oy = ox - offset[:, 0], oy - offset[:, 1]
    zero = torch.zeros_like(length)
    z0, z1 = _slab(oz, dz, zero, length)
    c0, c1 = _disc(ox, oy, dx, dy, size[:, 0])
    x0, x1 = _slab(ox, dx, -size[:, 0], size[:, 0])
    y0, y1 = _slab(oy, dy, -size[:, 1], size[:, 1])
    is_box = kind == BOX
    lo = torch.where(is_box, torch.maximum(x0, y0), c0)
    hi = torch.where(is_box, torch.minimum(x1, y1), c1)
    lo = torch.maximum(torch.maximum(lo, z0), zero)
    hi = torch.minimum(hi, z1)
    return lo <= hi


@dataclass
class _CameraTiles:
    origin: torch.Tensor  # (3,)
    directions: torch.Tensor  # (H * W, 3)
    tile_pixels: torch.Tensor  # (nT, TILE * TILE) flat pixel index, -1 outside the image
    axis: torch.Tensor  # (nT, 3) unit cone axes
    half_angle: torch.Tensor  # (nT,) radians


def _camera_tiles(rig: Rig, camera: int) -> _CameraTiles:
    origin, dirs = pixel_rays(rig, camera)
    h, w, _ = dirs.shape
    th, tw = -(-h // TILE), -(-w // TILE)
    jj, ii = torch.meshgrid(torch.arange(th * TILE), torch.arange(tw * TILE), indexing="ij")
    flat = torch.where((jj < h) & (ii < w), jj * w + ii, torch.full_like(jj, -1))
    tiles = flat.reshape(th, TILE, tw, TILE).permute(0, 2, 1, 3).reshape(th * tw, TILE * TILE)
    dirs = dirs.reshape(-1, 3)
    valid = tiles >= 0
    tile_dirs = dirs[tiles.clamp_min(0)] * valid[..., None]  # (nT, 256, 3)
    axis = tile_dirs.sum(1)
    axis = axis / axis.norm(dim=-1, keepdim=True)
    cos = (tile_dirs * axis[:, None]).sum(-1).masked_fill(~valid, 1.0)
    half_angle = torch.arccos(cos.clamp(-1, 1)).amax(1) + 1e-9
    return _CameraTiles(origin, dirs, tiles, axis, half_angle)


_TILE_CACHE: OrderedDict[tuple, _CameraTiles] = OrderedDict()
_TILE_CACHE_SIZE = 64


def _tiles(rig: Rig, camera: int) -> _CameraTiles:
    """Ray and tile tables of one camera, cached by its calibration values (least recently used out)."""
    key = (tuple(rig.K[camera].flatten().tolist()), tuple(rig.R[camera].flatten().tolist()),
           tuple(rig.t[camera].tolist()), tuple(rig.dist[camera].tolist()), tuple(rig.sizes[camera].tolist()),
           bool(rig.fisheye_mask[camera]))
    if key in _TILE_CACHE:
        _TILE_CACHE.move_to_end(key)
        return _TILE_CACHE[key]
    tiles = _camera_tiles(rig, camera)
    _TILE_CACHE[key] = tiles
    if len(_TILE_CACHE) > _TILE_CACHE_SIZE:
        _TILE_CACHE.popitem(last=False)
    return tiles


def render_camera(prims: Primitives, starts: torch.Tensor, frames: torch.Tensor, rig: Rig, camera: int,
                  max_pairs: int = 2_000_000) -> torch.Tensor:
    """Silhouettes of ``F`` posed primitive sets in one camera.

    Args:
        starts: ``(F, J, 3)`` segment start points; frames: ``(F, J, 3, 3)`` solid frames.
        max_pairs: bound on (ray, primitive) pairs tested at once (memory).

    Returns:
        ``(F, H, W)`` booleans.
    """
    tiles = _tiles(rig, camera)
    w, h = (int(s) for s in rig.sizes[camera])
    n_frames, n_seg = starts.shape[:2]
    mids = starts + 0.5 * prims.length[None, :, None] * frames[..., 2]  # (F, J, 3)
    to_mid = mids - tiles.origin  # (F, J, 3)
    dist = to_mid.norm(dim=-1)
    reach = prims.reach[None].expand_as(dist)
    angle = torch.arccos(((to_mid / dist[..., None]) @ tiles.axis.T).clamp(-1, 1))  # (F, J, nT)
    spread = torch.arcsin((reach / dist).clamp(max=1.0))
    near = (dist <= reach)[..., None]
    candidates = near | (angle <= tiles.half_angle[None, None] + spread[..., None])
    f_idx, j_idx, tile_idx = torch.nonzero(candidates, as_tuple=True)
    # expand segments to their primitives
    prim_of_seg = [torch.nonzero(prims.segment == j)[:, 0] for j in range(n_seg)]
    counts = torch.tensor([len(p) for p in prim_of_seg])
    rep = counts[j_idx]
    f_idx, tile_idx = f_idx.repeat_interleave(rep), tile_idx.repeat_interleave(rep)
    prim_idx = torch.cat([prim_of_seg[j] for j in j_idx.tolist()]) if len(j_idx) else torch.zeros(0, dtype=torch.long)
    out = torch.zeros(n_frames, h * w, dtype=torch.bool)
    per_tile = TILE * TILE
    step = max(1, max_pairs // per_tile)
    for s in range(0, len(prim_idx), step):
        f, tile, p = f_idx[s:s + step], tile_idx[s:s + step], prim_idx[s:s + step]
        pix = tiles.tile_pixels[tile]  # (K, 256)
        valid = pix >= 0
        f, p, pix = f[:, None].expand_as(pix)[valid], p[:, None].expand_as(pix)[valid], pix[valid]
        j = prims.segment[p]
        frame = frames[f, j]  # (K, 3, 3)
        o_local = torch.einsum("kij,ki->kj", frame, tiles.origin - starts[f, j])
        d_local = torch.einsum("kij,ki->kj", frame, tiles.directions[pix])
        hit = ray_hits(o_local, d_local, prims.kind[p], prims.offset[p], prims.size[p], prims.length[j])
        out[f[hit], pix[hit]] = True
    return out.reshape(n_frames, h, w)


def render(body: SimpleDummy, poses: torch.Tensor, rigs: Rig | list[Rig], chunk: int = 16) -> torch.Tensor:
    """Binary silhouettes of postures seen by a rig (:meth:`torchcap.bodies.base.Body.render`).

    Args:
        poses: ``(T, 32)`` postures.
        rigs: one :class:`Rig` for every frame, or a list of ``T`` rigs of the same
            camera count (a moving rig such as ORT).
        chunk: frames posed at once.

    Returns:
        ``(T, C, H, W)`` booleans, ``H, W`` the largest image size of the rig (pixels
        beyond a smaller camera's own size are False).
    """
    from torchcap.bodies.base import render_by_rig

    poses = poses.to(DTYPE)
    prims = dummy_primitives(body)
    sk = body(poses)

    def draw(part: torch.Tensor, rig: Rig) -> torch.Tensor:
        w_max, h_max = (int(v) for v in rig.sizes.max(0).values)
        out = torch.zeros(len(part), len(rig), h_max, w_max, dtype=torch.bool)
        for c in range(len(rig)):
            w, h = (int(s) for s in rig.sizes[c])
            out[:, c, :h, :w] = render_camera(prims, sk.starts[part], sk.frames[part], rig, c)
        return out

    return render_by_rig(poses, rigs, chunk, draw)
