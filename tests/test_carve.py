"""The fast carver equals the dense reference voxel for voxel; the volume formula on hand-checked cases.

The reference of these tests is :func:`numpy_reference`: the carving rule written out again, camera by camera in
numpy, with its own copy of the projection, so that neither carver is checked against code it shares.
"""

import itertools

import numpy as np
import pytest
import torch

from torchcap import SimpleDummy
from torchcap.bodies.simple.silhouettes import render
from torchcap.cameras import DTYPE, RigBatch, distort, make_rig
from torchcap.cameras.presets import preset
from torchcap.carving.carve import (
    Hull,
    attribute_inner,
    attribute_inner_reference,
    boundary_components,
    carve,
    carve_reference,
    distort_bounds,
    hull_from_vertices,
)
from torchcap.carving.grid import VoxelGrid
from torchcap.testing import random_masks, random_rig

KINDS = ["blobs", "noise", "full", "empty"]


def numpy_internal(points: np.ndarray, masks: np.ndarray, rig) -> np.ndarray:
    """Internal flags ``(N,)`` of world points ``(N, 3)``: one camera at a time, pinhole and OpenCV distortion
    spelled out (the conventions of :mod:`torchcap.cameras.rig`)."""
    internal = np.ones(len(points), dtype=bool)
    for c in range(len(rig)):
        R, t, K = rig.R[c].numpy(), rig.t[c].numpy(), rig.K[c].numpy()
        k1, k2, p1, p2, k3 = rig.dist[c].tolist()
        w, h = (int(s) for s in rig.sizes[c])
        cam = points @ R.T + t
        z = cam[:, 2]
        front = z > 0
        zs = np.where(front, z, 1.0)
        x, y = cam[:, 0] / zs, cam[:, 1] / zs
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        u = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
        v = K[1, 1] * yd + K[1, 2]
        i = np.floor(np.clip(u, -1e9, 1e9) + 0.5).astype(np.int64)
        j = np.floor(np.clip(v, -1e9, 1e9) + 0.5).astype(np.int64)
        on_image = front & (i >= 0) & (i < w) & (j >= 0) & (j < h)
        hit = np.zeros(len(points), dtype=bool)
        hit[on_image] = masks[c][j[on_image], i[on_image]]
        internal &= hit
    return internal


def numpy_reference(masks: torch.Tensor, rig, grid: VoxelGrid) -> Hull:
    """The hull of every lattice vertex classified by :func:`numpy_internal`."""
    nx, ny, nz = (n + 1 for n in grid.shape)
    ii, jj, kk = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    idx = np.stack([ii, jj, kk], -1).reshape(-1, 3)
    points = np.asarray(grid.origin) + grid.voxel_size * idx.astype(np.float64)
    vertices = numpy_internal(points, masks.numpy(), rig).reshape(nx, ny, nz)
    return hull_from_vertices(torch.from_numpy(vertices), grid)


def assert_same(fast: Hull, ref: Hull):
    assert fast.inner_voxels == ref.inner_voxels
    assert torch.equal(fast.boundary_index, ref.boundary_index)
    assert torch.equal(fast.boundary_codes, ref.boundary_codes)
    assert torch.equal(fast.inner_mask(), ref.inner_mask())
    assert fast.volume_m3 == pytest.approx(ref.volume_m3, rel=1e-12, abs=1e-15)


def _random_grid(gen, voxel):
    lo = (torch.rand(3, generator=gen, dtype=DTYPE) - 0.5) * 0.6 + torch.tensor([-0.9, -0.9, 0.2], dtype=DTYPE)
    ext = 0.8 + torch.rand(3, generator=gen, dtype=DTYPE) * 1.2
    return VoxelGrid.from_bounds(tuple(lo.tolist()) + tuple((lo + ext).tolist()), voxel)


CASES = list(itertools.product(range(6), [1, 2, 4, 5], KINDS[:2], [False, True]))


