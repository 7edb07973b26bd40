"""Volume intersection: exact, batched voxel visual hulls from binary silhouettes.

The rule (the paper's, section 3.3 and 4.1)
-------------------------------------------
* A 3D point is *internal* iff in every camera it lies in front (depth > 0) and
  its projection falls on a set pixel: the nearest pixel
  (:func:`torchcap.cameras.nearest_pixel`); a projection outside the image is
  outside the silhouette. Otherwise it is *external*. A camera whose mask is missing
  (``RigBatch.camera_mask``) is left out of "every camera"; a view with no camera left
  observed nothing, and none of its points is internal (an empty hull, not the whole grid).
* On the lattice of :mod:`torchcap.carving.grid`, a voxel is *inner* iff its 8
  vertices are internal, *boundary* iff they are neither all internal nor all
  external, *outer* otherwise.
* Reconstructed volume = s^3 (#inner + sum over boundary voxels of #internal vertices / 8).

Vertex bit order: bit ``dx + 2 dy + 4 dz`` of a voxel's code is its vertex at
offset ``(dx, dy, dz)``.

Two implementations
-------------------
:func:`carve_reference` classifies every lattice vertex, camera by camera,
through :func:`torchcap.cameras.project` and :func:`~torchcap.cameras.nearest_pixel`:
slow and obvious, for the benchmarks and diagnostics (the tests hold an
independent numpy copy of the rule as their own reference).

:func:`carve` reaches the same sets coarse to fine. A cell (a block of voxels
of side 2^k) is tested against each camera with a conservative bound: its 8
corners are projected (pinhole projection of a box is bounded by its corners'
projections; lens distortion, OpenCV's or its fisheye model, is bounded by interval arithmetic), the nearest
pixels of every point in the cell then lie in a pixel rectangle, and a
summed-area table says whether that rectangle is all set or holds no set
pixel. All set in every camera: every voxel of the cell is inner. No set pixel
(or behind, or off the image) in some camera: all outer. Otherwise the cell
splits in 8; single voxels left undecided have their 8 vertices evaluated
exactly. Cost follows the boundary (about s^-2), not the grid (s^-3), and one
call carves every (view, grid) item of a batch as flat tensors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from torchcap.cameras import DTYPE, Rig, RigBatch, nearest_pixel, project, project_coordinates, to_camera
from torchcap.carving.grid import VoxelGrid

CORNERS = torch.tensor([[dx, dy, dz] for dz in (0, 1) for dy in (0, 1) for dx in (0, 1)], dtype=torch.long)  # (8, 3)
_POPCOUNT = torch.tensor([bin(i).count("1") for i in range(256)], dtype=torch.long)
_EPS_PX = 1e-6  # pixel-rectangle padding against float rounding (conservative side)
_EPS_DEPTH = 1e-9


# --- hull result ---------------------------------------------------------------------------


@dataclass
class Hull:
    """One carved visual hull.

    Attributes:
        grid: the voxel grid.
        boundary_index: ``(Nb, 3)`` long voxel indices of boundary voxels, sorted by
            linear index ``(i * Y + j) * Z + k``.
        boundary_codes: ``(Nb,)`` long, bit per internal vertex (bit order above).
        inner_lo: ``(Ni, 3)`` lower voxel index of inner blocks.
        inner_level: ``(Ni,)`` block side is ``2 ** level`` voxels (clipped to the grid).
        inner_voxels: number of inner voxels.
    """

    grid: VoxelGrid
    boundary_index: torch.Tensor
    boundary_codes: torch.Tensor
    inner_lo: torch.Tensor
    inner_level: torch.Tensor
    inner_voxels: int
    _labels: torch.Tensor | None = field(default=None, repr=False)
    _inner_labels: torch.Tensor | None = field(default=None, repr=False)

    @property
    def boundary_voxels(self) -> int:
        return int(self.boundary_index.shape[0])

    @property
    def internal_vertex_counts(self) -> torch.Tensor:
        """``(Nb,)`` internal vertices of each boundary voxel (1..7)."""
        return _POPCOUNT[self.boundary_codes]

    @property
    def volume_m3(self) -> float:
        """The paper's reconstructed volume, m^3."""
        s3 = self.grid.voxel_size**3
        return s3 * (self.inner_voxels + float(self.internal_vertex_counts.sum()) / 8.0)

    @property
    def boundary_centres(self) -> torch.Tensor:
        """``(Nb, 3)`` world centres of the boundary voxels (what fitting consumes)."""
        return self.grid.centres(self.boundary_index)

    def inner_block_sizes(self) -> torch.Tensor:
        """``(Ni, 3)`` voxel extents of the inner blocks after clipping to the grid."""
        side = (1 << self.inner_level)[:, None]
        shape = torch.tensor(self.grid.shape)
        return torch.minimum(self.inner_lo + side, shape) - self.inner_lo

    def inner_mask(self) -> torch.Tensor:
        """Dense ``(X, Y, Z)`` boolean mask of inner voxels (for tests and small grids)."""
        mask = torch.zeros(self.grid.shape, dtype=torch.bool)
        for lo, size in zip(self.inner_lo.tolist(), self.inner_block_sizes().tolist(), strict=True):
            mask[lo[0]:lo[0] + size[0], lo[1]:lo[1] + size[1], lo[2]:lo[2] + size[2]] = True
        return mask

    # components ---------------------------------------------------------------------------
    def component_labels(self) -> torch.Tensor:
        """``(Nb,)`` connected-component label of each boundary voxel.

        Two boundary voxels are connected when they share a *boundary face* (one
        whose 4 vertices are neither all internal nor all external): the rule by
        which the paper's tracker grows the boundary from a seed.
        """
        if self._labels is None:
            self._labels = boundary_components(self.boundary_index, self.boundary_codes, self.grid.shape)
        return self._labels

    def inner_labels(self) -> torch.Tensor:
        """``(Ni,)`` component of each inner block (-1 if it cannot be attributed); computed once."""
        if self._inner_labels is None:
            self._inner_labels = attribute_inner(self)
        return self._inner_labels

    def component_volumes(self) -> torch.Tensor:
        """``(K,)`` volume of each component (its boundary voxels plus the inner blocks it encloses), m^3."""
        labels = self.component_labels()
        n = int(labels.max()) + 1 if len(labels) else 0
        s3 = self.grid.voxel_size**3
        vol = torch.zeros(n, dtype=DTYPE)
        vol.index_add_(0, labels, self.internal_vertex_counts.to(DTYPE) / 8.0)
        inner = self.inner_labels()
        ok = inner >= 0
        vol.index_add_(0, inner[ok], self.inner_block_sizes()[ok].prod(-1).to(DTYPE))
        return vol * s3

    def connected(self, seed: tuple[float, float, float] | None = None) -> Hull:
        """The hull restricted to one connected component, as the paper's tracker finds it.

        Args:
            seed: keep the component of the boundary voxel nearest to this world point;
                ``None`` keeps the component of largest volume.
        """
        if self.boundary_voxels == 0:
            return self
        labels = self.component_labels()
        if seed is None:
            keep = int(torch.argmax(self.component_volumes()))
        else:
            d = (self.boundary_centres - torch.tensor(seed, dtype=DTYPE)).norm(dim=-1)
            keep = int(labels[torch.argmin(d)])
        b = labels == keep
        i = self.inner_labels() == keep
        sizes = self.inner_block_sizes()[i].prod(-1)
        return Hull(self.grid, self.boundary_index[b], self.boundary_codes[b], self.inner_lo[i], self.inner_level[i],
                    int(sizes.sum()), torch.zeros(int(b.sum()), dtype=torch.long),
                    torch.zeros(int(i.sum()), dtype=torch.long))

    def to_mesh(self):
        """The outer surface of the boundary voxels as a trimesh (see :func:`boundary_mesh`)."""
        return boundary_mesh(self)

    def to_ply(self, path) -> None:
        """Write :meth:`to_mesh` as PLY (opens in trimesh, MeshLab, Blender)."""
        self.to_mesh().export(str(path), file_type="ply")


