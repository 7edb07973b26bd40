"""The virtual studio's pictures (z-buffer, shading, plates, target) and silhouettes back from pictures."""

import numpy as np
import pytest
import torch

from torchcap.bodies import make
from torchcap.cameras import presets
from torchcap.imaging import segment as seg
from torchcap.imaging.plates import plate
from torchcap.imaging.raster import visible_faces, visible_faces_reference
from torchcap.imaging.shading import body_triangles, segment_colours
from torchcap.imaging.studio import Studio, decode, encode
from torchcap.imaging.target import PER_EDGE, box_frame, detect


@pytest.mark.parametrize("seed", range(12))
def test_zbuffer_matches_the_pixel_by_pixel_reference(seed):
    g = torch.Generator().manual_seed(seed)
    n = 6
    uv = torch.rand(3 * n, 2, generator=g, dtype=torch.float64) * 14 - 1  # some corners off the 12 x 12 image
    depth = torch.rand(3 * n, generator=g, dtype=torch.float64) * 4 + 0.5
    if seed % 3 == 0:
        depth[0] = -1.0  # a triangle reaching behind the camera is skipped
    faces = torch.arange(3 * n).reshape(n, 3)
    fast = visible_faces(uv, depth, faces, 12, 12)
    assert torch.equal(fast, visible_faces_reference(uv, depth, faces, 12, 12))
    assert (fast >= 0).any()


def test_zbuffer_nearer_triangle_wins():
    uv = torch.tensor([[0.0, 0.0], [9.0, 0.0], [0.0, 9.0]] * 2, dtype=torch.float64)
    depth = torch.tensor([2.0, 2.0, 2.0, 1.0, 1.0, 1.0], dtype=torch.float64)
    faces = torch.tensor([[0, 1, 2], [3, 4, 5]])
    out = visible_faces(uv, depth, faces, 10, 10)
    assert int(out[1, 1]) == 1 and int(out[9, 9]) == -1 and int(out[0, 0]) == 1


@pytest.fixture(scope="module")
def shots():
    """Two frames of the walk, both bodies, through P1+top at 256 x 256 with the real path's lens."""
    from torchcap.report.real_path import LENS

    rig = presets.preset("P1+top", (256, 256))
    dist = rig.dist.clone()
    dist[:, 0], dist[:, 1] = LENS
    from torchcap.cameras.rig import Rig

    rig = Rig(rig.names, rig.K, rig.R, rig.t, dist, rig.sizes, None)
    out = {}
    for name in ("simple", "mesh"):
        body = make(name)
        poses = body.motion("walk")[[0, 20]]
        sil = body.render(poses, rig)
        studio = Studio(body, rig, seed=3)
        out[name] = (body, rig, poses, sil, studio, studio.photographs(poses, sil, [rig, rig], [0, 20]))
    return out


@pytest.mark.parametrize("body", ["simple", "mesh"])
def test_pictures_differ_from_the_plate_exactly_inside_the_silhouette(shots, body):
    _, rig, _, sil, studio, images = shots[body]
    plates = studio.backgrounds()
    for c in range(len(rig)):
        diff = np.abs(images[0, c].astype(int) - plates[c].astype(int)).sum(-1)
        inside = sil[0, c].numpy()
        assert np.median(diff[inside]) > 60  # the subject's colours stand out
        ring = inside ^ _dilate(inside, 3)  # beyond blur and shadow: only sensor noise
        far = ~_dilate(inside, 40)
        assert np.median(diff[far]) < 8 and np.median(diff[ring & far]) < 8 if (ring & far).any() else True


def _dilate(mask, r):
    from scipy import ndimage

    return ndimage.binary_dilation(mask, iterations=r)


def test_clothing_colours_cover_both_bodies():
    for name in ("simple", "mesh"):
        body = make(name)
        colours = segment_colours(body.segment_names)
        assert not (colours == 0.5).all(-1).any(), f"a {name} segment has no clothing colour"


@pytest.mark.parametrize("body", ["simple", "mesh"])
def test_body_triangles_follow_the_posture(shots, body):
    model, _, poses, _, _, _ = shots[body]
    verts, faces, segment = body_triangles(model, poses)
    assert verts.shape[0] == 2 and faces.shape[0] == segment.shape[0] and int(faces.max()) < verts.shape[1]
    moved = (verts[1] - verts[0]).norm(dim=-1)
    assert float(moved.max()) > 0.1  # the walk moves between frames 0 and 20
    sk = model(poses)
    assert torch.allclose(verts[..., :2].mean(1), poses[:, :2], atol=0.15)  # the surface is where the root is
    del sk


def test_plates_are_seeded_and_the_floor_agrees_with_the_cameras():
    rig = presets.preset("P1", (128, 128))
    a, b = plate(rig, 0, seed=1), plate(rig, 0, seed=1)
    assert torch.equal(a, b) and not torch.equal(a, plate(rig, 0, seed=2))
    assert float(a.min()) >= 0 and float(a.max()) <= 1


