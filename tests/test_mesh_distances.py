"""Distances to the mesh dummy's surface patches: the exact point-triangle kernel against trimesh's, the
lattice search against brute force over every triangle, finite gradients on faces, edges and vertices."""

import math

import numpy as np
import pytest
import torch

from torchcap.bodies.frames import to_local_rows
from torchcap.bodies.mesh.distances import (
    _nearest_node,
    closest_on_faces,
    face_sq_distance,
    face_table,
    field_sq_distance,
    field_sq_distance_all,
    nearest_field_segment,
    nearest_patch_face,
    patch_distances_reference,
    patch_sq_distance,
    point_triangle,
    posed_face_sq_distance,
)
from torchcap.bodies.mesh.model import MeshDummy


@pytest.fixture(scope="module")
def dummy():
    return MeshDummy()


def test_point_triangle_matches_trimesh():
    import trimesh

    gen = torch.Generator().manual_seed(0)
    tri = torch.randn(4000, 3, 3, generator=gen, dtype=torch.float64)
    tri[:200, 2] = tri[:200, 0] + 0.5 * (tri[:200, 1] - tri[:200, 0])  # degenerate: collinear
    tri[200:300, 1] = tri[200:300, 0]  # degenerate: two equal corners
    p = 2 * torch.randn(4000, 3, generator=gen, dtype=torch.float64)
    p[300:600] = tri[300:600, 0] + 0.3 * (tri[300:600, 1] - tri[300:600, 0])  # exactly on an edge
    sq, q = point_triangle(p, tri[:, 0], tri[:, 1], tri[:, 2])
    ref = trimesh.triangles.closest_point(tri[300:].numpy(), p[300:].numpy())
    ref_sq = ((p[300:].numpy() - ref) ** 2).sum(1)
    assert np.allclose(sq[300:].numpy(), ref_sq, rtol=1e-9, atol=1e-12)
    assert np.allclose(q[300:].numpy(), ref, atol=1e-9)
    # degenerate triangles: the distance to the segment they collapse to
    for lo, hi, u, v in ((0, 200, 0, 1), (200, 300, 0, 2)):
        a, b = tri[lo:hi, u], tri[lo:hi, v]
        t = (((p[lo:hi] - a) * (b - a)).sum(-1) / ((b - a) ** 2).sum(-1)).clamp(0, 1)
        assert torch.allclose(sq[lo:hi], ((p[lo:hi] - a - t[:, None] * (b - a)) ** 2).sum(-1), atol=1e-12)


def test_point_triangle_hand_checked():
    a, b, c = (torch.tensor(v, dtype=torch.float64) for v in ([0, 0, 0], [1, 0, 0], [0, 1, 0]))
    cases = {(0.2, 0.2, 0.5): 0.25, (2.0, 0.0, 0.0): 1.0, (1.0, 1.0, 0.0): 0.5, (-1.0, -1.0, 1.0): 3.0,
             (0.25, 0.25, 0.0): 0.0}
    for point, expected in cases.items():
        sq, _ = point_triangle(torch.tensor(point, dtype=torch.float64), a, b, c)
        assert float(sq) == pytest.approx(expected, abs=1e-15)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_closest_on_faces_equals_point_triangle(dtype):
    """The table-driven, branch-free kernel against the reference over random triangles and points: points in
    every region, exactly on edges and corners, in the plane, and degenerate triangles."""
    gen = torch.Generator().manual_seed(3)
    n = 6000
    tri = torch.randn(n, 3, 3, generator=gen, dtype=torch.float64)
    tri[:200, 2] = tri[:200, 0] + 0.5 * (tri[:200, 1] - tri[:200, 0])  # collinear
    tri[200:300, 1] = tri[200:300, 0]  # two equal corners
    tri[300:350] = tri[300:350, :1]  # a point
    p = 2 * torch.randn(n, 3, generator=gen, dtype=torch.float64)
    w = torch.rand(n, 1, generator=gen, dtype=torch.float64)
    p[400:700] = tri[400:700, 0] + w[400:700] * (tri[400:700, 1] - tri[400:700, 0])  # on edge ab
    p[700:1000] = tri[700:1000, 1] + w[700:1000] * (tri[700:1000, 2] - tri[700:1000, 1])  # on edge bc
    p[1000:1100] = tri[1000:1100, 2]  # on a corner
    bary = torch.rand(n, 3, generator=gen, dtype=torch.float64)
    bary = bary / bary.sum(-1, keepdim=True)
    p[1100:1400] = (bary[1100:1400, :, None] * tri[1100:1400]).sum(1)  # inside the face
    ref_sq, ref_q = point_triangle(p, tri[:, 0], tri[:, 1], tri[:, 2])
    sq, q = closest_on_faces(p.to(dtype).T.contiguous(), face_table(tri.to(dtype)))
    tol = 1e-10 if dtype == torch.float64 else 2e-5
    assert torch.allclose(sq.double(), ref_sq, rtol=tol, atol=tol)
    # far from a triangle the distance is flat along it, so rounding in the distances compared moves the closest
    # point by up to about sqrt(eps sq)
    slack = 4 * (torch.finfo(dtype).eps * ref_sq).sqrt()
    assert ((q.T.double() - ref_q).norm(dim=-1) <= tol * 10 + slack).all()
    assert (sq[1100:1400] < tol).all() and (sq[400:1100] < tol).all()


