"""Distances from points to the mesh dummy's surface, by per-segment surface patches.

Every triangle belongs to the patch of one segment: the child-most segment among its three
vertices' segments (a seam triangle, between a limb's ring and its parent's, belongs to the limb).
A patch moves rigidly with its segment (:meth:`torchcap.bodies.mesh.model.MeshDummy.posed_patches`); away
from the seams (78 % of the triangles) that is the skinned surface itself. In its segment's rest
frame a patch is fixed, so each segment gets, once, a lattice (spacing ``h``, reaching ``margin``
beyond the patch) holding at every node

* the squared distance to the patch (exact: every triangle that can be nearest is tested), and
* the candidate triangles of the node's cube: every triangle within ``h sqrt(3)`` of the nearest
  distance, which by the triangle inequality contains the nearest triangle of *any* point of the cube.

A query point is answered in two steps:

* **which segment** (no gradient): the squared distance to each patch, interpolated trilinearly from
  its lattice in the point's local frame (beyond a lattice, the distance to it is added); the nearest
  patch is the segment the point is assigned to (the paper's ``S_j``). Squared distances are smooth
  across the surface, so the interpolation errs by at most ``h^2 / 4`` there;
* **how far** (exact, differentiable): the squared distance to the nearest candidate triangle of the
  lattice node nearest to the point (:func:`nearest_patch_face`, :func:`face_sq_distance`). Inside the
  lattice this is exactly the distance to the segment's patch.

:func:`patch_distances_reference` is the slow, obvious version (every point against every triangle
of every patch) the tests compare with.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch.autograd.function import once_differentiable

from torchcap.progress import library_bar

DTYPE = torch.float64


def point_triangle(p: torch.Tensor, a: torch.Tensor, b: torch.Tensor, c: torch.Tensor):
    """Closest point of triangles ``(a, b, c)`` to points ``p`` (all ``(*, 3)``): squared distance ``(*)``
    and the closest point ``(*, 3)``.

    The closest point is the projection onto the plane when it falls inside the triangle (edges
    included), otherwise the nearest of the three edges' closest points. Differentiable everywhere
    (no square roots; degenerate triangles fall back to their edges).
    """
    ab, bc, ca = b - a, c - b, a - c
    n = torch.cross(ab, -ca, dim=-1)
    nn = (n * n).sum(-1)
    inside = ((torch.cross(ab, p - a, dim=-1) * n).sum(-1) >= 0) & \
             ((torch.cross(bc, p - b, dim=-1) * n).sum(-1) >= 0) & \
             ((torch.cross(ca, p - c, dim=-1) * n).sum(-1) >= 0) & (nn > 1e-30)
    height = ((p - a) * n).sum(-1) / torch.where(nn > 1e-30, nn, torch.ones_like(nn))
    q_plane = p - height[..., None] * n
    best_q, best_d = None, None
    for u, e in ((a, ab), (b, bc), (c, ca)):
        ee = (e * e).sum(-1)
        t = (((p - u) * e).sum(-1) / torch.where(ee > 1e-30, ee, torch.ones_like(ee))).clamp(0.0, 1.0)
        q = u + t[..., None] * e
        d = ((p - q) ** 2).sum(-1)
        if best_q is None or best_d is None:  # the first edge (the two are set together)
            best_q, best_d = q, d
        else:
            closer = d < best_d
            best_q = torch.where(closer[..., None], q, best_q)
            best_d = torch.where(closer, d, best_d)
    assert best_q is not None  # set by the first of the three edges
    q = torch.where(inside[..., None], q_plane, best_q)
    return ((p - q) ** 2).sum(-1), q


@dataclass
class PatchFields:
    """Per-segment lattices of a mesh's surface patches (see the module docstring).

    Attributes:
        origin: ``(J, 3)`` local position of each lattice's first node.
        shape: ``(J, 3)`` long, nodes along x, y, z.
        spacing: node spacing ``h`` (m), the same for every segment.
        offset: ``(J,)`` long, where each segment's nodes start in the flat node tables.
        sq: ``(N,)`` squared distance of every node to its segment's patch.
        cand_start: ``(N + 1,)`` long; node ``n``'s candidate faces are ``cand[cand_start[n]:cand_start[n + 1]]``:
            every patch triangle whose distance from the node is within ``h sqrt(3)`` of the nearest's, so
            that for any point of the node's cube (side ``h``) the patch's nearest triangle is among them.
        cand: ``(K,)`` int16 face indices.
        cand_dist: ``(K,)`` float16, a lower bound (rounded down) of each candidate's distance (m) from its node,
            which lets a search skip the candidates that cannot be nearest (:func:`nearest_patch_face`).
        face_segments: ``(F,)`` long, the segment whose patch each face belongs to.
    """

    origin: torch.Tensor
    shape: torch.Tensor
    spacing: float
    offset: torch.Tensor
    sq: torch.Tensor
    cand_start: torch.Tensor
    cand: torch.Tensor
    cand_dist: torch.Tensor
    face_segments: torch.Tensor

    def tensors(self) -> dict:
        """The fields as a flat dict of tensors (for the cache)."""
        return {"origin": self.origin, "shape": self.shape, "spacing": torch.tensor(self.spacing, dtype=DTYPE),
                "offset": self.offset, "sq": self.sq, "cand_start": self.cand_start, "cand": self.cand,
                "cand_dist": self.cand_dist, "face_segments": self.face_segments}

    def values(self, dtype: torch.dtype) -> torch.Tensor:
        """``(N,)`` :attr:`sq` in ``dtype`` (cached per dtype)."""
        cache = self.__dict__.setdefault("_values", {})
        if dtype not in cache:
            cache[dtype] = self.sq.to(dtype)
        return cache[dtype]

    def volumes(self, dtype: torch.dtype) -> torch.Tensor:
        """``(J, 1, X, Y, Z)`` every segment's node values, padded to the largest lattice (cached per dtype)."""
        cache = self.__dict__.setdefault("_volumes", {})
        if dtype not in cache:
            big = self.shape.amax(0)
            out = torch.zeros(self.shape.shape[0], 1, *big.tolist(), dtype=dtype)
            for j, (n, shape) in enumerate(zip(self.offset.tolist(), self.shape.tolist())):
                size = shape[0] * shape[1] * shape[2]
                out[j, 0, :shape[0], :shape[1], :shape[2]] = self.sq[n:n + size].reshape(shape).to(dtype)
            cache[dtype] = out
        return cache[dtype]

    @property
    def node_face(self) -> torch.Tensor:
        """``(N,)`` long: each node's candidate nearest to it (the first of its smallest ``cand_dist``), a face of
        its segment's patch; cached."""
        if "_node_face" not in self.__dict__:
            node = torch.repeat_interleave(torch.arange(len(self.cand_start) - 1), self.cand_start.diff())
            dist = self.cand_dist.float()
            least = torch.full((len(self.cand_start) - 1,), float("inf")).scatter_reduce(0, node, dist, "amin")
            slot = (dist == least.index_select(0, node)).nonzero()[:, 0]
            first = torch.full_like(node[:len(least)], len(node)).scatter_reduce(0, node.index_select(0, slot), slot,
                                                                                 "amin")
            self.__dict__["_node_face"] = self.cand.index_select(0, first).long()
        return self.__dict__["_node_face"]

    @classmethod
    def from_tensors(cls, t: dict) -> PatchFields:
        return cls(t["origin"], t["shape"], float(t["spacing"]), t["offset"], t["sq"], t["cand_start"], t["cand"],
                   t["cand_dist"], t["face_segments"])


