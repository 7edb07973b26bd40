"""OpenCV's fisheye model (anipose's ``fisheye = true``): projection against OpenCV, its inverse, the carver's
bounds, carving and rendering through it, and the calibration files."""

import cv2
import numpy as np
import pytest
import torch

from torchcap.cameras import DTYPE, RigBatch, nearest_pixel, pixel_rays, project
from torchcap.cameras.calibration import read_calibration, write_calibration
from torchcap.cameras.projection import distort, undistort
from torchcap.cameras.rig import Rig
from torchcap.carving.carve import carve, carve_reference, distort_bounds_fisheye
from torchcap.carving.grid import VoxelGrid
from torchcap.errors import TorchcapError
from torchcap.testing import random_masks, random_rig


def _lens(gen):
    return torch.cat([torch.randn(4, generator=gen, dtype=DTYPE) * torch.tensor([0.05, 0.02, 0.01, 0.005],
                                                                                  dtype=DTYPE),
                      torch.zeros(1, dtype=DTYPE)])


def _fisheye_rig(gen, cameras=3, every=True):
    rig = random_rig(gen, cameras)
    dist = torch.stack([_lens(gen) for _ in range(cameras)])
    wide = torch.ones(cameras, dtype=torch.bool) if every else torch.arange(cameras) % 2 == 0
    dist = torch.where(wide[:, None], dist, rig.dist)
    return Rig(rig.names, rig.K, rig.R, rig.t, dist, rig.sizes, None, wide)


@pytest.mark.parametrize("seed", range(10))
def test_distortion_matches_opencv_fisheye(seed):
    gen = torch.Generator().manual_seed(seed)
    dist = _lens(gen)
    xy = (torch.rand(300, 2, generator=gen, dtype=DTYPE) - 0.5) * 4  # up to 70 degrees off the axis
    ours = distort(xy[None], dist[None], torch.tensor([True]))[0]
    ref = cv2.fisheye.distortPoints(xy.numpy().reshape(-1, 1, 2), np.eye(3), dist[:4].numpy()).reshape(-1, 2)
    assert np.abs(ours.numpy() - ref).max() < 1e-12
    back = undistort(ours[None], dist[None], fisheye=torch.tensor([True]))[0]
    assert (back - xy).abs().max() < 1e-9


def test_pinhole_cameras_beside_fisheye_ones_keep_their_model():
    dist = torch.tensor([[0.1, 0.01, 0.001, 0.002, 0.0], [0.1, 0.01, 0.001, 0.002, 0.0]], dtype=DTYPE)
    xy = torch.tensor([[[0.3, -0.2]], [[0.3, -0.2]]], dtype=DTYPE)
    both = distort(xy, dist, torch.tensor([False, True]))
    assert torch.equal(both[0], distort(xy[:1], dist[:1])[0])
    assert not torch.allclose(both[0], both[1])


def test_projection_matches_opencv_project_points():
    gen = torch.Generator().manual_seed(3)
    rig = _fisheye_rig(gen, 2)
    points = torch.rand(1, 200, 3, generator=gen, dtype=DTYPE) * 2 - torch.tensor([1.0, 1.0, 0.0], dtype=DTYPE)
    uv, depth = project(points, RigBatch.stack([rig]))
    for c in range(len(rig)):
        front = depth[0, c] > 0
        alpha = float(rig.K[c, 0, 1] / rig.K[c, 0, 0])  # OpenCV's fisheye skew: u = fx (x + alpha y) + cx
        ref, _ = cv2.fisheye.projectPoints(points[0][front].numpy().reshape(-1, 1, 3),
                                           rig.rotation_vectors()[c].numpy(), rig.t[c].numpy(), rig.K[c].numpy(),
                                           rig.dist[c, :4].numpy(), alpha=alpha)
        assert np.abs(uv[0, c][front].numpy() - ref.reshape(-1, 2)).max() < 1e-8