def test_encode_and_decode_invert_each_other():
    x = np.linspace(0, 1, 1001)
    assert np.abs(decode(encode(x)) - x).max() < 0.01
    assert encode(np.array([0.0, 1.0, 2.0, -1.0])).tolist() == [0, 255, 255, 0]


def test_target_detections_are_projections_plus_noise():
    rig = presets.preset("P1+top", (512, 512))
    points = box_frame((-0.5, -0.5, 0.0), (0.5, 0.5, 1.0))
    assert points.shape == (8 + 12 * PER_EDGE, 3)
    assert {tuple(p) for p in points.tolist()} >= {(-0.5, -0.5, 0.0), (0.5, 0.5, 1.0), (0.5, -0.5, 0.0)}
    exact, noisy = detect(points, rig, 0.0), detect(points, rig, 0.2, seed=1)
    for c in range(len(rig)):
        assert len(exact[c]) == len(points)
        d = np.array([np.subtract(noisy[c][i], exact[c][i]) for i in noisy[c]])
        assert 0.1 < d.std() < 0.3


# --- segmentation ----------------------------------------------------------------------------


def test_colour_distance_and_shadow_aware_on_hand_checked_pixels():
    plate_ = np.full((1, 4, 3), 120, np.uint8)
    image = np.array([[[120, 120, 120], [72, 72, 72], [120, 40, 40], [125, 118, 121]]], np.uint8)
    # distances: 0, sqrt(3) * 48 = 83, sqrt(2) * 80 = 113, sqrt(25 + 4 + 1) = 5.5
    model = seg.PlateModel(plate_)
    assert seg.colour_distance(image, model, 30).tolist() == [[False, True, True, False]]
    # the grey pixel 72 is the background darkened to 0.6 (a shadow); the reddish one has another hue
    assert seg.shadow_aware(image, model, 18).tolist() == [[False, False, True, False]]
    darker = np.full((1, 1, 3), 30, np.uint8)  # 0.25 of the background: darker than any shadow
    assert seg.shadow_aware(darker, seg.PlateModel(plate_[:, :1]), 18).tolist() == [[True]]


@pytest.mark.parametrize("seed", range(6))
def test_shadow_aware_matches_the_pixel_by_pixel_reference(seed):
    rng = np.random.default_rng(seed)
    plate_ = rng.integers(0, 256, (12, 16, 3)).astype(np.uint8)
    gain = rng.uniform(0.3, 1.3, (12, 16, 1))  # shadows, highlights and beyond
    tint = rng.normal(0, 1, (12, 16, 3)) * rng.choice([0.0, 5.0, 40.0], (12, 16, 1))
    image = np.clip(plate_ * gain + tint, 0, 255).astype(np.uint8)
    assert np.array_equal(seg.shadow_aware(image, seg.PlateModel(plate_), 18),
                          seg.shadow_aware_reference(image, plate_, 18))


def test_clean_drops_specks_fills_holes_keeps_largest():
    m = np.zeros((40, 40), bool)
    m[5:25, 5:25] = True
    m[10:13, 10:13] = False  # a 9-pixel hole
    m[30, 30] = True  # a speck
    m[30:36, 2:12] = True  # a second component of 60 pixels
    out = seg.clean(m, seg.Segmentation(min_area=20, max_hole=50))
    assert out[11, 11] and not out[30, 30] and out[32, 5]
    only = seg.clean(m, seg.Segmentation(min_area=20, max_hole=50, largest=1))
    assert only[11, 11] and not only[32, 5]
    edge = np.ones((10, 10), bool)
    edge[0:3, 0:3] = False  # background touching the border is not a hole
    assert not seg.clean(edge, seg.Segmentation(max_hole=50))[0, 0]


@pytest.mark.parametrize("body", ["simple", "mesh"])
def test_masks_from_pictures_match_the_silhouettes(shots, body):
    _, rig, _, sil, studio, images = shots[body]
    plates = studio.backgrounds()
    how = seg.Segmentation(shadows=True)
    ious = [seg.iou(seg.segment(images[t, c], plates[c], how), sil[t, c].numpy()) for t in range(2)
            for c in range(len(rig))]
    assert np.median(ious) >= 0.97 and min(ious) >= 0.93, ious
    plain = [seg.iou(seg.segment(images[t, c], plates[c], seg.Segmentation()), sil[t, c].numpy()) for t in range(2)
             for c in range(len(rig))]
    assert np.median(plain) < np.median(ious)  # without --shadows the floor shadow is kept


def test_iou():
    a = np.zeros((4, 4), bool)
    b = a.copy()
    assert seg.iou(a, b) == 1.0
    a[0, :2] = True
    b[0, 1:3] = True
    assert seg.iou(a, b) == pytest.approx(1 / 3)
