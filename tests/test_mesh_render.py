"""Mesh silhouettes against an independent Moller-Trumbore ray-triangle test, with and without lens distortion."""

import numpy as np
import pytest
import torch

from torchcap.bodies.mesh.model import MeshDummy
from torchcap.bodies.mesh.render import back_facing, render_mesh, render_mesh_camera
from torchcap.cameras import Rig, pixel_rays
from torchcap.cameras.presets import preset
from torchcap.errors import TorchcapError


@pytest.fixture(scope="module")
def posed():
    dummy = MeshDummy()
    pose = dummy.standing_pose()[None].clone()
    pose[0, 3], pose[0, 12], pose[0, 18], pose[0, 22], pose[0, 28] = 0.4, -0.5, -0.9, -0.5, 0.6
    return dummy.vertices(pose), dummy.faces


def ray_hits(origin, dirs, tri):
    """Moller-Trumbore: does each ray (origin, dirs (N, 3)) hit any triangle (F, 3, 3)? Also the smallest edge
    margin."""
    v0, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    hits, margins = np.zeros(len(dirs), bool), np.full(len(dirs), np.inf)
    for i, d in enumerate(dirs):
        pvec = np.cross(d, e2)
        det = (e1 * pvec).sum(1)
        ok = np.abs(det) > 1e-15
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        tvec = origin - v0
        u = (tvec * pvec).sum(1) * inv
        qvec = np.cross(tvec, e1)
        v = (d * qvec).sum(1) * inv
        t = (e2 * qvec).sum(1) * inv
        inside = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
        hits[i] = inside.any()
        near = ok & (t > 0)
        margins[i] = np.abs(np.stack([u, v, 1 - u - v], 1)[near]).min() if near.any() else np.inf
    return hits, margins


def distorted(rig):
    dist = rig.dist.clone()
    dist[:, :] = torch.tensor([-0.12, 0.03, 0.001, -0.002, 0.0], dtype=torch.float64)
    return Rig(rig.names, rig.K, rig.R, rig.t, dist, rig.sizes)


@pytest.mark.parametrize("camera, distortion, closed", [(0, False, False), (4, False, False), (2, True, False),
                                                        (0, False, True), (4, False, True), (2, True, True)])
def test_silhouette_equals_ray_triangle_reference(posed, camera, distortion, closed):
    """The silhouette, testing every triangle or only those not facing away (``closed``), against rays cast at
    every triangle."""
    vertices, faces = posed
    rig = distorted(preset("P1+top")) if distortion else preset("P1+top")
    sil = render_mesh_camera(vertices, faces, rig, camera, closed=closed)[0]
    assert sil.any()
    origin, dirs = pixel_rays(rig, camera)
    # every pixel of the silhouette's bounding box, widened: inside, outside and the whole outline
    ys, xs = sil.nonzero(as_tuple=True)
    y0, y1 = max(0, int(ys.min()) - 3), min(sil.shape[0], int(ys.max()) + 4)
    x0, x1 = max(0, int(xs.min()) - 3), min(sil.shape[1], int(xs.max()) + 4)
    box = dirs[y0:y1, x0:x1].reshape(-1, 3).numpy()
    tri = vertices[0].numpy()[faces.numpy()]
    hits, margins = ray_hits(origin.numpy(), box, tri)
    ours = sil[y0:y1, x0:x1].reshape(-1).numpy()
    differ = ours != hits
    assert (margins[differ] < 1e-9).all(), f"{differ.sum()} pixels differ away from triangle edges"
    assert differ.sum() <= 2


def test_skipping_back_faces_keeps_every_pixel():
    """Of the closed dummy, the front-facing triangles alone give the same silhouettes, to the pixel, for random
    (often self-intersecting) postures, with and without lens distortion, in both test layouts; about half of the
    triangles are skipped."""
    dummy = MeshDummy()
    gen = torch.Generator().manual_seed(3)
    low, high = dummy.lower_limits, dummy.upper_limits
    poses = dummy.standing_pose()[None].repeat(4, 1)
    poses[:, 6:] = low[6:] + (high[6:] - low[6:]) * torch.rand(4, 26, generator=gen, dtype=torch.float64)
    poses[:, 3:6] = torch.rand(4, 3, generator=gen, dtype=torch.float64) * 2 - 1
    poses[:, :2] = torch.rand(4, 2, generator=gen, dtype=torch.float64) * 2 - 1
    vertices = dummy.vertices(dummy.clamp(poses))
    # without distortion: each triangle's box, or the tiles; with it: the tiles
    for rig, tiles_only in ((preset("P1+top"), False), (preset("P1+top"), True), (distorted(preset("P1+top")), False)):
        for camera in range(len(rig)):
            every = render_mesh_camera(vertices, dummy.faces, rig, camera, tiles_only=tiles_only)
            front = render_mesh_camera(vertices, dummy.faces, rig, camera, tiles_only=tiles_only, closed=True)
            assert every.any() and torch.equal(every, front)
    x_cam = vertices @ rig.R[0].T + rig.t[0]
    skipped = back_facing((x_cam[..., :2] / x_cam[..., 2:])[:, dummy.faces]).double().mean()
    assert 0.4 < skipped < 0.6


def test_back_facing_by_hand():
    """In the normalised plane (x right, y down, looking along +z) a counter-clockwise triangle seen from the
    camera faces it; one seen clockwise faces away; an edge-on one (zero area, or within rounding) is kept."""
    front = torch.tensor([[0.0, 0.0], [0.0, 1.0], [1.0, 0.0]], dtype=torch.float64)  # cross((0,1),(1,0)) = -1
    away = front[[0, 2, 1]]
    edge_on = torch.tensor([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]], dtype=torch.float64)
    nearly = torch.tensor([[0.0, 0.0], [1.0, 0.0], [2.0, 1e-12]], dtype=torch.float64)
    assert back_facing(torch.stack([front, away, edge_on, nearly])).tolist() == [False, True, False, False]
    # the sign is that of n . a in camera coordinates: this triangle at z = 2 with its normal towards the camera
    corners = torch.tensor([[0.0, 0.0, 2.0], [0.0, 1.0, 2.0], [1.0, 0.0, 2.0]], dtype=torch.float64)
    n = torch.linalg.cross(corners[1] - corners[0], corners[2] - corners[0])
    assert float(n @ corners[0]) < 0 and not bool(back_facing((corners[:, :2] / corners[:, 2:])[None])[0])


def test_rig_and_behind_camera(posed):
    vertices, faces = posed
    rig = preset("P1+top")
    sil = render_mesh(vertices, faces, rig)
    assert sil.shape == (1, 5, 512, 512) and (sil.sum((2, 3)) > 500).all()
    behind = vertices.clone()
    behind[..., 2] += 10.0  # lifted above the overhead camera
    with pytest.raises(TorchcapError, match="behind the camera"):
        render_mesh_camera(behind, faces, rig, 4)