@pytest.mark.parametrize("seed,n_cameras,kind,distortion", CASES)
def test_fast_equals_reference_random(seed, n_cameras, kind, distortion):
    gen = torch.Generator().manual_seed(1000 * seed + 10 * n_cameras + distortion)
    rig = random_rig(gen, n_cameras, distortion=distortion, inside=seed % 3 == 0)
    masks = random_masks(gen, rig, kind)
    grid = _random_grid(gen, 0.06 + 0.1 * float(torch.rand(1, generator=gen)))
    expected = numpy_reference(masks, rig, grid)
    assert_same(carve(masks[None], rig.batch(), [grid])[0], expected)
    assert_same(carve_reference(masks, rig, grid), expected)


@pytest.mark.parametrize("kind", KINDS)
def test_fast_equals_reference_uniform_masks(kind):
    gen = torch.Generator().manual_seed(7)
    rig = random_rig(gen, 3)
    masks = random_masks(gen, rig, kind)
    grid = _random_grid(gen, 0.09)
    assert_same(carve(masks[None], rig.batch(), [grid])[0], numpy_reference(masks, rig, grid))


def test_batch_of_views_and_grids_with_different_camera_counts():
    gen = torch.Generator().manual_seed(11)
    rigs = [random_rig(gen, c, distortion=c == 3) for c in (2, 5, 3)]
    masks = [random_masks(gen, r) for r in rigs]
    h = max(m.shape[1] for m in masks)
    w = max(m.shape[2] for m in masks)
    c = max(m.shape[0] for m in masks)
    stacked = torch.zeros(3, c, h, w, dtype=torch.bool)
    for i, m in enumerate(masks):
        stacked[i, :m.shape[0], :m.shape[1], :m.shape[2]] = m
    grids = [_random_grid(gen, 0.07), _random_grid(gen, 0.13), _random_grid(gen, 0.045)]
    hulls = carve(stacked, RigBatch.stack(rigs), grids)
    assert len(hulls) == 9
    for (v, g), hull in zip(itertools.product(range(3), range(3)), hulls, strict=True):
        assert_same(hull, numpy_reference(masks[v], rigs[v], grids[g]))


def test_grids_whose_lattices_overlap_carve_apart():
    """Two grids of one view whose voxel indices cover the same cells (the same size, origins half a voxel apart):
    each item's vertices are its own, as when carved alone."""
    body = SimpleDummy()
    rig = preset("P1+top")
    sil = render(body, body.standing_pose()[None], rig)
    grids = [VoxelGrid.from_bounds((-2.0, -2.0, 0.0, 2.0, 2.0, 2.2), 0.05),
             VoxelGrid.from_bounds((-2.025, -2.025, -0.025, 1.975, 1.975, 2.175), 0.05)]
    for together, grid in zip(carve(sil, rig.batch(), grids), grids, strict=True):
        assert_same(together, carve(sil, rig.batch(), [grid])[0])
        assert together.boundary_voxels > 100


@pytest.mark.parametrize("voxel", [0.05, 0.035])
def test_dummy_in_studio_equals_reference(voxel):
    body = SimpleDummy()
    rig = preset("P1+top")
    pose = body.standing_pose()[None]
    sil = render(body, pose, rig)
    grid = VoxelGrid.from_bounds(voxel_size=voxel)
    fast = carve(sil, rig.batch(), [grid])[0]
    assert_same(fast, numpy_reference(sil[0], rig, grid))
    assert_same(carve_reference(sil[0], rig, grid), fast)
    assert fast.boundary_voxels > 100 and fast.inner_voxels > 10