def face_segments(faces: torch.Tensor, vertex_segments: torch.Tensor) -> torch.Tensor:
    """``(F,)`` the patch of every face: the highest-numbered (child-most) segment among its vertices'."""
    return vertex_segments[faces].max(-1).values


def build_fields(rest_vertices: torch.Tensor, faces: torch.Tensor, vertex_segments: torch.Tensor,
                 rest_joints: torch.Tensor, spacing: float = 0.015, margin: float = 0.12,
                 chunk: int = 2048) -> PatchFields:
    """Build the lattices of every segment's patch in its rest frame (local = rest position - rest joint)."""
    fseg = face_segments(faces, vertex_segments)
    n_seg = rest_joints.shape[0]
    origins, shapes, offsets, sqs, counts, cands, dists = [], [], [], [], [], [], []
    total = 0
    band = spacing * 3 ** 0.5
    bar = library_bar(n_seg, "mesh dummy: distance lattices (built once, then cached)", unit="segment")
    for j in range(n_seg):
        ids = (fseg == j).nonzero()[:, 0]
        tri = rest_vertices[faces[ids]] - rest_joints[j]  # (T, 3, 3) local
        lo = tri.reshape(-1, 3).amin(0) - margin
        hi = tri.reshape(-1, 3).amax(0) + margin
        shape = torch.ceil((hi - lo) / spacing).long() + 1
        axes = [lo[k] + spacing * torch.arange(int(shape[k]), dtype=DTYPE) for k in range(3)]
        nodes = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        sq, count, near, dist = _near_triangles(nodes, tri, band, chunk)
        origins.append(lo)
        shapes.append(shape)
        offsets.append(total)
        sqs.append(sq)
        counts.append(count)
        cands.append(ids[near])
        dists.append(dist)
        total += nodes.shape[0]
        bar.update()
    bar.close()
    start = torch.cat([torch.zeros(1, dtype=torch.long), torch.cat(counts).cumsum(0)])
    # float16 rounds to nearest within 2^-11 relative, so scaling by 1 - 2^-10 first rounds every value down
    # (below float16's normal range its absolute error, 3e-8 m, is covered by the search's slack)
    lower = (torch.cat(dists) * (1 - 2.0 ** -10)).to(torch.float16)
    return PatchFields(torch.stack(origins), torch.stack(shapes), spacing, torch.tensor(offsets), torch.cat(sqs),
                       start, torch.cat(cands).to(torch.int16), lower, fseg)


