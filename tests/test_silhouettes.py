"""The renderer against independent constructions: projected samples, brute-force casting, an analytic disc."""

import math

import pytest
import torch

from torchcap import SimpleDummy
from torchcap.bodies.simple.distances import segment_sdf
from torchcap.bodies.simple.meshes import solid_meshes
from torchcap.bodies.simple.silhouettes import (
    BOX,
    CYLINDER,
    Primitives,
    dummy_primitives,
    ray_hits,
    render,
    render_camera,
)
from torchcap.cameras import DTYPE, make_rig, nearest_pixel, pixel_rays, project
from torchcap.cameras.presets import preset
from torchcap.testing import random_poses, random_rig


def brute_force(prims, starts, frames, rig, camera):
    """Every pixel ray against every primitive, no culling."""
    origin, dirs = pixel_rays(rig, camera)
    h, w, _ = dirs.shape
    d = dirs.reshape(-1, 3)
    out = torch.zeros(starts.shape[0], h * w, dtype=torch.bool)
    for f in range(starts.shape[0]):
        for p in range(len(prims.kind)):
            j = int(prims.segment[p])
            frame = frames[f, j]
            o = ((origin - starts[f, j]) @ frame).expand(len(d), 3)
            dl = d @ frame
            k = len(d)
            out[f] |= ray_hits(o, dl, prims.kind[p].expand(k), prims.offset[p].expand(k, 2), prims.size[p].expand(k, 2),
                               prims.length[j].expand(k))
    return out.reshape(-1, h, w)


@pytest.mark.parametrize("seed", range(4))
def test_culling_changes_nothing(seed):
    body = SimpleDummy()
    gen = torch.Generator().manual_seed(seed)
    poses = random_poses(gen, 2, body)
    rig = random_rig(gen, 2, distortion=seed % 2 == 1)
    prims = dummy_primitives(body)
    sk = body(poses)
    for c in range(len(rig)):
        fast = render_camera(prims, sk.starts, sk.frames, rig, c)
        assert fast.any() and not fast.all()
        assert torch.equal(fast, brute_force(prims, sk.starts, sk.frames, rig, c))


def _surface_samples(body, poses, sections=160, spacing=0.004):
    pts = []
    sk = body(poses)
    for j, mesh in enumerate(solid_meshes(body, sections)):
        local, _ = __import__("trimesh").sample.sample_surface_even(mesh, int(mesh.area / spacing**2) + 1, seed=j)
        local = torch.tensor(local, dtype=DTYPE)
        pts.append(torch.einsum("bck,nk->bnc", sk.frames[:, j], local) + sk.starts[:, j, None])
        pts.append(torch.einsum("bck,nk->bnc", sk.frames[:, j], torch.tensor(mesh.vertices, dtype=DTYPE))
                   + sk.starts[:, j, None])
    return torch.cat(pts, 1)


@pytest.mark.parametrize("rig_name,seed", [("P1+top", 0), ("random", 1), ("random-distorted", 2)])
def test_against_projected_samples(rig_name, seed):
    body = SimpleDummy()
    gen = torch.Generator().manual_seed(seed)
    poses = random_poses(gen, 2, body)
    if rig_name == "P1+top":
        rig = preset("P1+top")
    else:
        rig = random_rig(gen, 3, distortion=rig_name.endswith("distorted"))
        rig.K[:, :2, :3] *= 4  # larger images: silhouettes of many pixels
        rig.sizes *= 4
    sil = render(body, poses, rig)
    batch = rig.batch()
    # 1. deep interior samples: their pixel must be set
    inner = (torch.rand(2, 60000, 3, generator=gen, dtype=DTYPE) - 0.5) * torch.tensor([1.6, 1.6, 2.0], dtype=DTYPE)
    inner = inner + torch.tensor([0.0, 0.0, 1.0], dtype=DTYPE)
    sdf = segment_sdf(body, body(poses), inner).amin(-1)
    for f in range(2):
        for c in range(len(rig)):
            uv, depth = project(inner[f:f + 1], rig[c].batch())
            footprint = 1.5 * depth[0, 0] / float(rig.K[c, 0, 0]) * (1 + 2 * float(rig.dist[c].abs().sum()))
            deep = sdf[f] < -footprint
            pix = nearest_pixel(uv[0, 0][deep])
            w, h = (int(s) for s in rig.sizes[c])
            on = (pix[:, 0] >= 0) & (pix[:, 0] < w) & (pix[:, 1] >= 0) & (pix[:, 1] < h)
            assert deep.sum() > 100
            assert sil[f, c][pix[on, 1], pix[on, 0]].all()
    # 2. every set pixel lies within a pixel of a projected surface sample
    surf = _surface_samples(body, poses)
    uv, _ = project(surf, batch.index(torch.zeros(2, dtype=torch.long)))
    for f in range(2):
        for c in range(len(rig)):
            w, h = (int(s) for s in rig.sizes[c])
            pix = nearest_pixel(uv[f, c])
            near = torch.zeros(h + 2, w + 2, dtype=torch.bool)
            ok = (pix[:, 0] >= -1) & (pix[:, 0] <= w) & (pix[:, 1] >= -1) & (pix[:, 1] <= h)
            p = pix[ok] + 1
            for dv in (-1, 0, 1):
                for du in (-1, 0, 1):
                    vv, uu = (p[:, 1] + dv).clamp(0, h + 1), (p[:, 0] + du).clamp(0, w + 1)
                    near[vv, uu] = True
            set_pixels = sil[f, c, :h, :w]
            assert set_pixels.any()
            assert not (set_pixels & ~near[1:-1, 1:-1]).any()