@pytest.mark.parametrize("where", ["face", "edge", "vertex", "off"])
def test_gradients_are_finite_on_the_surface(where):
    a, b, c = (torch.tensor(v, dtype=torch.float64) for v in ([0, 0, 0], [1, 0, 0], [0, 1, 0]))
    point = {"face": [0.2, 0.3, 0.0], "edge": [0.5, 0.0, 0.0], "vertex": [1.0, 0.0, 0.0],
             "off": [0.3, -0.4, 0.2]}[where]
    p = torch.tensor(point, dtype=torch.float64, requires_grad=True)
    sq, _ = point_triangle(p, a, b, c)
    (g,) = torch.autograd.grad(sq, p)
    assert torch.isfinite(g).all()
    tris = torch.stack([a, b, c])[None]
    q = p.detach()[None].clone().requires_grad_(True)
    sq2, _ = face_sq_distance(q, face_table(tris), torch.zeros(1, dtype=torch.long))
    (g2,) = torch.autograd.grad(sq2.sum(), q)
    assert torch.isfinite(g2).all() and torch.allclose(g2[0], g, atol=1e-12)  # 2 (p - closest point)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_posed_face_distance_gradient_equals_autograd(seed):
    """The hand-summed gradient of the posed distance against autograd through the obvious formula
    ``|R^T (p - t) - q|^2``, over random frames, faces and points (some exactly on their face, corner or edge,
    where the gradient is zero and must be finite), and the outside flag against the face normal."""
    gen = torch.Generator().manual_seed(seed)
    n_faces, n_frames, n = 40, 7, 900
    tri = torch.randn(n_faces, 3, 3, generator=gen, dtype=torch.float64)
    tri[:3, 2] = tri[:3, 0]  # degenerate
    table = face_table(tri)
    rot, _ = torch.linalg.qr(torch.randn(n_frames, 3, 3, generator=gen, dtype=torch.float64))
    origin = torch.randn(n_frames, 3, generator=gen, dtype=torch.float64)
    index = torch.randint(0, n_frames, (n,), generator=gen)
    face = torch.randint(0, n_faces, (n,), generator=gen)
    local = torch.randn(n, 3, generator=gen, dtype=torch.float64)
    w = torch.rand(n, 3, generator=gen, dtype=torch.float64)
    w = w / w.sum(-1, keepdim=True)
    local[:100] = (w[:100, :, None] * tri[face[:100]]).sum(1)  # on the face
    local[100:150] = tri[face[100:150], 1]  # on a corner
    local[150:200] = 0.5 * (tri[face[150:200], 1] + tri[face[150:200], 2])  # on an edge
    points = (rot[index] @ local[:, :, None])[:, :, 0] + origin[index]
    weight = torch.rand(n, generator=gen, dtype=torch.float64)
    r1, t1 = rot.clone().requires_grad_(True), origin.clone().requires_grad_(True)
    sq, outside = posed_face_sq_distance(points, r1, t1, index, table.index_select(1, face))
    g_r, g_t = torch.autograd.grad((weight * sq).sum(), (r1, t1))
    r2, t2 = rot.clone().requires_grad_(True), origin.clone().requires_grad_(True)
    moved = ((points - t2[index])[:, None, :] @ r2[index])[:, 0]
    sq_ref, outside_ref = face_sq_distance(moved, table, face)
    ref_r, ref_t = torch.autograd.grad((weight * sq_ref).sum(), (r2, t2))
    assert torch.allclose(sq, sq_ref, rtol=1e-12, atol=1e-14)
    assert torch.equal(outside, outside_ref)
    assert torch.isfinite(g_r).all() and torch.isfinite(g_t).all()
    assert torch.allclose(g_r, ref_r, rtol=1e-10, atol=1e-12) and torch.allclose(g_t, ref_t, rtol=1e-10, atol=1e-12)
    assert (sq[:200] < 1e-20).all()
    brute, _ = point_triangle(moved.detach(), tri[face, 0], tri[face, 1], tri[face, 2])
    assert torch.allclose(sq, brute, rtol=1e-10, atol=1e-14)