def _near_triangles(nodes: torch.Tensor, tri: torch.Tensor, band: float, chunk: int):
    """Exact squared distance ``(N,)`` of nodes to the nearest of triangles ``(T, 3, 3)``, and the triangles
    within ``band`` of the nearest distance: counts ``(N,)``, indices ``(sum counts,)`` node by node and their
    distances from the node ``(sum counts,)``.

    Only triangles whose bounding sphere reaches within ``band`` of the nearest vertex's distance are tested.
    """
    centre = tri.mean(1)  # (T, 3)
    radius = (tri - centre[:, None]).norm(dim=-1).amax(1)  # (T,)
    verts = tri.reshape(-1, 3)
    sq_out = torch.empty(nodes.shape[0], dtype=DTYPE)
    counts, near, dist = [], [], []
    for s in range(0, nodes.shape[0], chunk):
        x = nodes[s:s + chunk]
        upper = torch.cdist(x, verts).amin(1)  # a vertex is a point of the patch
        lower = torch.cdist(x, centre) - radius
        pi, ti = (lower <= upper[:, None] + band + 1e-9).nonzero(as_tuple=True)
        d, _ = point_triangle(x[pi], tri[ti, 0], tri[ti, 1], tri[ti, 2])
        best = torch.full((x.shape[0],), float("inf"), dtype=DTYPE).scatter_reduce(0, pi, d, "amin")
        keep = d.sqrt() <= best[pi].sqrt() + band + 1e-9  # pairs are ordered by node
        sq_out[s:s + chunk] = best
        counts.append(torch.bincount(pi[keep], minlength=x.shape[0]))
        near.append(ti[keep])
        dist.append(d[keep].sqrt())
    return sq_out, torch.cat(counts), torch.cat(near), torch.cat(dist)


def _lattice_coords(fields: PatchFields, local: torch.Tensor, seg: torch.Tensor):
    """Local points ``(*, 3)`` of segments ``seg`` ``(*)`` projected onto their lattice's box: in node units from
    its first node ``(*, 3)``, in metres ``(*, 3)``, and the lattices' shapes ``(*, 3)``."""
    origin = fields.origin.to(local.dtype)[seg]
    shape = fields.shape[seg]
    top = origin + fields.spacing * (shape - 1).to(local.dtype)
    clamped = torch.maximum(torch.minimum(local, top), origin)
    return (clamped - origin) / fields.spacing, clamped, shape


def _cell(fields: PatchFields, local: torch.Tensor, seg: torch.Tensor):
    """Lattice cell of local points ``(*, 3)`` of segments ``seg`` ``(*)``: flat index of its first node,
    the interpolation weights ``(*, 3)`` in it, the lattice strides ``(*, 3)``, and the distance ``(*)`` from
    the point to the lattice box (0 inside)."""
    g, clamped, shape = _lattice_coords(fields, local, seg)
    outside = (local - clamped).norm(dim=-1)
    base = torch.minimum(g.floor().long(), shape - 2).clamp_min(0)
    frac = (g - base.to(g.dtype)).clamp(0.0, 1.0)
    strides = torch.stack([shape[..., 1] * shape[..., 2], shape[..., 2], torch.ones_like(shape[..., 2])], -1)
    first = fields.offset[seg] + (base * strides).sum(-1)
    return first, frac, strides, outside


def _nearest_node(fields: PatchFields, local: torch.Tensor, seg: torch.Tensor):
    """The node of its segment's lattice nearest to each local point ``(P, 3)`` of segments ``seg`` ``(P,)``
    (beyond the lattice: nearest to the point's projection onto the lattice's box): its flat index ``(P,)`` and
    its local position ``(P, 3)`` in the points' dtype."""
    g, _, shape = _lattice_coords(fields, local, seg)
    ijk = torch.minimum(g.round().long(), shape - 1)  # (P, 3)
    flat = fields.offset[seg] + ijk[:, 0] * (shape[:, 1] * shape[:, 2]) + ijk[:, 1] * shape[:, 2] + ijk[:, 2]
    return flat, (fields.origin[seg] + fields.spacing * ijk.to(fields.origin.dtype)).to(local.dtype)