@pytest.mark.parametrize("seed,n_views,distortion", list(itertools.product(range(3), [2, 4], [False, True])))
def test_random_batches_equal_reference(seed, n_views, distortion):
    """Views of different camera counts (padded cameras) and grids carved in one call."""
    gen = torch.Generator().manual_seed(500 + 10 * seed + n_views + 100 * distortion)
    rigs = [random_rig(gen, int(torch.randint(1, 6, (1,), generator=gen)), distortion=distortion,
                       inside=bool(torch.rand(1, generator=gen) < 0.3)) for _ in range(n_views)]
    masks = [random_masks(gen, r, KINDS[int(torch.randint(0, 4, (1,), generator=gen))]) for r in rigs]
    stacked = torch.zeros(n_views, max(len(r) for r in rigs), max(m.shape[1] for m in masks),
                          max(m.shape[2] for m in masks), dtype=torch.bool)
    for v, m in enumerate(masks):
        stacked[v, :m.shape[0], :m.shape[1], :m.shape[2]] = m
    grids = [_random_grid(gen, 0.06 + 0.1 * float(torch.rand(1, generator=gen))) for _ in range(2)]
    items = [(v, int(torch.randint(0, 2, (1,), generator=gen))) for v in range(n_views)]
    items = items + [(v, 1 - g) for v, g in reversed(items)]  # views out of order, and repeated
    for (v, g), hull in zip(items, carve(stacked, RigBatch.stack(rigs), grids, items), strict=True):
        assert_same(hull, numpy_reference(masks[v], rigs[v], grids[g]))


@pytest.mark.parametrize("seed,distortion,kind", list(itertools.product(range(2), [False, True], ["full", "blobs"])))
def test_pixels_beyond_a_camera_image_are_ignored(seed, distortion, kind):
    """Set pixels in a smaller camera's padding (beyond its own width or height) are off its image."""
    gen = torch.Generator().manual_seed(70 + seed)
    rig = random_rig(gen, 3, distortion=distortion)
    masks = random_masks(gen, rig, kind)
    for c in range(len(rig)):
        w, h = (int(s) for s in rig.sizes[c])
        masks[c, h:, :] = True
        masks[c, :, w:] = True
    grid = VoxelGrid.from_bounds((-3.0, -3.0, -1.0, 3.0, 3.0, 3.0), 0.15)  # reaching beyond the cameras' views
    assert_same(carve(masks[None], rig.batch(), [grid])[0], numpy_reference(masks, rig, grid))


def _top_camera(mask_columns):
    # camera 10 m above (0.1, 0.05), looking down, image x along world x, f = 500 px
    rig = make_rig(["top"], [[0.1, 0.05, 10.0]], [[0.1, 0.05, 0.0]], [[0.0, 1.0, 0.0]], [500.0], (21, 21))
    rig.K[0, 1, 2] = 10.2  # keep vertex projections away from pixel edges
    masks = torch.zeros(1, 21, 21, dtype=torch.bool)
    masks[0, 8:14, mask_columns] = True
    return rig, masks


def test_volume_formula_hand_checked_half_voxel():
    # grid of 2 x 1 x 1 voxels of 0.1 m; vertices at x = 0, 0.1, 0.2 project to columns 5, 10, 15
    grid = VoxelGrid.from_bounds((0.0, 0.0, 0.0, 0.2, 0.1, 0.1), 0.1)
    assert grid.shape == (2, 1, 1)
    rig, masks = _top_camera(slice(5, 6))  # only the x = 0 vertices are internal
    for hull in (carve(masks[None], rig.batch(), [grid])[0], carve_reference(masks, rig, grid),
                 numpy_reference(masks, rig, grid)):
        assert hull.inner_voxels == 0 and hull.boundary_voxels == 1
        assert hull.boundary_index.tolist() == [[0, 0, 0]]
        assert hull.boundary_codes.tolist() == [0b01010101]  # the dx = 0 vertices
        assert hull.volume_m3 == pytest.approx(0.1**3 * 4 / 8, rel=1e-12)