# --- shared helpers ------------------------------------------------------------------------


def _linear(index: torch.Tensor, shape) -> torch.Tensor:
    return (index[..., 0] * shape[1] + index[..., 1]) * shape[2] + index[..., 2]


def _find(sorted_keys: torch.Tensor, query: torch.Tensor) -> torch.Tensor:
    """Position of each query in ``sorted_keys``, -1 where absent."""
    if len(sorted_keys) == 0:
        return torch.full_like(query, -1)
    pos = torch.searchsorted(sorted_keys, query).clamp(max=len(sorted_keys) - 1)
    return torch.where(sorted_keys[pos] == query, pos, torch.full_like(pos, -1))


def _face_bits(axis: int, side: int) -> list[int]:
    return [b for b in range(8) if int(CORNERS[b, axis]) == side]


def boundary_components(index: torch.Tensor, codes: torch.Tensor, shape) -> torch.Tensor:
    """Connected components ``(N,)`` of boundary voxels joined across shared boundary faces."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = index.shape[0]
    if n == 0:
        return torch.zeros(0, dtype=torch.long)
    keys = _linear(index, shape)
    rows, cols = [], []
    for axis in range(3):
        step = torch.zeros(3, dtype=torch.long)
        step[axis] = 1
        nb = index + step
        inside = nb[:, axis] < shape[axis]
        pos = _find(keys, _linear(nb, shape))
        bits = sum(((codes >> b) & 1) for b in _face_bits(axis, 1))  # internal vertices on the shared face
        boundary_face = (bits > 0) & (bits < 4)
        ok = inside & (pos >= 0) & boundary_face
        rows.append(torch.nonzero(ok)[:, 0])
        cols.append(pos[ok])
    r, c = torch.cat(rows).numpy(), torch.cat(cols).numpy()
    graph = coo_matrix((np.ones(len(r), dtype=np.int8), (r, c)), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    return torch.from_numpy(labels.astype(np.int64))


def attribute_inner(hull: Hull) -> torch.Tensor:
    """Component label ``(Ni,)`` of each inner block (-1 where none can be found).

    An inner voxel's face neighbours are inner or boundary (they share its 4 internal vertices, so never
    outer): along +x from a block's first row, every voxel up to the first boundary voxel of that row is
    inner, and that boundary voxel belongs to the surface enclosing the block. One sorted search over the
    boundary voxels in (y, z, x) order finds it for every block at once; a block whose row has no boundary
    voxel beyond it takes the last one before it (-x). :func:`attribute_inner_reference` marches.
    """
    n_inner = hull.inner_lo.shape[0]
    if n_inner == 0 or hull.boundary_voxels == 0:
        return torch.full((n_inner,), -1, dtype=torch.long)
    shape = hull.grid.shape

    def row_major(index):  # (N, 3) -> (N,) keys ordered by row (y, z), then x
        return (index[..., 1] * shape[2] + index[..., 2]) * shape[0] + index[..., 0]

    keys, order = torch.sort(row_major(hull.boundary_index))
    labels = hull.component_labels()[order]
    lo = hull.inner_lo
    row = row_major(lo) - lo[:, 0]  # the key of the block's row at x = 0
    after = torch.searchsorted(keys, row_major(lo) + hull.inner_block_sizes()[:, 0])  # first boundary at or beyond
    before = after - 1  # ... and the last one before the block (no boundary voxel lies inside it)
    n = len(keys)
    forward = (after < n) & (keys[after.clamp(max=n - 1)] < row + shape[0])
    backward = ~forward & (before >= 0) & (keys[before.clamp(min=0)] >= row)
    out = torch.full((n_inner,), -1, dtype=torch.long)
    out[forward] = labels[after[forward]]
    out[backward] = labels[before[backward]]
    return out


def attribute_inner_reference(hull: Hull) -> torch.Tensor:
    """:func:`attribute_inner` by marching: block by block along +x (then -x) until a boundary voxel.

    An inner voxel's face neighbours are inner or boundary (never outer), so
    marching along +x from a block through further inner blocks must reach a
    boundary voxel of the surface enclosing it; that voxel's component is the
    block's. Blocks whose march leaves the grid try -x.
    """
    n_inner = hull.inner_lo.shape[0]
    labels = torch.full((n_inner,), -1, dtype=torch.long)
    if n_inner == 0 or hull.boundary_voxels == 0:
        return labels
    shape = hull.grid.shape
    b_keys = _linear(hull.boundary_index, shape)
    b_labels = hull.component_labels()
    sizes = hull.inner_block_sizes()
    levels = sorted(set(hull.inner_level.tolist()))
    level_keys = {}
    for k in levels:
        sel = torch.nonzero(hull.inner_level == k)[:, 0]
        keys = _linear(hull.inner_lo[sel] >> k, shape)
        order = torch.argsort(keys)
        level_keys[k] = (keys[order], sel[order])
    for direction in (1, -1):
        todo = torch.nonzero(labels < 0)[:, 0]
        probe = hull.inner_lo[todo].clone()
        probe[:, 0] = probe[:, 0] + sizes[todo, 0] if direction > 0 else probe[:, 0] - 1
        for _ in range(4 * max(shape)):
            if len(todo) == 0:
                break
            on_grid = (probe[:, 0] >= 0) & (probe[:, 0] < shape[0])
            todo, probe = todo[on_grid], probe[on_grid]
            pos = _find(b_keys, _linear(probe, shape))
            hit = pos >= 0
            labels[todo[hit]] = b_labels[pos[hit]]
            todo, probe = todo[~hit], probe[~hit]
            block = torch.full_like(todo, -1)
            for k, (keys, sel) in level_keys.items():
                p = _find(keys, _linear(probe >> k, shape))
                found = (p >= 0) & (block < 0)
                block[found] = sel[p[found]]
            known = block >= 0  # otherwise the neighbour is outer: cannot happen for exact hulls
            todo, probe, block = todo[known], probe[known], block[known]
            if direction > 0:
                probe[:, 0] = hull.inner_lo[block, 0] + sizes[block, 0]
            else:
                probe[:, 0] = hull.inner_lo[block, 0] - 1
    return labels


def boundary_mesh(hull: Hull):
    """Triangle mesh of the boundary voxels' outward faces.

    A face is drawn where the neighbouring voxel is outer (the face's 4 vertices are
    external and the neighbour is not a boundary voxel) or lies outside the grid.
    """
    import trimesh

    index, codes, shape = hull.boundary_index, hull.boundary_codes, hull.grid.shape
    keys = _linear(index, shape)
    quads = []
    for axis in range(3):
        for side in (0, 1):
            step = torch.zeros(3, dtype=torch.long)
            step[axis] = 1 if side else -1
            nb = index + step
            off_grid = (nb[:, axis] < 0) | (nb[:, axis] >= shape[axis])
            is_boundary = (_find(keys, _linear(nb.clamp_min(0), shape)) >= 0) & ~off_grid
            bits = sum(((codes >> b) & 1) for b in _face_bits(axis, side))
            draw = ~is_boundary & ((bits == 0) | off_grid)
            a, b = [x for x in range(3) if x != axis]
            corners = []
            for da, db in ((0, 0), (1, 0), (1, 1), (0, 1)):
                c = torch.zeros(3, dtype=torch.long)
                c[axis], c[a], c[b] = side, da, db
                corners.append(c)
            quad = torch.stack(corners)  # (4, 3) offsets
            verts = index[draw][:, None, :] + quad[None]  # (F, 4, 3)
            # orient outward: right-handed (a, b, axis) cycles give +axis normals
            outward_positive = ((a, b, axis) in ((0, 1, 2), (1, 2, 0), (2, 0, 1)))
            if (side == 1) != outward_positive:
                verts = verts.flip(1)
            quads.append(verts)
    quad_vertices = torch.cat(quads) if quads else torch.zeros(0, 4, 3, dtype=torch.long)  # (F, 4, 3)
    points = hull.grid.vertices(quad_vertices.reshape(-1, 3)).numpy()
    n = quad_vertices.shape[0]
    base = np.arange(n)[:, None] * 4
    faces = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]])
    mesh = trimesh.Trimesh(points, faces, process=True)
    return mesh


# --- reference ----------------------------------------------------------------------------


def reference_internal(points: torch.Tensor, masks: torch.Tensor, rig: Rig) -> torch.Tensor:
    """Internal flags ``(N,)`` of world points ``(N, 3)`` seen by ``rig`` with silhouettes ``(C, H, W)``, one
    camera at a time (the rule of the module docstring, spelled out)."""
    internal = torch.ones(len(points), dtype=torch.bool)
    for c in range(len(rig)):
        uv, depth = project(points[None], rig[c].batch())  # (1, 1, N, 2), (1, 1, N)
        i, j = nearest_pixel(uv[0, 0]).unbind(-1)
        w, h = (int(s) for s in rig.sizes[c])
        on_image = (depth[0, 0] > 0) & (i >= 0) & (i < w) & (j >= 0) & (j < h)
        hit = torch.zeros(len(points), dtype=torch.bool)
        hit[on_image] = masks[c][j[on_image], i[on_image]]
        internal &= hit
    return internal


def reference_vertices(masks: torch.Tensor, rig: Rig, grid: VoxelGrid) -> torch.Tensor:
    """Dense internal flags ``(X+1, Y+1, Z+1)`` of every lattice vertex (slow reference)."""
    nx, ny, nz = (n + 1 for n in grid.shape)
    points = grid.vertices(torch.cartesian_prod(torch.arange(nx), torch.arange(ny), torch.arange(nz)))  # (N, 3)
    return reference_internal(points, masks.to(torch.bool), rig).reshape(nx, ny, nz)


def carve_reference(masks: torch.Tensor, rig: Rig, grid: VoxelGrid) -> Hull:
    """Dense reference carve of one view: classify every lattice vertex, then every voxel.

    Args:
        masks: ``(C, H, W)`` booleans (padded to the largest camera).
        rig: the ``C`` cameras; grid: the lattice.
    """
    return hull_from_vertices(reference_vertices(masks, rig, grid), grid)


def hull_from_vertices(vert: torch.Tensor, grid: VoxelGrid) -> Hull:
    """The hull of dense internal vertex flags ``(X+1, Y+1, Z+1)`` on ``grid``: every voxel classified by its
    eight vertices (inner when all are internal, boundary when some are), inner voxels as blocks of one."""
    codes = torch.zeros(grid.shape, dtype=torch.long)
    for b, (dx, dy, dz) in enumerate(CORNERS.tolist()):
        sub = vert[dx:dx + grid.shape[0], dy:dy + grid.shape[1], dz:dz + grid.shape[2]]
        codes |= sub.to(torch.long) << b
    inner = codes == 255
    boundary = (codes > 0) & (codes < 255)
    b_index = torch.nonzero(boundary)  # row-major = sorted by linear index
    i_index = torch.nonzero(inner)
    return Hull(grid, b_index, codes[boundary], i_index, torch.zeros(len(i_index), dtype=torch.long), int(inner.sum()))


# --- fast carver --------------------------------------------------------------------------


@dataclass
class _Views:
    """Per-view camera tensors and cropped silhouettes, flattened for gathers.

    Each (view, camera) silhouette is kept only over the bounding box of its set
    pixels within the camera's own image (``crop_lo`` .. ``crop_lo + crop_size``);
    outside it every pixel is clear, so a pixel in the crop is on the image.
    """

    rigs: RigBatch  # the V views' cameras (without names)
    crop_lo: torch.Tensor  # (V, C, 2) long: first column i and row j of the crop
    crop_size: torch.Tensor  # (V, C, 2) long: crop width and height (0 for empty silhouettes)
    masks: torch.Tensor  # (V * C * Hc * Wc,) bool
    sat: torch.Tensor  # (V * C * (Hc+1) * (Wc+1),) int32
    Hc: int
    Wc: int
    distorted: bool  # some camera has lens distortion: cell bounds go through distort_bounds


def summed_area_table(masks: torch.Tensor) -> torch.Tensor:
    """``(*, H, W)`` booleans to ``(*, H+1, W+1)`` int32 summed-area tables (zero first row/column)."""
    sat = np.cumsum(np.cumsum(masks.numpy(), axis=-1, dtype=np.int32), axis=-2, dtype=np.int32)
    return torch.nn.functional.pad(torch.from_numpy(sat), (1, 0, 1, 0))


def _prepare(masks: torch.Tensor, rigs: RigBatch) -> _Views:
    v, c, h, w = masks.shape
    sizes = rigs.sizes  # (V, C, 2); pixels beyond a camera's own image are padding
    rows = masks.any(-1) & (torch.arange(h) < sizes[..., 1, None])  # (V, C, H)
    cols = masks.any(-2) & (torch.arange(w) < sizes[..., 0, None])  # (V, C, W)
    nonempty = rows.any(-1) & cols.any(-1)

    def extent(flags):
        n = flags.shape[-1]
        first = torch.argmax(flags.to(torch.uint8), -1)
        last = n - 1 - torch.argmax(flags.flip(-1).to(torch.uint8), -1)
        return first, torch.where(nonempty, last - first + 1, torch.zeros_like(first))

    j0, hgt = extent(rows)
    i0, wid = extent(cols)
    hc, wc = max(1, int(hgt.max())), max(1, int(wid.max()))
    crops = torch.zeros(v, c, hc, wc, dtype=torch.bool)
    for a in range(v):
        for b in range(c):
            if nonempty[a, b]:
                y, x, hh, ww = int(j0[a, b]), int(i0[a, b]), int(hgt[a, b]), int(wid[a, b])
                crops[a, b, :hh, :ww] = masks[a, b, y:y + hh, x:x + ww]
    cameras = RigBatch(rigs.K, rigs.R, rigs.t, rigs.dist, rigs.sizes, rigs.camera_mask, fisheye=rigs.fisheye)
    return _Views(cameras, torch.stack([i0, j0], -1), torch.stack([wid, hgt], -1), crops.reshape(-1),
                  summed_area_table(crops).reshape(-1).contiguous(), hc, wc, rigs.has_distortion)


def _interval_mul(a0, a1, b0, b1):
    p = torch.stack([a0 * b0, a0 * b1, a1 * b0, a1 * b1])
    return p.amin(0), p.amax(0)


def _interval_square(a0, a1):
    lo = torch.where((a0 <= 0) & (a1 >= 0), torch.zeros_like(a0), torch.minimum(a0 * a0, a1 * a1))
    return lo, torch.maximum(a0 * a0, a1 * a1)


def distort_bounds(x0, x1, y0, y1, dist):
    """Conservative bounds of OpenCV distortion over the rectangle ``[x0, x1] x [y0, y1]`` (interval arithmetic).

    All arguments broadcast; ``dist`` has a trailing dimension of 5. Returns ``(xd0, xd1, yd0, yd1)``.
    """
    k1, k2, p1, p2, k3 = dist.unbind(-1)
    xx0, xx1 = _interval_square(x0, x1)
    yy0, yy1 = _interval_square(y0, y1)
    r0, r1 = xx0 + yy0, xx1 + yy1
    rad0, rad1 = torch.ones_like(r0), torch.ones_like(r1)
    for coeff, power in ((k1, 1), (k2, 2), (k3, 3)):
        a, b = coeff * r0**power, coeff * r1**power  # monotone in r2 >= 0
        rad0, rad1 = rad0 + torch.minimum(a, b), rad1 + torch.maximum(a, b)
    xy0, xy1 = _interval_mul(x0, x1, y0, y1)
    xr0, xr1 = _interval_mul(x0, x1, rad0, rad1)
    yr0, yr1 = _interval_mul(y0, y1, rad0, rad1)
    c0, c1 = _interval_mul(2 * p1, 2 * p1, xy0, xy1)
    d0, d1 = _interval_mul(p2, p2, r0 + 2 * xx0, r1 + 2 * xx1)
    e0, e1 = _interval_mul(p1, p1, r0 + 2 * yy0, r1 + 2 * yy1)
    f0, f1 = _interval_mul(2 * p2, 2 * p2, xy0, xy1)
    return xr0 + c0 + d0, xr1 + c1 + d1, yr0 + e0 + f0, yr1 + e1 + f1


def distort_bounds_fisheye(x0, x1, y0, y1, dist):
    """Conservative bounds of OpenCV's fisheye distortion over the rectangle ``[x0, x1] x [y0, y1]`` (interval
    arithmetic): ``(x_d, y_d) = g (x, y)`` with the gain ``g = (atan(r) / r) (1 + k1 theta^2 + ... + k4 theta^8)``,
    ``theta = atan(r)``, bounded over the rectangle's range of ``r`` (``atan(r) / r`` falls with ``r``, each term
    is monotone in ``theta^2``), then multiplied into each coordinate's interval.

    All arguments broadcast; ``dist`` has a trailing dimension of 5 (``k1..k4`` first). Returns
    ``(xd0, xd1, yd0, yd1)``."""
    xx0, xx1 = _interval_square(x0, x1)
    yy0, yy1 = _interval_square(y0, y1)
    r0, r1 = (xx0 + yy0).sqrt(), (xx1 + yy1).sqrt()
    t0, t1 = torch.atan(r0), torch.atan(r1)

    def quotient(r, t):  # atan(r) / r, 1 at the axis
        return torch.where(r > 1e-8, t / torch.where(r > 1e-8, r, torch.ones_like(r)), 1 - r * r / 3)

    q0, q1 = quotient(r1, t1), quotient(r0, t0)
    s0, s1 = t0 * t0, t1 * t1
    p0, p1 = torch.ones_like(s0), torch.ones_like(s1)
    for k, power in zip(dist[..., :4].unbind(-1), (1, 2, 3, 4)):
        a, b = k * s0**power, k * s1**power  # monotone in theta^2 >= 0
        p0, p1 = p0 + torch.minimum(a, b), p1 + torch.maximum(a, b)
    g0, g1 = _interval_mul(q0, q1, p0, p1)
    xd0, xd1 = _interval_mul(x0, x1, g0, g1)
    yd0, yd1 = _interval_mul(y0, y1, g0, g1)
    return xd0, xd1, yd0, yd1


def _rect_sum(views: _Views, view: torch.Tensor, i0, i1, j0, j1) -> torch.Tensor:
    """Set pixels in the inclusive rectangle ``[i0, i1] x [j0, j1]`` of each (view, camera): ``(M, C)``."""
    c = views.rigs.n_cameras
    lo, size = views.crop_lo[view], views.crop_size[view]  # (M, C, 2)
    a0 = torch.maximum(i0 - lo[..., 0], torch.zeros_like(i0))
    a1 = torch.minimum(i1 - lo[..., 0], size[..., 0] - 1)
    b0 = torch.maximum(j0 - lo[..., 1], torch.zeros_like(j0))
    b1 = torch.minimum(j1 - lo[..., 1], size[..., 1] - 1)
    empty = (a0 > a1) | (b0 > b1)
    a0, a1 = a0.clamp(0, views.Wc - 1), a1.clamp(0, views.Wc - 1)
    b0, b1 = b0.clamp(0, views.Hc - 1), b1.clamp(0, views.Hc - 1)
    hp, wp = views.Hc + 1, views.Wc + 1
    base = (view[:, None] * c + torch.arange(c)[None]) * (hp * wp)  # (M, C)

    def at(j, i):
        return views.sat[base + j * wp + i].to(torch.long)

    total = at(b1 + 1, a1 + 1) - at(b0, a1 + 1) - at(b1 + 1, a0) + at(b0, a0)
    return torch.where(empty, torch.zeros_like(total), total)


def classify_cells(views: _Views, view: torch.Tensor, lo_world: torch.Tensor,
                   hi_world: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Conservative test of axis-aligned boxes against every camera of their view.

    Args:
        view: ``(M,)`` view of each box; lo_world, hi_world: ``(M, 3)`` box corners.

    Returns:
        ``inner`` and ``outer`` ``(M,)`` booleans: every point of the box is internal /
        external. Neither means undecided.
    """
    corners = torch.where(CORNERS.bool()[None], hi_world[:, None], lo_world[:, None])  # (M, 8, 3)
    cameras = views.rigs.index(view)  # (M, C) the cameras of each box's view
    cam = to_camera(corners, cameras)  # (M, C, 8, 3)
    depth = cam[..., 2]
    front = depth.amin(-1) > _EPS_DEPTH
    behind = depth.amax(-1) < -_EPS_DEPTH
    safe = torch.where(depth > _EPS_DEPTH, depth, torch.ones_like(depth))  # boxes not wholly in front: not read
    x, y = cam[..., 0] / safe, cam[..., 1] / safe  # the pinhole image of a box in front is within its corners'
    x0, x1, y0, y1 = x.amin(-1), x.amax(-1), y.amin(-1), y.amax(-1)
    if views.distorted:
        bounds = distort_bounds(x0, x1, y0, y1, cameras.dist)
        if cameras.fisheye is not None:
            wide = distort_bounds_fisheye(x0, x1, y0, y1, cameras.dist)
            bounds = tuple(torch.where(cameras.fisheye, a, b) for a, b in zip(wide, bounds))
        x0, x1, y0, y1 = bounds
    K = cameras.K
    fx, skew, cx, fy, cy = K[..., 0, 0], K[..., 0, 1], K[..., 0, 2], K[..., 1, 1], K[..., 1, 2]
    s0, s1 = _interval_mul(skew, skew, y0, y1)
    u0, u1 = fx * x0 + s0 + cx, fx * x1 + s1 + cx
    v0, v1 = fy * y0 + cy, fy * y1 + cy

    # the nearest pixels of every point of the box, widened against rounding
    i0, i1 = nearest_pixel(u0 - _EPS_PX), nearest_pixel(u1 + _EPS_PX)
    j0, j1 = nearest_pixel(v0 - _EPS_PX), nearest_pixel(v1 + _EPS_PX)
    w, h = cameras.sizes[..., 0], cameras.sizes[..., 1]
    ci0, ci1, cj0, cj1 = i0.clamp_min(0), torch.minimum(i1, w - 1), j0.clamp_min(0), torch.minimum(j1, h - 1)
    empty = (ci0 > ci1) | (cj0 > cj1)
    count = torch.where(empty, torch.zeros_like(ci0), _rect_sum(views, view, ci0, ci1, cj0, cj1))
    area = (ci1 - ci0 + 1) * (cj1 - cj0 + 1)
    full = (i0 >= 0) & (i1 <= w - 1) & (j0 >= 0) & (j1 <= h - 1)
    present = cameras.camera_mask
    all_pass = (front & full & (count == area)) | ~present
    all_fail = present & (behind | (front & (empty | (count == 0))))
    seen = present.any(-1)  # a view whose every camera is missing observed nothing: its hull is empty
    return all_pass.all(-1) & seen, all_fail.any(-1) | ~seen