_CORNERS = torch.tensor([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=torch.long)  # (8, 3)


def field_sq_distance(fields: PatchFields, local: torch.Tensor, seg: torch.Tensor) -> torch.Tensor:
    """Interpolated squared distance ``(*)`` of local points ``(*, 3)`` to the patches of segments ``seg`` ``(*)``
    (no gradient; beyond a lattice the distance to it is added to the boundary value's root)."""
    first, frac, strides, outside = _cell(fields, local, seg)
    idx = first[..., None] + (_CORNERS * strides[..., None, :]).sum(-1)  # (*, 8)
    w = torch.where(_CORNERS.bool(), frac[..., None, :], 1 - frac[..., None, :]).prod(-1)  # (*, 8)
    sq = (fields.values(local.dtype)[idx] * w).sum(-1)
    return torch.where(outside > 0, (sq.clamp_min(0).sqrt() + outside) ** 2, sq)


def field_sq_distance_all(fields: PatchFields, local: torch.Tensor) -> torch.Tensor:
    """:func:`field_sq_distance` of points ``(P, J, 3)`` given in every segment's frame, to every segment's
    patch: ``(P, J)``, by one trilinear ``grid_sample`` over the padded lattices (no gradient)."""
    vol = fields.volumes(local.dtype)  # (J, 1, X, Y, Z)
    h = fields.spacing
    origin = fields.origin.to(local.dtype)  # (J, 3)
    last = (fields.shape - 1).to(local.dtype)  # (J, 3)
    g = (local - origin) / h  # (P, J, 3) in node units
    clamped = torch.minimum(g.clamp_min(0.0), last)
    outside = h * (g - clamped).norm(dim=-1)  # (P, J)
    size = torch.tensor(vol.shape[2:], dtype=local.dtype) - 1
    grid = (2 * clamped / size - 1).flip(-1)  # grid_sample's last axis indexes the volume's last dimension
    sq = torch.nn.functional.grid_sample(vol, grid.permute(1, 0, 2)[:, None, None], mode="bilinear",
                                         padding_mode="border", align_corners=True)[:, 0, 0, 0].T  # (P, J)
    return torch.where(outside > 0, (sq.clamp_min(0).sqrt() + outside) ** 2, sq)


def nearest_field_segment(fields: PatchFields, local: torch.Tensor) -> torch.Tensor:
    """``field_sq_distance_all(fields, local).argmin(-1)``: the segment ``(P,)`` whose patch is nearest by the
    lattices, for points ``(P, J, 3)`` given in every segment's frame (no gradient).

    The values of :func:`nearest_field_segment_dense`, to the last bit, for the (point, segment) pairs that can
    be nearest only. A point's segments are compared by a distance: the root of the value interpolated at the
    point's projection onto the segment's lattice box, plus the distance to the box. About a sixth of the pairs
    have the point inside the box; those are interpolated first. Beyond a box the projection lies on its
    boundary, where no value is below :func:`_boundary_floor`, so such a pair is interpolated only if that floor
    plus the distance to the box does not exceed the point's best distance so far (every pair of a point that
    is inside no box). The pairs left out can be neither nearest nor tied with it.
    """
    clamped, outside = _grid_coordinates(fields, local)
    vol = _sampling(fields, local.dtype)[0]
    key = torch.full_like(outside, float("inf"))  # (P, J)
    inside = outside == 0
    _sample_pairs(vol, clamped, outside, inside, key)
    floor = _boundary_floor(fields, local.dtype)  # (J,)
    best = key.amin(1)
    far = (best >= floor.min()).nonzero()[:, 0]  # the points a pair beyond its box may beat (usually none)
    if len(far):
        maybe = torch.zeros_like(inside)
        maybe[far] = ~inside[far] & (outside[far] + floor <= best[far, None])
        _sample_pairs(vol, clamped, outside, maybe, key)
    return key.min(1).indices  # (several times faster than argmin(1) here)


def nearest_field_segment_dense(fields: PatchFields, local: torch.Tensor) -> torch.Tensor:
    """:func:`nearest_field_segment` interpolating every (point, segment) pair, in one ``grid_sample`` over the
    padded lattices (the reference its pruning is tested against)."""
    clamped, outside = _grid_coordinates(fields, local)
    sq = torch.nn.functional.grid_sample(_sampling(fields, local.dtype)[0], clamped.transpose(0, 1)[:, None, None],
                                         mode="bilinear", padding_mode="border", align_corners=True)[:, 0, 0, 0]
    return (sq.T.clamp_min(0).sqrt() + outside).min(1).indices


def _grid_coordinates(fields: PatchFields, local: torch.Tensor):
    """Points ``(P, J, 3)`` in every segment's frame as ``grid_sample`` coordinates in that segment's lattice,
    projected onto the lattice's box, ``(P, J, 3)``, and their distance (m) to the box ``(P, J)``, 0 inside.

    The lattices are stored with their axes reversed (:func:`_sampling`), so the points go to ``grid_sample``
    as they are, in one affine map."""
    _, scale, shift, top, metres = _sampling(fields, local.dtype)
    g = torch.addcmul(shift, local, scale)  # (P, J, 3) grid coordinates
    clamped = torch.clamp(g, min=-torch.ones_like(top), max=top)
    return clamped, ((g - clamped).square_() @ metres.square()).sqrt_()


def _sample_pairs(vol, clamped, outside, pairs, key) -> None:
    """Write into ``key`` ``(P, J)``, at the ``pairs`` ``(P, J)`` (booleans), the distance :func:`nearest_field_segment`
    compares: one ``grid_sample`` per segment, on its lattice ``vol[j]`` at its pairs' coordinates ``clamped``
    ``(P, J, 3)`` (the sampler computes each point on its own: a subset of points gets the same values)."""
    which = pairs.T.nonzero()  # (K, 2): segment, point; by segment
    if len(which) == 0:
        return
    flat = which[:, 1] * pairs.shape[1] + which[:, 0]
    counts = pairs.sum(0).tolist()
    coords = clamped.reshape(-1, 3).index_select(0, flat).split(counts)
    sq = torch.cat([torch.nn.functional.grid_sample(vol[j:j + 1], part[None, None, None], mode="bilinear",
                                                    padding_mode="border", align_corners=True).reshape(-1)
                    for j, part in enumerate(coords) if counts[j]])
    key.view(-1).index_copy_(0, flat, sq.clamp_min(0).sqrt() + outside.view(-1).index_select(0, flat))


#: How far below its boundary nodes' least distance :func:`_boundary_floor` puts a lattice's floor: far more than
#: any rounding of the interpolation (float32's 1e-7 relative) could take a value on the boundary below it.
BOUNDARY_SLACK = 0.99


def _boundary_floor(fields: PatchFields, dtype: torch.dtype) -> torch.Tensor:
    """``(J,)`` a lower bound of the distance (m) to its patch of any point on a segment's lattice box:
    ``BOUNDARY_SLACK`` times the root of the least value on the lattice's six faces (cached per dtype). A point
    on a face is interpolated from that face's nodes alone."""
    cache = fields.__dict__.setdefault("_boundary_floor", {})
    if dtype not in cache:
        floors = []
        for n, shape in zip(fields.offset.tolist(), fields.shape.tolist()):
            values = fields.sq[n:n + shape[0] * shape[1] * shape[2]].reshape(shape)
            faces = [values.select(axis, end) for axis in range(3) for end in (0, -1)]
            floors.append(min(float(f.min()) for f in faces))
        cache[dtype] = (BOUNDARY_SLACK * torch.tensor(floors, dtype=torch.float64).clamp_min(0).sqrt()).to(dtype)
    return cache[dtype]


def _sampling(fields: PatchFields, dtype: torch.dtype):
    """What :func:`nearest_field_segment` needs, cached per dtype: the padded lattices with reversed axes
    ``(J, 1, Z, Y, X)``, the affine map from local points to grid coordinates (``(J, 3)`` scale and shift),
    each lattice's upper corner in grid coordinates ``(J, 3)`` and the metres per grid unit ``(3,)``."""
    cache = fields.__dict__.setdefault("_sampling", {})
    if dtype not in cache:
        vol = fields.volumes(dtype).permute(0, 1, 4, 3, 2).contiguous()
        size = torch.tensor(fields.volumes(dtype).shape[2:], dtype=torch.float64) - 1  # (3,) x, y, z
        unit = fields.spacing * size / 2  # metres per grid unit
        scale = (1 / unit).expand(fields.origin.shape)
        shift = -fields.origin / unit - 1
        top = 2 * (fields.shape - 1).to(torch.float64) / size - 1
        cache[dtype] = (vol, scale.to(dtype), shift.to(dtype), top.to(dtype), unit.to(dtype))
    return cache[dtype]


def patch_triangles(rest_vertices: torch.Tensor, faces: torch.Tensor, face_seg: torch.Tensor,
                    rest_joints: torch.Tensor) -> torch.Tensor:
    """``(F, 3, 3)`` every face in the rest frame of the segment whose patch it belongs to."""
    return rest_vertices[faces] - rest_joints[face_seg][:, None]


def face_table(triangles: torch.Tensor) -> torch.Tensor:
    """``(15, F)`` what :func:`closest_on_faces` needs of each triangle ``(F, 3, 3)``, one column per triangle (the
    kernels work on rows of contiguous values, one per triangle or point): the corner ``a``, the edges ``ab`` and
    ``ac``, the normal ``ab x ac`` (3 rows each), then ``ab.ab``, ``ac.ac`` and ``ab.ac``.

    A degenerate triangle (no area) is the segment of its longest edge, stored as ``a`` = its start and
    ``ab = ac`` = the edge, whose closest point :func:`closest_on_faces` finds on that segment (its normal is zero).
    """
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    ab, ac = b - a, c - a
    n = torch.cross(ab, ac, dim=-1)
    flat = (n * n).sum(-1) <= 1e-30
    if bool(flat.any()):
        starts, edges = torch.stack([a, b, a], 1), torch.stack([ab, c - b, ac], 1)  # (F, 3, 3)
        longest = (edges * edges).sum(-1).argmax(1)[:, None, None].expand(-1, 1, 3)
        start, edge = starts.gather(1, longest)[:, 0], edges.gather(1, longest)[:, 0]
        a = torch.where(flat[:, None], start, a)
        ab = torch.where(flat[:, None], edge, ab)
        ac = torch.where(flat[:, None], edge, ac)
        n = torch.where(flat[:, None], torch.zeros_like(n), n)
    dots = torch.stack([(ab * ab).sum(-1), (ac * ac).sum(-1), (ab * ac).sum(-1)], -1)
    return torch.cat([a, ab, ac, n, dots], -1).T.contiguous()


# The kernels below select with float arithmetic only: on this CPU, on 20000 values, a comparison producing
# booleans cost 2 to 6 times an elementwise multiply and torch.where 8 to 30 times (float64, float32);
# `torchcap bench kernels` times the kernel against the reference.

def _step(x: torch.Tensor) -> torch.Tensor:
    """1 where ``x > 0``, else 0 (NaN stays NaN)."""
    return x.sign().clamp_min(0)


def _ratio(num: torch.Tensor, den: torch.Tensor) -> torch.Tensor:
    """``num / den``, and ``num`` where ``den`` is 0 (``den >= 0``; a negative one, from rounding, divides by
    ``den + 2`` and its result is discarded by the callers)."""
    return num / (den + (1 - den.sign()))


def closest_on_faces(p: torch.Tensor, cols: torch.Tensor):
    """Closest points of triangles to points, one triangle per point: ``p`` ``(3, Q)`` and the triangles'
    :func:`face_table` columns ``(15, Q)``; squared distance ``(Q,)`` and closest point ``(3, Q)`` (no gradient
    needed or given; :func:`point_triangle` is the reference).

    The closest point is ``a + s ab + t ac``: the projection onto the plane when its barycentric coordinates
    ``(s, t)`` are inside the triangle (edges included), otherwise the nearest of the three edges' clamped
    projections (ties: either, they are the same corner). Every candidate is a point of the triangle and the
    nearest is kept, so rounding on a near-degenerate triangle cannot return a point off it; degenerate ones
    (see :func:`face_table`) have no inside and get their segment's closest point.
    """
    a, ab, ac = cols[0:3], cols[3:6], cols[6:9]
    bb, cc, bc = cols[12], cols[13], cols[14]
    ap = p - a
    d1, d2, pp = (ab * ap).sum(0), (ac * ap).sum(0), (ap * ap).sum(0)
    # each edge's closest point, as (s, t), and its squared distance |ap - s ab - t ac|^2
    t_ab = _ratio(d1, bb).clamp(0, 1)
    sq_ab = pp - t_ab * (2 * d1 - t_ab * bb)
    t_ac = _ratio(d2, cc).clamp(0, 1)
    sq_ac = pp - t_ac * (2 * d2 - t_ac * cc)
    ee, de = bb + cc - 2 * bc, d2 - d1 - bc + bb  # |c - b|^2, (p - b).(c - b)
    t_bc = _ratio(de, ee).clamp(0, 1)
    sq_bc = (pp - 2 * d1 + bb) - t_bc * (2 * de - t_bc * ee)
    take = _step(sq_ab - sq_ac)  # edge ac strictly nearer than ab
    s, t = t_ab - take * t_ab, take * t_ac
    best = sq_ab + take * (sq_ac - sq_ab)
    take = _step(best - sq_bc)  # edge bc strictly nearer than both
    s, t, best = s + take * (1 - t_bc - s), t + take * (t_bc - t), best + take * (sq_bc - best)
    # the face: the projection's barycentric coordinates, kept when inside the triangle (edges included) and
    # no farther than the nearest edge (which it never is unless rounding spoiled a near-degenerate triangle's)
    area = bb * cc - bc * bc  # |ab x ac|^2
    # (clamped, so that a near-zero area cannot make them infinite: a value outside [0, 1] stays outside it)
    fs, ft = _ratio(cc * d1 - bc * d2, area).clamp(-1, 2), _ratio(bb * d2 - bc * d1, area).clamp(-1, 2)
    sq_face = pp - 2 * (fs * d1 + ft * d2) + fs * fs * bb + ft * ft * cc + 2 * fs * ft * bc
    inside = (1 - _step(-torch.minimum(torch.minimum(fs, ft), 1 - fs - ft))) * _step(area)
    take = inside * (1 - _step(sq_face - best))
    s, t = s + take * (fs - s), t + take * (ft - t)
    q = a + s * ab + t * ac
    return ((p - q) ** 2).sum(0), q


def nearest_patch_face(fields: PatchFields, local: torch.Tensor, seg: torch.Tensor, table: torch.Tensor,
                       hint: torch.Tensor | None = None) -> torch.Tensor:
    """The face ``(P,)`` of each point's segment patch nearest to it (exact; no gradient).

    Only the candidates of the point's nearest node ``n`` that can be nearest are tested: a face ``f`` at
    distance ``d(n, f)`` from the node is at least ``d(n, f) - |p - n|`` from the point, so it is skipped when
    that exceeds an upper bound ``u`` of the point's distance to the patch, ``d(n, f) > u + |p - n|``. The bound
    is ``d(n) + |p - n|`` (``d(n)`` the node's distance), or the point's distance to one face of the patch when
    that is smaller: its ``hint`` (its previous nearest face: then about a third of the candidates are tested), or
    without one the node's own nearest face (:attr:`PatchFields.node_face`; searches without hints, recorded from
    a fit of the walk, took 10.5 instead of 16.7 ms on one thread). The bound only drops faces that cannot be
    nearest, so the result is the same with any hint (ties go to the node's first candidate either way).

    Args:
        local: ``(P, 3)`` the points in their segment's rest frame.
        seg: ``(P,)`` each point's segment.
        table: ``(15, F)`` :func:`face_table` of :func:`patch_triangles`.
        hint: optional ``(P,)`` a face of each point's patch (any face of the segment ``seg``), or -1 for none.
    """
    with torch.no_grad():
        n_points = local.shape[0]
        node, position = _nearest_node(fields, local, seg)
        cols = table.to(local.dtype)
        p = local.T.contiguous()  # (3, P)
        reach = (local - position).norm(dim=-1)  # |p - n|
        bound = fields.values(local.dtype).index_select(0, node).clamp_min(0).sqrt() + reach
        # a point's previous face, or else its node's nearest face, bounds its distance
        guess = fields.node_face.index_select(0, node)
        if hint is not None and len(hint):
            guess = torch.where(hint >= 0, hint, guess)
        d_hint, _ = closest_on_faces(p, cols.index_select(1, guess))
        bound = torch.minimum(bound, d_hint.sqrt())
        start = fields.cand_start.index_select(0, node)
        count = fields.cand_start.index_select(0, node + 1) - start
        point = torch.repeat_interleave(torch.arange(n_points), count)  # (Q,) pair -> point
        shift = start - (torch.cumsum(count, 0) - count)  # slot = shift[point] + pair index
        slot = torch.arange(point.shape[0]) + shift.index_select(0, point)  # (Q,) index into cand
        limit = bound + reach + 1e-6  # the slack covers rounding (and float16's below 6e-5 m)
        keep = (fields.cand_dist.index_select(0, slot).to(local.dtype) <= limit.index_select(0, point)).nonzero()[:, 0]
        point = point.index_select(0, keep)
        face = fields.cand.index_select(0, slot.index_select(0, keep)).long()
        d, _ = closest_on_faces(p.index_select(1, point), cols.index_select(1, face))
        best = torch.full((n_points,), float("inf"), dtype=d.dtype).scatter_reduce(0, point, d, "amin")
        hit = (d <= best.index_select(0, point)).nonzero()[:, 0]
        pick = torch.full((n_points,), point.shape[0], dtype=torch.long).scatter_reduce(
            0, point.index_select(0, hit), hit, "amin")
        return face.index_select(0, pick)


def face_sq_distance(local: torch.Tensor, table: torch.Tensor, face: torch.Tensor):
    """Exact squared distance ``(P,)`` of points given in their segment's rest frame ``(P, 3)`` to one patch
    face each (``face`` ``(P,)`` columns of the :func:`face_table` ``table``), differentiable in the points; and
    whether each point lies on the face's outer side ``(P,)``."""
    with torch.no_grad():
        cols = table.to(local.dtype).index_select(1, face)  # (15, P)
        _, q = closest_on_faces(local.detach().T.contiguous(), cols)
        q = q.T
        outside = ((local.detach() - q) * cols[9:12].T).sum(-1) > 0
    # the closest point's own motion does not change the distance to first order: d(|p - q|^2)/dp = 2 (p - q)
    return ((local - q) ** 2).sum(-1), outside


class _PosedFaceSqDistance(torch.autograd.Function):
    """:func:`posed_face_sq_distance`, with its gradient summed per frame (see there)."""

    @staticmethod
    def forward(ctx, rotations, joints, points, index, cols):
        r = rotations.reshape(-1, 9).T.contiguous().index_select(1, index).view(3, 3, -1)  # (3, 3, P) R[m, k]
        v = points.T - joints.T.contiguous().index_select(1, index)  # (3, P) p - t
        local = (r * v[:, None, :]).sum(0)  # (3, P) R^T (p - t)
        _, q = closest_on_faces(local, cols)
        e = local - q  # (3, P) the residual in the frame
        outside = (e * cols[9:12]).sum(0) > 0
        ctx.mark_non_differentiable(outside)
        ctx.save_for_backward(rotations, joints, points, index, e)
        return (e * e).sum(0), outside

    @staticmethod
    @once_differentiable  # (its operations run on saved values: a second derivative would be wrong)
    def backward(ctx, grad, _):
        rotations, joints, points, index, e = ctx.saved_tensors
        a = 2 * grad[:, None] * e.T  # (P, 3) dL/dlocal of every point
        s = rotations.shape[0]
        # dL/dR = sum (p - t) a^T and dL/dt = -R sum a, over each frame's points, in one scatter
        both = torch.cat([a, (points[:, :, None] * a[:, None, :]).reshape(-1, 9)], 1)  # (P, 12)
        sums = a.new_zeros(s, 12).index_add_(0, index, both)
        sum_a, sum_pa = sums[:, :3], sums[:, 3:].reshape(s, 3, 3)
        grad_rotations = sum_pa - joints[:, :, None] * sum_a[:, None, :]
        grad_joints = -(rotations @ sum_a[:, :, None])[:, :, 0]
        return grad_rotations, grad_joints, None, None, None


def posed_face_sq_distance(points: torch.Tensor, rotations: torch.Tensor, joints: torch.Tensor,
                           index: torch.Tensor, faces: torch.Tensor):
    """Exact squared distance ``(P,)`` of world points ``(P, 3)`` to one patch face each, the face posed rigidly
    by one of ``S`` frames (rotation ``(S, 3, 3)``, origin ``(S, 3)``; point ``i`` uses frame ``index[i]``):
    ``|R^T (p - t) - q|^2``, ``q`` the face's closest point to ``R^T (p - t)``; and whether each point lies on
    the face's outer side ``(P,)``. ``faces`` ``(15, P)`` holds each point's face's :func:`face_table` column
    (``table.index_select(1, face)``, in the points' dtype: a fit keeps it between searches).

    Differentiable in ``rotations`` and ``joints``, with the gradient of :func:`face_sq_distance` of the points
    moved into their frames, but summed per frame by hand: ``dL/dR = sum_i (p_i - t) a_i^T`` and
    ``dL/dt = -R sum_i a_i`` with ``a_i = 2 dL/dd_i (R^T (p_i - t) - q_i)`` (the closest point's own motion does
    not change the distance to first order): one scatter instead of autograd's graph over every point.
    """
    return _PosedFaceSqDistance.apply(rotations, joints, points, index, faces)


def patch_sq_distance(fields: PatchFields, local: torch.Tensor, seg: torch.Tensor, table: torch.Tensor):
    """Exact squared distance ``(P,)`` of points (in their segment's rest frame, ``(P, 3)``) to their segment's
    patch, differentiable (:func:`nearest_patch_face` then :func:`face_sq_distance`, ``table`` the
    :func:`face_table` of the patch triangles); also the face and the outside flag ``(P,)``."""
    face = nearest_patch_face(fields, local.detach(), seg, table)
    sq, outside = face_sq_distance(local, table, face)
    return sq, face, outside


def patch_distances_reference(points: torch.Tensor, triangles: torch.Tensor, face_seg: torch.Tensor,
                              n_segments: int) -> torch.Tensor:
    """Slow reference: squared distance ``(N, J)`` of world points ``(N, 3)`` to every segment's posed patch,
    every point against every triangle; ``triangles`` ``(F, 3, 3)`` are the faces posed rigidly with their
    patch's segment (world coordinates)."""
    out = torch.full((points.shape[0], n_segments), float("inf"), dtype=points.dtype)
    for f in range(triangles.shape[0]):
        a, b, c = (triangles[f, k].expand_as(points) for k in range(3))
        d, _ = point_triangle(points, a, b, c)
        j = int(face_seg[f])
        out[:, j] = torch.minimum(out[:, j], d)
    return out