def _posed_points(dummy, seed, n=1500, spread=0.6, noise=0.04):
    gen = torch.Generator().manual_seed(seed)
    pose = dummy.standing_pose()[None].clone()
    pose[0, 3:] += spread * (torch.rand(29, generator=gen, dtype=torch.float64) - 0.5)
    pose = dummy.clamp(pose)
    patches = dummy.posed_patches(pose)[0]  # (F, 3, 3)
    idx = torch.randint(0, patches.shape[0], (n,), generator=gen)
    w = torch.rand(n, 3, generator=gen, dtype=torch.float64)
    w = w / w.sum(-1, keepdim=True)
    points = (patches[idx] * w[..., None]).sum(1) + noise * torch.randn(n, 3, generator=gen, dtype=torch.float64)
    return pose, patches, points


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_patch_search_equals_brute_force(dummy, seed):
    """For every point and every segment whose lattice holds it, the searched triangle's distance is the patch's
    distance found by testing every triangle; the lattice assignment is within its interpolation error of the
    true nearest patch."""
    pose, patches, points = _posed_points(dummy, seed)
    fields = dummy.fields
    ref = patch_distances_reference(points, patches, fields.face_segments, 15)  # (N, 15)
    sk = dummy(pose)
    rows = torch.zeros(points.shape[0], dtype=torch.long)
    local = to_local_rows(points, rows, sk)  # (N, 15, 3)
    h = fields.spacing
    for j in range(15):
        seg = torch.full((points.shape[0],), j)
        top = fields.origin[j] + h * (fields.shape[j] - 1)
        inside = ((local[:, j] >= fields.origin[j]) & (local[:, j] <= top)).all(-1)
        sq, face, _ = patch_sq_distance(fields, local[inside, j], seg[inside], dummy.patch_table)
        assert inside.sum() > 20
        assert torch.allclose(sq, ref[inside, j], rtol=1e-9, atol=1e-14), j
        assert (fields.face_segments[face] == j).all()
        # a hint (any face of the patch, or none) only prunes the candidates: the same distances
        mine = (fields.face_segments == j).nonzero()[:, 0]
        hint = mine[torch.randint(0, len(mine), (int(inside.sum()),), generator=torch.Generator().manual_seed(j))]
        hint[::3] = -1
        hint[1::3] = face[1::3]  # the true nearest
        hinted = nearest_patch_face(fields, local[inside, j], seg[inside], dummy.patch_table, hint)
        sq_h, _ = face_sq_distance(local[inside, j], dummy.patch_table, hinted)
        assert torch.allclose(sq_h, ref[inside, j], rtol=1e-9, atol=1e-14), j
    assigned = field_sq_distance_all(fields, local).argmin(-1)
    true_min = ref.min(-1).values.sqrt()
    chosen = ref.gather(1, assigned[:, None])[:, 0].sqrt()
    # trilinear interpolation of squared distances errs by at most h^2 / 4 in d^2 near the surface
    assert (chosen - true_min).max() <= h + 1e-9
    assert (assigned == ref.argmin(-1)).float().mean() > 0.95


def test_field_lookups_agree(dummy):
    gen = torch.Generator().manual_seed(4)
    local = 0.3 * torch.randn(3000, 15, 3, generator=gen, dtype=torch.float64)
    seg = torch.arange(15).expand(3000, 15)
    a = field_sq_distance(dummy.fields, local, seg)
    b = field_sq_distance_all(dummy.fields, local)
    assert torch.allclose(a, b, rtol=1e-12, atol=1e-15)


