import itertools

import pytest
import torch

from torchcap.cameras import (DTYPE, RigBatch, distort, make_rig, nearest_pixel, pixel_rays, project,
                              undistort)
from torchcap.rotations import is_rotation, matrix_to_rodrigues, rodrigues_to_matrix
from torchcap.testing import random_rig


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
        assert torch.allclose(uv[0, 0], torch.stack([u, v], -1).reshape(-1, 2), atol=1e-7)
        assert torch.all(depth > 0)


def test_undistort_inverts_distort():
    gen = torch.Generator().manual_seed(7)
    xy = (torch.rand(1, 500, 2, generator=gen, dtype=DTYPE) - 0.5) * 1.2
    dist = torch.tensor([[-0.2, 0.05, 0.001, -0.002, 0.01]], dtype=DTYPE)
    assert torch.allclose(undistort(distort(xy, dist), dist), xy, atol=1e-10)


def test_nearest_pixel_rounds_half_up():
    uv = torch.tensor([[0.49, 0.5], [-0.5, -0.51], [2.5, 3.4999]], dtype=DTYPE)
    assert nearest_pixel(uv).tolist() == [[0, 1], [0, -1], [3, 3]]


def test_rodrigues_round_trip_float64():
    gen = torch.Generator().manual_seed(8)
    r = torch.randn(200, 3, generator=gen, dtype=DTYPE)
    r = r / r.norm(dim=-1, keepdim=True) * torch.rand(200, 1, generator=gen, dtype=DTYPE) * 3.1
    R = rodrigues_to_matrix(r)
    assert is_rotation(R).all()
    assert torch.allclose(matrix_to_rodrigues(R), r, atol=1e-9)
    assert torch.allclose(rodrigues_to_matrix(torch.zeros(1, 3, dtype=DTYPE)), torch.eye(3, dtype=DTYPE))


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
