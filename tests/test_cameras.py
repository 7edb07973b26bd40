"""Projection conventions, the inverse of distortion and its failures, rig containers."""

import itertools

import pytest
import torch

from torchcap.cameras import (
    DTYPE,
    Rig,
    RigBatch,
    UndistortError,
    distort,
    intrinsics,
    make_rig,
    nearest_pixel,
    perspective,
    pixel_rays,
    pixels_to_normalised,
    project,
    project_coordinates,
    to_camera,
    undistort,
)
from torchcap.cameras.presets import preset
from torchcap.errors import TorchcapError
from torchcap.rotations import is_rotation
from torchcap.testing import random_rig

NORMAL_LENS = [-0.2, 0.05, 0.001, -0.002, 0.01]
STRONG_LENS = [-0.6, 0.35, 0.0, 0.0, 0.0]  # the fixed-point inversion fails towards the corners of a wide view


def test_look_at_conventions():
    rig = make_rig(["c"], [[5.0, 0.0, 1.0]], [[0.0, 0.0, 1.0]], [[0.0, 0.0, 1.0]], [500.0], (640, 480))
    assert is_rotation(rig.R).all()
    uv, depth = project(torch.tensor([[[0.0, 0.0, 1.0], [0.0, 0.0, 2.0], [0.0, -1.0, 1.0]]], dtype=DTYPE), rig.batch())
    # the target is at the principal point, 5 m in front
    assert torch.allclose(uv[0, 0, 0], torch.tensor([319.5, 239.5], dtype=DTYPE))
    assert torch.isclose(depth[0, 0, 0], torch.tensor(5.0, dtype=DTYPE))
    # world up is image up (smaller v); looking along -x, world +y is on the image right
    assert uv[0, 0, 1, 1] < 239.5
    assert uv[0, 0, 2, 0] < 319.5
    assert torch.allclose(rig.centres, torch.tensor([[5.0, 0.0, 1.0]], dtype=DTYPE))


def test_point_behind_camera_has_negative_depth():
    rig = make_rig(["c"], [[5.0, 0.0, 1.0]], [[0.0, 0.0, 1.0]], [[0.0, 0.0, 1.0]], [500.0])
    _, depth = project(torch.tensor([[[10.0, 0.0, 1.0]]], dtype=DTYPE), rig.batch())
    assert depth[0, 0, 0] < 0


@pytest.mark.parametrize("seed,distortion", list(itertools.product(range(4), [False, True])))
def test_rays_project_to_pixel_centres(seed, distortion):
    gen = torch.Generator().manual_seed(seed)
    rig = random_rig(gen, 3, distortion=distortion)
    for c in range(3):
        origin, dirs = pixel_rays(rig, c)
        h, w, _ = dirs.shape
        points = origin + 2.5 * dirs.reshape(-1, 3)
        uv, depth = project(points[None], rig[c].batch())
        v, u = torch.meshgrid(torch.arange(h, dtype=DTYPE), torch.arange(w, dtype=DTYPE), indexing="ij")
        assert torch.allclose(uv[0, 0], torch.stack([u, v], -1).reshape(-1, 2), atol=1e-9, rtol=0)
        assert torch.all(depth > 0)


def test_undistort_inverts_distort():
    gen = torch.Generator().manual_seed(7)
    xy = (torch.rand(1, 500, 2, generator=gen, dtype=DTYPE) - 0.5) * 1.2
    dist = torch.tensor([NORMAL_LENS], dtype=DTYPE)
    assert torch.allclose(undistort(distort(xy, dist), dist), xy, atol=1e-10)


def _undistort_unchecked(xy_distorted, dist, iterations=40):
    """The fixed-point iteration alone, as it stood before it was checked."""
    k1, k2, p1, p2, k3 = (d[..., None] for d in dist.unbind(-1))
    xd, yd = xy_distorted.unbind(-1)
    x, y = xd.clone(), yd.clone()
    for _ in range(iterations):
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        x, y = (xd - dx) / radial, (yd - dy) / radial
    return torch.stack([x, y], -1)


def test_checking_undistort_changes_no_value():
    gen = torch.Generator().manual_seed(5)
    xy = (torch.rand(3, 400, 2, generator=gen, dtype=DTYPE) - 0.5) * 1.2
    dist = torch.tensor([NORMAL_LENS, [0.1, -0.02, 0.0, 0.003, 0.0], [0.0] * 5], dtype=DTYPE)
    assert torch.equal(undistort(xy, dist), _undistort_unchecked(xy, dist))


def _wide_camera(dist, name="wide"):
    """640 x 480 at a 300 px focal length: image corners at a normalised radius of 1.33."""
    K = intrinsics(300.0, (640, 480))[None]
    return Rig([name], K, torch.eye(3, dtype=DTYPE)[None], torch.zeros(1, 3, dtype=DTYPE),
               torch.tensor([dist], dtype=DTYPE), torch.tensor([[640, 480]]))