def test_volume_formula_hand_checked_one_and_a_half_voxels():
    grid = VoxelGrid.from_bounds((0.0, 0.0, 0.0, 0.2, 0.1, 0.1), 0.1)
    rig, masks = _top_camera(slice(5, 11))  # vertices at x = 0 and 0.1 internal
    for hull in (carve(masks[None], rig.batch(), [grid])[0], carve_reference(masks, rig, grid),
                 numpy_reference(masks, rig, grid)):
        assert hull.inner_voxels == 1 and hull.boundary_voxels == 1
        assert hull.boundary_index.tolist() == [[1, 0, 0]]
        assert hull.volume_m3 == pytest.approx(0.1**3 * (1 + 4 / 8), rel=1e-12)


def test_points_behind_a_camera_are_external():
    # a full mask and a camera inside the grid looking +x: everything behind it must be carved
    rig = make_rig(["c"], [[0.0, 0.0, 1.0]], [[1.0, 0.0, 1.0]], [[0.0, 0.0, 1.0]], [5.0], (64, 64))
    masks = torch.ones(1, 64, 64, dtype=torch.bool)
    grid = VoxelGrid.from_bounds((-1.0, -1.0, 0.0, 1.0, 1.0, 2.0), 0.1)
    hull = carve(masks[None], rig.batch(), [grid])[0]
    assert_same(hull, numpy_reference(masks, rig, grid))
    assert_same(carve_reference(masks, rig, grid), hull)
    assert (hull.boundary_centres[:, 0] > -0.1).all()  # nothing survives behind the camera (x < 0)


def test_empty_silhouettes_give_an_empty_hull(tmp_path):
    rig = preset("P1")
    masks = torch.zeros(1, 4, 512, 512, dtype=torch.bool)
    hull = carve(masks, rig.batch(), [VoxelGrid.from_bounds(voxel_size=0.05)])[0]
    assert hull.inner_voxels == 0 and hull.boundary_voxels == 0 and hull.volume_m3 == 0
    assert hull.connected().volume_m3 == 0
    assert len(hull.component_volumes()) == 0


def test_distortion_bounds_are_conservative():
    gen = torch.Generator().manual_seed(3)
    for _ in range(200):
        x0, y0 = (torch.rand(2, generator=gen, dtype=DTYPE) - 0.5) * 1.2
        x1 = x0 + torch.rand((), generator=gen, dtype=DTYPE) * 0.4
        y1 = y0 + torch.rand((), generator=gen, dtype=DTYPE) * 0.4
        dist = torch.randn(5, generator=gen, dtype=DTYPE) * torch.tensor([0.2, 0.05, 0.01, 0.01, 0.02], dtype=DTYPE)
        gx, gy = torch.meshgrid(torch.linspace(float(x0), float(x1), 30, dtype=DTYPE),
                                torch.linspace(float(y0), float(y1), 30, dtype=DTYPE), indexing="ij")
        d = distort(torch.stack([gx, gy], -1).reshape(1, -1, 2), dist[None])[0]
        a0, a1, b0, b1 = distort_bounds(x0, x1, y0, y1, dist)
        assert (d[:, 0] >= a0 - 1e-12).all() and (d[:, 0] <= a1 + 1e-12).all()
        assert (d[:, 1] >= b0 - 1e-12).all() and (d[:, 1] <= b1 + 1e-12).all()


def _two_blobs():
    rig = preset("P1+top")
    body = SimpleDummy()
    a = body.standing_pose((-1.0, -1.0))
    b = body.standing_pose((1.0, 1.2))
    sil = render(body, torch.stack([a, b]), rig)
    return rig, (sil[0] | sil[1])[None]


