"""Mesh silhouettes against an independent Moller-Trumbore ray-triangle test, with and without lens distortion."""

import numpy as np
import pytest
import torch

from torchcap.cameras import Rig, pixel_rays
from torchcap.errors import TorchcapError
from torchcap.mesh_body import MeshDummy
from torchcap.mesh_render import render_mesh, render_mesh_camera
from torchcap.rigs import preset


@pytest.fixture(scope="module")
def posed():
    dummy = MeshDummy()
    pose = dummy.standing_pose()[None].clone()
    pose[0, 3], pose[0, 12], pose[0, 18], pose[0, 22], pose[0, 28] = 0.4, -0.5, -0.9, -0.5, 0.6
    return dummy.vertices(pose), dummy.faces


def ray_hits(origin, dirs, tri):
    """Moller-Trumbore: does each ray (origin, dirs (N, 3)) hit any triangle (F, 3, 3)? Also the smallest edge margin."""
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


@pytest.mark.parametrize("camera, distortion", [(0, False), (4, False), (2, True)])
def test_silhouette_equals_ray_triangle_reference(posed, camera, distortion):
    vertices, faces = posed
    rig = preset("P1+top")
    if distortion:
        dist = rig.dist.clone()
        dist[:, :] = torch.tensor([-0.12, 0.03, 0.001, -0.002, 0.0], dtype=torch.float64)
        rig = Rig(rig.names, rig.K, rig.R, rig.t, dist, rig.sizes)
    sil = render_mesh_camera(vertices, faces, rig, camera)[0]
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


def test_rig_and_behind_camera(posed):
    vertices, faces = posed
    rig = preset("P1+top")
    sil = render_mesh(vertices, faces, rig)
    assert sil.shape == (1, 5, 512, 512) and (sil.sum((2, 3)) > 500).all()
    behind = vertices.clone()
    behind[..., 2] += 10.0  # lifted above the overhead camera
    with pytest.raises(TorchcapError, match="behind the camera"):
        render_mesh_camera(behind, faces, rig, 4)