def test_undistort_reports_non_convergence():
    rig = _wide_camera(STRONG_LENS)
    v, u = torch.meshgrid(torch.arange(480, dtype=DTYPE), torch.arange(640, dtype=DTYPE), indexing="ij")
    xy = pixels_to_normalised(torch.stack([u, v], -1).reshape(1, -1, 2), rig.K)
    with pytest.raises(UndistortError, match=r"k1=-0\.6, k2=0\.35, p1=0, p2=0, k3=0.*missed by") as err:
        undistort(xy, rig.dist)
    assert err.value.residual * 300 > 100  # hundreds of pixels
    assert err.value.dist == STRONG_LENS
    with pytest.raises(TorchcapError, match=r"camera 'wide': lens distortion \(k1=-0\.6.* px\)"):
        pixel_rays(rig, 0)
    # beyond the range of distort (r_d <= 0.703 at k1 = -0.3: no inverse), and NaN, are reported too
    barrel = torch.tensor([-0.3, 0.0, 0.0, 0.0, 0.0], dtype=DTYPE)
    for point in ([3.0, 2.0], [float("nan"), 0.0]):
        with pytest.raises(UndistortError):
            undistort(torch.tensor([point], dtype=DTYPE), barrel)


def test_normal_lens_round_trips_float64():
    """Project then undistort, and pixel rays then project, agree to 1e-9 in float64."""
    rig = _wide_camera(NORMAL_LENS)
    rig.K[0, :2, :2] = torch.tensor([[520.0, 0.3], [0.0, 515.0]], dtype=DTYPE)  # about 63 degrees across, a skew
    gen = torch.Generator().manual_seed(3)
    xyz = torch.rand(2000, 3, generator=gen, dtype=DTYPE)
    z = 0.5 + 4 * xyz[:, 2:]  # points within the view, 0.5 to 4.5 m away
    points = torch.cat([(xyz[:, :2] - 0.5) * torch.tensor([1.2, 0.9], dtype=DTYPE) * z, z], -1)[None]
    uv, depth = project(points, rig.batch())
    assert bool((depth > 0).all())
    back = undistort(pixels_to_normalised(uv[0], rig.K), rig.dist)
    assert torch.allclose(back, perspective(to_camera(points, rig.batch()))[0], atol=1e-9, rtol=0)
    origin, dirs = pixel_rays(rig, 0)
    uv, _ = project((origin + 3.0 * dirs.reshape(-1, 3))[None], rig.batch())
    v, u = torch.meshgrid(torch.arange(480, dtype=DTYPE), torch.arange(640, dtype=DTYPE), indexing="ij")
    assert torch.allclose(uv[0, 0], torch.stack([u, v], -1).reshape(-1, 2), atol=1e-9, rtol=0)


def test_nearest_pixel_rounds_half_up():
    uv = torch.tensor([[0.49, 0.5], [-0.5, -0.51], [2.5, 3.4999], [1e300, -float("inf")]], dtype=DTYPE)
    assert nearest_pixel(uv).tolist() == [[0, 1], [0, -1], [3, 3], [10**9, -10**9]]


def test_rig_batch_pads_camera_counts():
    gen = torch.Generator().manual_seed(9)
    a, b = random_rig(gen, 2), random_rig(gen, 4)
    batch = RigBatch.stack([a, b])
    assert batch.K.shape == (2, 4, 3, 3)
    assert batch.camera_mask.tolist() == [[True, True, False, False], [True] * 4]
    pts = torch.randn(2, 5, 3, generator=gen, dtype=DTYPE)
    uv, _ = project(pts, batch)
    uv_a, _ = project(pts[:1], a.batch())
    assert torch.allclose(uv[0, :2], uv_a[0])
    assert len(a + b) == 6 and (a + b)[2:].names == b.names


def test_has_distortion():
    gen = torch.Generator().manual_seed(10)
    plain, lens = random_rig(gen, 2), random_rig(gen, 3, distortion=True)
    assert not plain.has_distortion and lens.has_distortion and lens[1].has_distortion
    assert not plain.batch().has_distortion and not RigBatch.stack([plain, preset("P1")]).has_distortion
    assert RigBatch.stack([plain, lens]).has_distortion
    lens.dist[:] = 0
    assert not (plain + lens).has_distortion


def test_project_coordinates_are_project_apart():
    gen = torch.Generator().manual_seed(12)
    rigs = RigBatch.stack([random_rig(gen, 3, distortion=True), random_rig(gen, 2)])
    points = torch.randn(2, 50, 3, generator=gen, dtype=DTYPE)
    uv, depth = project(points, rigs)
    u, v, depth_apart = project_coordinates(points, rigs)
    assert torch.equal(uv, torch.stack([u, v], -1)) and torch.equal(depth, depth_apart)