def test_components_and_connected_hull(tmp_path):
    rig, masks = _two_blobs()
    hull = carve(masks, rig.batch(), [VoxelGrid.from_bounds(voxel_size=0.05)])[0]
    vols = hull.component_volumes()
    assert len(vols) >= 2
    assert float(vols.sum()) == pytest.approx(hull.volume_m3, rel=1e-9)
    big = hull.connected()
    assert big.volume_m3 == pytest.approx(float(vols.max()), rel=1e-9)
    # the labels a connected hull carries (all 0) are what attributing it afresh gives
    assert torch.equal(big.component_labels(), boundary_components(big.boundary_index, big.boundary_codes,
                                                                   big.grid.shape))
    assert torch.equal(big.inner_labels(), attribute_inner(big)) and len(big.inner_labels()) > 0
    assert torch.equal(hull.inner_labels(), attribute_inner(hull))  # computed once, the same
    near_b = hull.connected(seed=(1.0, 1.2, 1.0))
    near_a = hull.connected(seed=(-1.0, -1.0, 1.0))
    assert near_a.boundary_centres[:, 0].mean() < 0 < near_b.boundary_centres[:, 0].mean()
    assert near_a.volume_m3 + near_b.volume_m3 <= hull.volume_m3 + 1e-12
    # boundary components follow shared boundary faces: every voxel of one is face-reachable
    labels = hull.component_labels()
    assert labels.shape == (hull.boundary_voxels,)


def reference_components(hull: Hull) -> list[int]:
    """Boundary-voxel components by breadth-first search in Python: two voxels joined when face neighbours whose
    shared face has 1 to 3 internal vertices; labels numbered by each component's first voxel (scipy's order)."""
    index = [tuple(v) for v in hull.boundary_index.tolist()]
    codes = hull.boundary_codes.tolist()
    where = {v: n for n, v in enumerate(index)}
    labels = [-1] * len(index)

    def face_internal(code, axis, side):
        return sum((code >> b) & 1 for b in range(8) if (b >> axis) & 1 == side)

    count = 0
    for start in range(len(index)):
        if labels[start] >= 0:
            continue
        labels[start], queue = count, [start]
        while queue:
            n = queue.pop()
            for axis, side in itertools.product(range(3), (0, 1)):
                nb = list(index[n])
                nb[axis] += 1 if side else -1
                m = where.get(tuple(nb))
                if m is not None and labels[m] < 0 and 0 < face_internal(codes[n], axis, side) < 4:
                    labels[m] = count
                    queue.append(m)
        count += 1
    return labels


def reference_inner_labels(hull: Hull) -> list[int]:
    """Each inner block's component by walking voxel by voxel along +x (then -x) from its first voxel through
    a dense volume of the hull until a boundary voxel; -1 if the walk leaves the grid or meets an outer voxel."""
    shape = hull.grid.shape
    volume = np.full(shape, -2, dtype=np.int64)  # -2 outer, -1 inner, else a boundary voxel's label
    volume[hull.inner_mask().numpy()] = -1
    i, j, k = hull.boundary_index.T.numpy()
    volume[i, j, k] = np.asarray(reference_components(hull), dtype=np.int64)
    out = []
    for lo in hull.inner_lo.tolist():
        label = -1
        for step in (1, -1):
            x = lo[0]
            while 0 <= x < shape[0] and volume[x, lo[1], lo[2]] == -1:
                x += step
            if 0 <= x < shape[0] and volume[x, lo[1], lo[2]] >= 0:
                label = int(volume[x, lo[1], lo[2]])
                break
        out.append(label)
    return out