def internal_points(views: _Views, view: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Exact internal flags ``(M, P)`` of points ``(M, P, 3)``, each row in view ``view[m]``."""
    cameras = views.rigs.index(view)  # (M, C) the cameras of each row's view
    u, v, depth = project_coordinates(points, cameras)  # (M, C, P) each
    front = depth > 0
    i, j = nearest_pixel(u), nearest_pixel(v)
    lo, size = views.crop_lo[view][..., None, :], views.crop_size[view][..., None, :]  # (M, C, 1, 2)
    ci, cj = i - lo[..., 0], j - lo[..., 1]
    on = front & (ci >= 0) & (ci < size[..., 0]) & (cj >= 0) & (cj < size[..., 1])  # the crop lies on the image
    c = views.rigs.n_cameras
    base = (view[:, None] * c + torch.arange(c)[None])[..., None] * (views.Hc * views.Wc)
    flat = base + cj.clamp(0, views.Hc - 1) * views.Wc + ci.clamp(0, views.Wc - 1)
    hit = on & views.masks[flat]
    hit = hit | ~cameras.camera_mask[..., None]
    return hit.all(1) & cameras.camera_mask.any(1)[:, None]  # no camera present: nothing is internal


def top_level(grid: VoxelGrid, top_cells: int = 4) -> int:
    """Octree depth for a grid: top cells of side ``2 ** level`` so about ``top_cells`` span its longest axis."""
    return max(0, math.ceil(math.log2(max(grid.shape) / top_cells)))


def carve(masks: torch.Tensor, rigs: RigBatch, grids: list[VoxelGrid], items: list[tuple[int, int]] | None = None,
          chunk: int = 8192) -> list[Hull]:
    """Carve many (view, grid) items at once, coarse to fine; equal to :func:`carve_reference`.

    Args:
        masks: ``(V, C, H, W)`` booleans, one silhouette set per view (a rig at a frame),
            padded to the largest camera.
        rigs: the ``V`` views' rigs (``RigBatch`` with a camera mask).
        grids: voxel grids.
        items: ``(view, grid)`` pairs to carve; default every view with every grid.
        chunk: cells processed at once (bounds memory at fine voxel sizes).

    Returns:
        One :class:`Hull` per item, in order.
    """
    if items is None:
        items = [(v, g) for v in range(masks.shape[0]) for g in range(len(grids))]
    views = _prepare(masks.to(torch.bool), rigs)
    n_items = len(items)
    item_view = torch.tensor([v for v, _ in items], dtype=torch.long)
    origin = torch.tensor([grids[g].origin for _, g in items], dtype=DTYPE)  # (I, 3)
    size = torch.tensor([grids[g].voxel_size for _, g in items], dtype=DTYPE)  # (I,)
    shape = torch.tensor([grids[g].shape for _, g in items], dtype=torch.long)  # (I, 3)
    levels = [max(1, top_level(grids[g])) for _, g in items]
    inner_blocks: list[tuple[torch.Tensor, torch.Tensor, int]] = []  # (item, lo, level)
    boundary: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = []  # (item, index, code)
    cells = torch.zeros(0, 4, dtype=torch.long)  # (item, a, b, c) at the current level
    for level in range(max(levels), 0, -1):
        starting = [i for i, k in enumerate(levels) if k == level]
        if starting:
            new = [_top_cells(i, shape[i], level) for i in starting]
            cells = torch.cat([cells] + new)
        side = 1 << level
        undecided = []
        for part in cells.split(chunk):
            item = part[:, 0]
            lo = part[:, 1:] * side
            hi = torch.minimum(lo + side, shape[item])
            keep = (lo < shape[item]).all(-1)
            part, item, lo, hi = part[keep], item[keep], lo[keep], hi[keep]
            lo_w = origin[item] + size[item, None] * lo.to(DTYPE)
            hi_w = origin[item] + size[item, None] * hi.to(DTYPE)
            inner, outer = classify_cells(views, item_view[item], lo_w, hi_w)
            inner_blocks.append((item[inner], lo[inner], level))
            mixed = ~inner & ~outer
            if level > 1:
                undecided.append(part[mixed])
                continue
            # level 1: evaluate the 27 vertices of each undecided 2x2x2 cell exactly
            item, lo = item[mixed], lo[mixed]
            idx, code = _exact_voxels(views, item_view[item], origin[item], size[item], lo, item)
            kid_item = item[:, None].expand(-1, 8).reshape(-1)
            inside = (idx < shape[kid_item]).all(-1)
            kid_item, idx, code = kid_item[inside], idx[inside], code[inside]
            full = code == 255
            inner_blocks.append((kid_item[full], idx[full], 0))
            edge = (code > 0) & (code < 255)
            boundary.append((kid_item[edge], idx[edge], code[edge]))
        if level > 1:
            parents = torch.cat(undecided) if undecided else torch.zeros(0, 4, dtype=torch.long)
            cells = _children(parents)
    return _assemble(items, grids, inner_blocks, boundary, n_items)


def _top_cells(item: int, shape: torch.Tensor, level: int) -> torch.Tensor:
    counts = [-(-int(n) // (1 << level)) for n in shape]
    a, b, c = torch.meshgrid(*(torch.arange(n) for n in counts), indexing="ij")
    coords = torch.stack([a, b, c], -1).reshape(-1, 3)
    return torch.cat([torch.full((len(coords), 1), item, dtype=torch.long), coords], 1)


def _children(cells: torch.Tensor) -> torch.Tensor:
    kids = cells[:, None, 1:] * 2 + CORNERS[None]  # (M, 8, 3)
    item = cells[:, None, :1].expand(-1, 8, 1)
    return torch.cat([item, kids], -1).reshape(-1, 4)


_LATTICE27 = torch.tensor([[dx, dy, dz] for dz in (0, 1, 2) for dy in (0, 1, 2) for dx in (0, 1, 2)], dtype=torch.long)
# for each of the 8 child voxels and each of its 8 vertices: the index into the 27 lattice points
_CHILD_VERTS = torch.tensor([[(c[0] + v[0]) + 3 * (c[1] + v[1]) + 9 * (c[2] + v[2]) for v in CORNERS.tolist()]
                             for c in CORNERS.tolist()], dtype=torch.long)  # (8, 8)


def _exact_voxels(views: _Views, view: torch.Tensor, origin: torch.Tensor, size: torch.Tensor, lo: torch.Tensor,
                  item: torch.Tensor):
    """Exact codes of the 8 voxels of 2x2x2 cells with lower corners ``lo`` ``(M, 3)`` of items ``item`` ``(M,)``.

    Neighbouring cells share their faces' vertices (the 27 of all cells hold about 2.4 times the distinct ones), so
    each distinct (item, lattice vertex) is tested once.

    Returns:
        voxel indices ``(8M, 3)`` and codes ``(8M,)`` (children in ``CORNERS`` order).
    """
    verts = lo[:, None, :] + _LATTICE27[None]  # (M, 27, 3)
    span = verts.amax((0, 1)) + 1 if len(lo) else torch.ones(3, dtype=torch.long)
    key = ((item[:, None] * span[0] + verts[..., 0]) * span[1] + verts[..., 1]) * span[2] + verts[..., 2]
    distinct, inverse = torch.unique(key.reshape(-1), return_inverse=True)
    first = torch.zeros(len(distinct), dtype=torch.long).scatter_(0, inverse, torch.arange(inverse.numel()))
    cell = first // 27  # a cell holding each distinct vertex
    points = origin[cell] + size[cell, None] * verts.reshape(-1, 3)[first].to(DTYPE)  # (U, 3)
    internal = _internal_by_view(views, view[cell], points)[inverse].reshape(-1, 27).to(torch.long)  # (M, 27)
    per_child = internal[:, _CHILD_VERTS]  # (M, 8, 8)
    code = (per_child << torch.arange(8)).sum(-1)  # (M, 8)
    idx = lo[:, None, :] + CORNERS[None]
    return idx.reshape(-1, 3), code.reshape(-1)


def _internal_by_view(views: _Views, view: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """:func:`internal_points` of points ``(U, 3)`` in views ``view`` ``(U,)``: one row per view (padded), so that
    each view's cameras are gathered once rather than once per point. Returns ``(U,)``."""
    order = torch.argsort(view, stable=True)
    used, counts = torch.unique_consecutive(view[order], return_counts=True)
    starts = torch.cumsum(counts, 0) - counts
    row = torch.repeat_interleave(torch.arange(len(used)), counts)  # (U,) in sorted order
    col = torch.arange(len(view)) - starts[row]
    padded = torch.zeros(len(used), int(counts.max()) if len(counts) else 0, 3, dtype=points.dtype)
    padded[row, col] = points[order]
    flags = torch.empty(len(view), dtype=torch.bool)
    flags[order] = internal_points(views, used, padded)[row, col]
    return flags


def _assemble(items, grids, inner_blocks, boundary, n_items) -> list[Hull]:
    hulls = []
    in_item = torch.cat([b[0] for b in inner_blocks]) if inner_blocks else torch.zeros(0, dtype=torch.long)
    in_lo = torch.cat([b[1] for b in inner_blocks]) if inner_blocks else torch.zeros(0, 3, dtype=torch.long)
    in_level = torch.cat([torch.full((len(b[0]),), b[2], dtype=torch.long) for b in inner_blocks]) if inner_blocks \
        else torch.zeros(0, dtype=torch.long)
    bd_item = torch.cat([b[0] for b in boundary]) if boundary else torch.zeros(0, dtype=torch.long)
    bd_idx = torch.cat([b[1] for b in boundary]) if boundary else torch.zeros(0, 3, dtype=torch.long)
    bd_code = torch.cat([b[2] for b in boundary]) if boundary else torch.zeros(0, dtype=torch.long)
    in_order = torch.argsort(in_item, stable=True)
    bd_order = torch.argsort(bd_item, stable=True)
    in_counts = torch.bincount(in_item, minlength=n_items).tolist()
    bd_counts = torch.bincount(bd_item, minlength=n_items).tolist()
    in_parts = in_order.split(in_counts)
    bd_parts = bd_order.split(bd_counts)
    for i, (_, g) in enumerate(items):
        grid = grids[g]
        sel = bd_parts[i]
        idx, code = bd_idx[sel], bd_code[sel]
        order = torch.argsort(_linear(idx, grid.shape))
        isel = in_parts[i]
        lo, lvl = in_lo[isel], in_level[isel]
        side = (1 << lvl)[:, None]
        sizes = torch.minimum(lo + side, torch.tensor(grid.shape)) - lo
        hulls.append(Hull(grid, idx[order], code[order], lo, lvl, int(sizes.prod(-1).sum())))
    return hulls


def cameras_seeing(rig: Rig, bounds: tuple[float, ...]) -> torch.Tensor:
    """``(C,)`` booleans: some point of the box ``bounds`` projects in front of the camera onto its image."""
    lo = torch.tensor(bounds[:3], dtype=DTYPE)[None]
    hi = torch.tensor(bounds[3:], dtype=DTYPE)[None]
    seen = []
    for c in range(len(rig)):
        one = rig[c]
        w, h = (int(s) for s in one.sizes[0])
        views = _prepare(torch.ones(1, 1, h, w, dtype=torch.bool), one.batch())
        _, outer = classify_cells(views, torch.zeros(1, dtype=torch.long), lo, hi)
        seen.append(not bool(outer[0]))
    return torch.tensor(seen)