def _single_cylinder(radius, length):
    return Primitives(torch.tensor([0]), torch.tensor([CYLINDER]), torch.zeros(1, 2, dtype=DTYPE),
                      torch.tensor([[radius, radius]], dtype=DTYPE), torch.tensor([length], dtype=DTYPE),
                      torch.tensor([math.hypot(radius, length / 2)], dtype=DTYPE))


@pytest.mark.parametrize("size", [(64, 64), (80, 50)])
def test_cylinder_seen_along_its_axis_is_the_analytic_disc(size):
    radius, length, distance = 0.3, 0.5, 3.0
    prims = _single_cylinder(radius, length)
    # camera on the axis, looking down -z at the top cap (z = length)
    rig = make_rig(["c"], [[0.0, 0.0, length + distance]], [[0.0, 0.0, 0.0]], [[1.0, 0.0, 0.0]], [70.0], size)
    starts = torch.zeros(1, 1, 3, dtype=DTYPE)
    frames = torch.eye(3, dtype=DTYPE)[None, None]
    sil = render_camera(prims, starts, frames, rig, 0)[0]
    w, h = size
    v, u = torch.meshgrid(torch.arange(h, dtype=DTYPE), torch.arange(w, dtype=DTYPE), indexing="ij")
    r_px = 70.0 * radius / distance
    r = torch.sqrt((u - (w - 1) / 2) ** 2 + (v - (h - 1) / 2) ** 2)
    clear_cut = (r - r_px).abs() > 1e-6
    assert torch.equal(sil[clear_cut], (r <= r_px)[clear_cut])
    assert sil.sum() > 100


def test_box_primitive_is_a_rectangle():
    prims = Primitives(torch.tensor([0]), torch.tensor([BOX]), torch.zeros(1, 2, dtype=DTYPE),
                       torch.tensor([[0.2, 0.1]], dtype=DTYPE), torch.tensor([0.4], dtype=DTYPE),
                       torch.tensor([0.5], dtype=DTYPE))
    rig = make_rig(["c"], [[0.0, 0.0, 3.4]], [[0.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]], [100.0], (61, 41))
    sil = render_camera(prims, torch.zeros(1, 1, 3, dtype=DTYPE), torch.eye(3, dtype=DTYPE)[None, None], rig, 0)[0]
    # near face at distance 3.0: half extents 0.2 m -> 6.67 px (u), 0.1 m -> 3.33 px (v)
    cols = sil.any(0).nonzero()[:, 0]
    rows = sil.any(1).nonzero()[:, 0]
    assert cols.min() == 30 - 6 and cols.max() == 30 + 6
    assert rows.min() == 20 - 3 and rows.max() == 20 + 3


def test_non_square_and_mixed_sizes():
    body = SimpleDummy()
    rig = preset("P1")
    rig.sizes[1] = torch.tensor([640, 360])
    rig.K[1, 0, 2], rig.K[1, 1, 2] = 319.5, 179.5
    sil = render(body, body.standing_pose()[None], rig)
    assert sil.shape == (1, 4, 512, 640)
    assert not sil[0, 1, 360:].any() and not sil[0, 0, :, 512:].any()
    assert sil[0, 1].any()