def _ball_masks(gen: torch.Generator, rig) -> torch.Tensor:
    """``(C, H, W)`` silhouettes of 1 to 4 random balls in the 2 m box (so that the hull is not empty)."""
    from torchcap.cameras import nearest_pixel, project

    n = int(torch.randint(1, 5, (1,), generator=gen))
    centres = torch.rand(n, 3, generator=gen, dtype=DTYPE) * 1.2 + torch.tensor([-0.6, -0.6, 0.4], dtype=DTYPE)
    radii = 0.15 + 0.35 * torch.rand(n, generator=gen, dtype=DTYPE)
    pts = torch.randn(n, 4000, 3, generator=gen, dtype=DTYPE)
    pts = pts / pts.norm(dim=-1, keepdim=True) * torch.rand(n, 4000, 1, generator=gen, dtype=DTYPE) ** (1 / 3)
    pts = (centres[:, None] + radii[:, None, None] * pts).reshape(-1, 3)
    uv, depth = project(pts[None], rig.batch())
    ij = nearest_pixel(uv[0])  # (C, N, 2)
    masks = torch.zeros(len(rig), int(rig.sizes[:, 1].max()), int(rig.sizes[:, 0].max()), dtype=torch.bool)
    for c in range(len(rig)):
        w, h = (int(s) for s in rig.sizes[c])
        ok = (depth[0, c] > 0) & (ij[c, :, 0] >= 0) & (ij[c, :, 0] < w) & (ij[c, :, 1] >= 0) & (ij[c, :, 1] < h)
        masks[c, ij[c, ok, 1], ij[c, ok, 0]] = True
    return masks


@pytest.mark.parametrize("seed", range(24))
def test_components_and_inner_labels_equal_the_references(seed):
    """The boundary components (scipy's csgraph over the whole hull) and the inner blocks' components (one sorted
    search) equal a breadth-first search and a voxel-by-voxel walk, on random hulls of several components."""
    gen = torch.Generator().manual_seed(seed)
    rig = random_rig(gen, int(torch.randint(2, 5, (1,), generator=gen)), distortion=seed % 4 == 0)
    masks = _ball_masks(gen, rig) if seed % 4 else random_masks(gen, rig, "noise" if seed % 8 == 4 else "blobs")
    grid = VoxelGrid.from_bounds((-1.0, -1.0, 0.0, 1.0, 1.0, 2.0), [0.04, 0.05, 0.07][seed % 3])
    hull = carve(masks[None], rig.batch(), [grid])[0]
    assert hull.component_labels().tolist() == reference_components(hull)
    inner = reference_inner_labels(hull)
    assert hull.inner_labels().tolist() == inner
    assert attribute_inner_reference(hull).tolist() == inner
    assert -1 not in inner or hull.boundary_voxels == 0  # an exact hull: every inner block is enclosed


def test_ply_export_opens_in_trimesh(tmp_path):
    import trimesh

    rig = preset("P1+top")
    body = SimpleDummy()
    sil = render(body, body.standing_pose()[None], rig)
    hull = carve(sil, rig.batch(), [VoxelGrid.from_bounds(voxel_size=0.05)])[0]
    path = tmp_path / "hull.ply"
    hull.to_ply(path)
    mesh = trimesh.load(path)
    assert len(mesh.faces) > 100
    lo, hi = mesh.bounds
    centres = hull.boundary_centres.numpy()
    assert (lo <= centres.min(0)).all() and (hi >= centres.max(0)).all()
    assert mesh.volume > hull.volume_m3 * 0.8  # outward-facing quads enclose the hull


def test_a_view_whose_every_camera_is_missing_carves_nothing():
    """Missing masks leave their cameras out; with none left nothing was observed: an empty hull, not the grid."""
    gen = torch.Generator().manual_seed(3)
    rig = random_rig(gen, 3)
    masks = random_masks(gen, rig, "full")
    grid = _random_grid(gen, 0.1)
    batch = RigBatch.stack([rig, rig], missing=[[True, True, True], [True, False, True]])
    none_left, one_left = carve(torch.stack([masks, masks]), batch, [grid])
    assert none_left.inner_voxels == 0 and none_left.boundary_voxels == 0
    assert one_left.inner_voxels + one_left.boundary_voxels > 0  # one camera still carves its cone
    from torchcap.carving.carve import _prepare, internal_points  # the exact point test agrees

    views = _prepare(torch.stack([masks, masks]), batch)
    points = torch.tensor([[[0.0, 0.0, 1.0]] * 2], dtype=DTYPE).expand(2, 2, 3)
    assert not bool(internal_points(views, torch.tensor([0, 1]), points)[0].any())