@pytest.mark.parametrize("seed", range(4))
def test_rays_project_back_to_their_pixel_centres(seed):
    gen = torch.Generator().manual_seed(10 + seed)
    rig = _fisheye_rig(gen, 2, every=seed % 2 == 0)
    for c in range(len(rig)):
        origin, dirs = pixel_rays(rig, c)
        h, w, _ = dirs.shape
        points = origin + 2.5 * dirs.reshape(-1, 3)
        uv, _ = project(points[None], RigBatch.stack([rig[c]]))
        v, u = torch.meshgrid(torch.arange(h, dtype=DTYPE), torch.arange(w, dtype=DTYPE), indexing="ij")
        assert torch.allclose(uv[0, 0], torch.stack([u, v], -1).reshape(-1, 2), atol=1e-6)


def test_beyond_90_degrees_is_refused_with_the_reason():
    rig = random_rig(torch.Generator().manual_seed(0), 1)
    K = rig.K.clone()
    K[0, 0, 0] = K[0, 1, 1] = 15.0  # 90 degrees off the axis is inside the image: theta_d = pi / 2 is 24 px out
    wide = Rig(rig.names, K, rig.R, rig.t, torch.zeros(1, 5, dtype=DTYPE), rig.sizes, None, torch.tensor([True]))
    with pytest.raises(TorchcapError, match="fisheye lens distortion.*less than 90 degrees off its axis"):
        pixel_rays(wide, 0)


@pytest.mark.parametrize("seed", range(6))
def test_carver_bounds_hold_every_point_of_the_box(seed):
    gen = torch.Generator().manual_seed(seed)
    dist = _lens(gen) * 4
    lo = (torch.rand(2, generator=gen, dtype=DTYPE) - 0.5) * 3
    hi = lo + torch.rand(2, generator=gen, dtype=DTYPE) * 1.5
    gx, gy = torch.meshgrid(torch.linspace(float(lo[0]), float(hi[0]), 60, dtype=DTYPE),
                            torch.linspace(float(lo[1]), float(hi[1]), 60, dtype=DTYPE), indexing="ij")
    d = distort(torch.stack([gx, gy], -1).reshape(1, -1, 2), dist[None], torch.tensor([True]))[0]
    a0, a1, b0, b1 = distort_bounds_fisheye(lo[0], hi[0], lo[1], hi[1], dist)
    assert bool((d[:, 0] >= a0 - 1e-12).all() and (d[:, 0] <= a1 + 1e-12).all())
    assert bool((d[:, 1] >= b0 - 1e-12).all() and (d[:, 1] <= b1 + 1e-12).all())


@pytest.mark.parametrize("seed", range(4))
def test_fast_carve_equals_the_reference_through_fisheye_lenses(seed):
    gen = torch.Generator().manual_seed(100 + seed)
    rig = _fisheye_rig(gen, 3, every=seed % 2 == 0)
    masks = random_masks(gen, rig, "noise" if seed < 2 else "full")  # full: the hull ends where the views do
    grid = VoxelGrid.from_bounds((-1.0, -1.0, 0.0, 1.0, 1.0, 2.0), 0.08)
    fast = carve(masks[None], RigBatch.stack([rig]), [grid])[0]
    ref = carve_reference(masks, rig, grid)
    assert fast.inner_voxels == ref.inner_voxels and torch.equal(fast.boundary_index, ref.boundary_index)
    assert torch.equal(fast.boundary_codes, ref.boundary_codes)
    assert fast.inner_voxels + fast.boundary_voxels > 0


def test_rendered_silhouettes_hold_the_projected_body():
    from torchcap.bodies import make

    body = make("simple")
    gen = torch.Generator().manual_seed(7)
    rig = _fisheye_rig(gen, 2)
    poses = body.motion("walk")[:1]
    sil = body.render(poses, rig)
    sk = body(poses)
    middles = (sk.starts + sk.ends) / 2  # (1, 14, 3): inside every segment's solid
    uv, depth = project(middles, RigBatch.stack([rig]))
    for c in range(len(rig)):
        w, h = (int(s) for s in rig.sizes[c])
        pix = nearest_pixel(uv[0, c])
        seen = (depth[0, c] > 0) & (pix[:, 0] >= 0) & (pix[:, 0] < w) & (pix[:, 1] >= 0) & (pix[:, 1] < h)
        assert seen.any()
        assert bool(sil[0, c][pix[seen, 1], pix[seen, 0]].all())