def test_lattice_holds_exact_node_distances(dummy):
    """A node's stored value is its exact squared distance to the patch (every triangle tested)."""
    fields = dummy.fields
    gen = torch.Generator().manual_seed(5)
    tri = dummy.patch_triangles
    for j in (0, 3, 13):
        shape = fields.shape[j].tolist()
        n = shape[0] * shape[1] * shape[2]
        picks = torch.randint(0, n, (200,), generator=gen)
        ix, rest = picks // (shape[1] * shape[2]), picks % (shape[1] * shape[2])
        iy, iz = rest // shape[2], rest % shape[2]
        nodes = fields.origin[j] + fields.spacing * torch.stack([ix, iy, iz], -1).to(torch.float64)
        mine = tri[fields.face_segments == j]
        ref = patch_distances_reference(nodes, mine, torch.zeros(len(mine), dtype=torch.long), 1)[:, 0]
        assert torch.allclose(fields.sq[fields.offset[j] + picks], ref, rtol=1e-12, atol=1e-15)
        nearest = nearest_patch_face(fields, nodes, torch.full((200,), j), dummy.patch_table)
        sq, _ = face_sq_distance(nodes, dummy.patch_table, nearest)
        assert torch.allclose(sq, ref, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_nearest_node_is_the_nearest_lattice_node(dummy, dtype):
    """Against every node of the lattice: the nearest one to the point (beyond the lattice: to its projection
    onto the lattice's box), and its flat index decodes to its position."""
    fields = dummy.fields
    gen = torch.Generator().manual_seed(6)
    h = fields.spacing
    for j in (0, 4, 11):
        shape = fields.shape[j]
        top = fields.origin[j] + h * (shape - 1)
        lo, span = fields.origin[j] - 0.05, (top - fields.origin[j]) + 0.1  # some points beyond the lattice
        local = (lo + span * torch.rand(300, 3, generator=gen, dtype=torch.float64)).to(dtype)
        flat, position = _nearest_node(fields, local, torch.full((300,), j))
        assert position.dtype == dtype
        grid = torch.stack(torch.meshgrid(*[torch.arange(int(n)) for n in shape], indexing="ij"), -1).reshape(-1, 3)
        nodes = fields.origin[j] + h * grid.to(torch.float64)  # (N, 3) in flat order
        box = torch.maximum(torch.minimum(local.double(), top), fields.origin[j])
        brute = torch.cdist(box, nodes).argmin(-1)
        assert torch.equal(flat - fields.offset[j], brute)
        assert torch.equal(position, nodes[brute].to(dtype))


def test_node_face_is_each_nodes_nearest_candidate(dummy):
    fields = dummy.fields
    gen = torch.Generator().manual_seed(7)
    for n in torch.randint(0, len(fields.cand_start) - 1, (400,), generator=gen).tolist():
        lo, hi = int(fields.cand_start[n]), int(fields.cand_start[n + 1])
        dist = fields.cand_dist[lo:hi].float()
        assert int(fields.node_face[n]) == int(fields.cand[lo + int(dist.argmin())])  # argmin: the first least


def test_outside_flag_matches_inside_test(dummy):
    """Points pushed off the rest surface along vertex normals are outside, pushed in are inside."""
    mesh = dummy.rest_mesh
    normals = torch.tensor(np.asarray(mesh.vertex_normals), dtype=torch.float64)
    fields = dummy.fields
    seg = dummy.vertex_segments
    for sign in (1.0, -1.0):
        pts = dummy.rest_vertices + sign * 0.01 * normals
        local = pts - dummy.rest_joints[seg]
        _, _, outside = patch_sq_distance(fields, local, seg, dummy.patch_table)
        frac = outside.double().mean().item()
        assert (frac > 0.97) if sign > 0 else (frac < 0.03), (sign, frac)


def test_posed_patches_are_the_skinned_surface_away_from_seams(dummy):
    gen = torch.Generator().manual_seed(6)
    pose = dummy.clamp(dummy.standing_pose()[None] + 0.5 * (torch.rand(1, 32, generator=gen, dtype=torch.float64) - 0.5)
                       * torch.tensor([0, 0, 0] + [1] * 29, dtype=torch.float64))
    patches = dummy.posed_patches(pose)[0]
    skinned = dummy.vertices(pose)[0][dummy.faces]
    rigid = (dummy.vertex_segments[dummy.faces] == dummy.fields.face_segments[:, None]).all(-1)
    assert rigid.float().mean() > 0.75  # the rest are seam triangles (78 %: the union cuts many small ones there)
    assert torch.allclose(patches[rigid], skinned[rigid], atol=1e-12)
    rest = dummy.posed_patches(dummy.standing_pose()[None])[0]
    assert torch.allclose(rest, dummy.rest_vertices[dummy.faces], atol=1e-12)
    assert not math.isnan(float(patches.sum()))


def test_nearest_field_segment_equals_argmin_of_lattice_distances(dummy):
    """The fast assignment against ``field_sq_distance_all(...).argmin``: points around the posed body, some beyond
    every lattice."""
    pose, _, points = _posed_points(dummy, 7, n=3000, noise=0.08)
    far = torch.randn(300, 3, generator=torch.Generator().manual_seed(8), dtype=torch.float64)
    points = torch.cat([points, 2 * far])
    local = to_local_rows(points, torch.zeros(len(points), dtype=torch.long), dummy(pose))
    for dtype in (torch.float64, torch.float32):
        fast = nearest_field_segment(dummy.fields, local.to(dtype))
        slow = field_sq_distance_all(dummy.fields, local.to(dtype))
        chosen = slow.gather(1, fast[:, None])[:, 0]
        assert (chosen <= slow.amin(-1) * (1 + 1e-5) + 1e-12).all()  # the same minimum (ties: either)
        assert (fast == slow.argmin(-1)).float().mean() > 0.999


@pytest.mark.parametrize("seed", range(6))
def test_pruned_assignment_is_the_dense_one_to_the_last_bit(dummy, seed):
    """``nearest_field_segment`` interpolates only the (point, segment) pairs that can be nearest; over random
    postures, points near the surface and far from it (up to 1.5 m: beyond some or every lattice box), points
    exactly on a box face and points reached through a pair beyond its box, it chooses exactly the segments of
    interpolating every pair, in both dtypes."""
    from torchcap.bodies.mesh.distances import nearest_field_segment_dense

    gen = torch.Generator().manual_seed(100 + seed)
    noise = (0.01, 0.05, 0.15, 0.3, 0.02, 0.08)[seed]
    pose, _, points = _posed_points(dummy, 20 + seed, n=2500, spread=1.2, noise=noise)
    far = 1.5 * (torch.rand(400, 3, generator=gen, dtype=torch.float64) - 0.5) + pose[0, :3]
    sk = dummy(pose)
    local = to_local_rows(torch.cat([points, far]), torch.zeros(len(points) + 400, dtype=torch.long), sk)
    # some points exactly on a face of one of the segments' lattice boxes, in that segment's frame
    fields = dummy.fields
    j = torch.randint(0, 15, (300,), generator=gen)
    top = fields.origin + fields.spacing * (fields.shape - 1).to(torch.float64)
    axis = torch.randint(0, 3, (300,), generator=gen)
    side = torch.randint(0, 2, (300,), generator=gen).bool()
    face = torch.where(side, top[j, axis], fields.origin[j, axis])
    local[torch.arange(300), j, axis] = face
    reached_beyond = 0
    for dtype in (torch.float64, torch.float32):
        x = local.to(dtype)
        fast, dense = nearest_field_segment(fields, x), nearest_field_segment_dense(fields, x)
        assert torch.equal(fast, dense)
        slow = field_sq_distance_all(fields, x)
        g = (x - fields.origin.to(dtype)) / fields.spacing
        beyond = ((g < 0) | (g > (fields.shape - 1).to(dtype))).any(-1)  # (P, J)
        reached_beyond += int(beyond.gather(1, fast[:, None]).sum())
        assert (slow.gather(1, fast[:, None])[:, 0] <= slow.amin(-1) * (1 + 1e-5) + 1e-12).all()
    if seed >= 2:
        assert reached_beyond > 0  # the second stage was needed and taken


def test_boundary_floor_bounds_every_value_on_the_lattice_boxes(dummy):
    """No value interpolated on a segment's lattice box (the projection of every point beyond it) is below its
    floor: random points on all six faces of every box, by the reference interpolation."""
    from torchcap.bodies.mesh.distances import _boundary_floor

    fields = dummy.fields
    gen = torch.Generator().manual_seed(5)
    for dtype in (torch.float64, torch.float32):
        floor = _boundary_floor(fields, dtype)
        assert floor.shape == (15,) and (floor > 0.1).all()  # the lattices reach FIELD_MARGIN beyond their patches
        for j in range(15):
            lo = fields.origin[j]
            hi = lo + fields.spacing * (fields.shape[j] - 1).to(torch.float64)
            p = lo + (hi - lo) * torch.rand(3000, 3, generator=gen, dtype=torch.float64)
            axis = torch.arange(3000) % 3
            p[torch.arange(3000), axis] = torch.where(torch.arange(3000) % 2 == 0, lo[axis], hi[axis])
            values = field_sq_distance(fields, p.to(dtype), torch.full((3000,), j))
            assert (values.clamp_min(0).sqrt() >= floor[j]).all()


def test_kernel_benchmark_runs():
    from torchcap.bench import bench_kernels

    table = bench_kernels(repeats=1, points=300)
    # the mesh dummy's table (header, rule and five kernels), then the simple dummy's (header, rule and two)
    assert table.count("\n| ") == 11 and "nan" not in table and "The simple dummy" in table