def test_anipose_fisheye_files_read_and_write_back(tmp_path):
    text = """[cam_0]
name = "wide"
size = [1280.0, 960.0]
matrix = [[600.0, 0.0, 639.5], [0.0, 600.0, 479.5], [0.0, 0.0, 1.0]]
distortions = [0.05, -0.01, 0.002, -0.0005]
rotation = [0.1, -0.2, 0.3]
translation = [0.5, -0.25, 4.0]
fisheye = true

[cam_1]
name = "plain"
size = [640.0, 480.0]
matrix = [[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]]
distortions = [0.01, 0.0, 0.0, 0.0, 0.0]
rotation = [0.0, 0.0, 0.0]
translation = [0.0, 0.0, 5.0]
fisheye = false
"""
    (tmp_path / "a.toml").write_text(text)
    rig = read_calibration(tmp_path / "a.toml")
    assert rig.fisheye_mask.tolist() == [True, False]
    assert rig.dist[0].tolist() == [0.05, -0.01, 0.002, -0.0005, 0.0]
    write_calibration(rig, tmp_path / "b.toml")
    again = read_calibration(tmp_path / "b.toml")
    assert again.fisheye_mask.tolist() == [True, False] and torch.equal(again.dist, rig.dist)
    import tomllib

    written = tomllib.loads((tmp_path / "b.toml").read_text())
    assert written["cam_0"]["fisheye"] is True and len(written["cam_0"]["distortions"]) == 4
    assert written["cam_1"]["fisheye"] is False and len(written["cam_1"]["distortions"]) == 5
    from torchcap.cameras.easymocap import write_easymocap

    with pytest.raises(TorchcapError, match="fisheye model"):
        write_easymocap(rig, tmp_path / "easymocap")
    (tmp_path / "c.toml").write_text(text.replace("0.002, -0.0005]", "0.002, -0.0005, 0.0]"))
    with pytest.raises(TorchcapError, match="fisheye camera must be 4 numbers"):
        read_calibration(tmp_path / "c.toml")


def test_field_of_view_of_a_fisheye_camera_is_its_lens_angle():
    from torchcap.cameras.coverage import fields_of_view

    K = torch.tensor([[[100.0, 0.0, 99.5], [0.0, 100.0, 99.5], [0.0, 0.0, 1.0]]], dtype=DTYPE).repeat(2, 1, 1)
    R, t = torch.eye(3, dtype=DTYPE).repeat(2, 1, 1), torch.tensor([[0.0, 0.0, 3.0]] * 2, dtype=DTYPE)
    rig = Rig(["pin", "fish"], K, R, t, torch.zeros(2, 5, dtype=DTYPE), torch.tensor([[200, 200]] * 2), None,
              torch.tensor([False, True]))
    fov = fields_of_view(rig)
    assert float(fov[0, 0]) == pytest.approx(2 * np.degrees(np.arctan(1.0)))  # 90: the pinhole's
    assert float(fov[1, 0]) == pytest.approx(2 * np.degrees(1.0))  # equidistant: theta = r_d, 114.6 degrees


def test_calibrate_finds_a_fisheye_camera_whose_lens_is_known():
    from torchcap.cameras.estimate import as_rig, calibrate
    from torchcap.imaging.target import detect, studio_object

    gen = torch.Generator().manual_seed(21)
    rig = _fisheye_rig(gen, 2)
    points = studio_object((0.0, 0.0)) * 0.4 + torch.tensor([0.0, 0.0, 0.6], dtype=DTYPE)  # where the cameras look
    seen = detect(points, rig, 0.05, seed=2)
    world = {f"m{i:03d}": points[i].numpy() for i in range(len(points))}
    pixels = {n: {f"m{i:03d}": np.asarray(uv) for i, uv in d.items()} for n, d in zip(rig.names, seen)}
    known = {n: (rig.K[i].numpy(), rig.dist[i].numpy(), True) for i, n in enumerate(rig.names)}
    fits = calibrate(world, pixels, {n: tuple(rig.sizes[i].tolist()) for i, n in enumerate(rig.names)},
                     intrinsics=known)
    est = as_rig(fits)
    assert est.fisheye_mask.all() and all(f.rms < 0.15 for f in fits)
    assert float((est.centres - rig.centres).norm(dim=-1).max()) < 0.01
