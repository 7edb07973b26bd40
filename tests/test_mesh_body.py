"""The mesh dummy (issue 6 groundwork): tree, kinematics against a transform-by-transform reference, the closed
surface, rigid skinning and the true volume against an independent lattice count."""

import math

import numpy as np
import pytest
import torch

from torchcap.bodies.mesh.model import (
    HEIGHT,
    N_PARAMS,
    PARAM_SLICES,
    SEGMENTS,
    SHIPPED_SAMPLES,
    MeshDummy,
    _bind_vertices,
    _sample_patches,
    load_surface,
    write_surface,
)
from torchcap.rotations import axis_rotation


@pytest.fixture(scope="module")
def dummy():
    return MeshDummy()


def random_poses(gen, n, dummy, spread=0.6):
    lo, hi = dummy.lower_limits.clone(), dummy.upper_limits.clone()
    lo[3], hi[3] = -math.pi, math.pi
    mid = 0.5 * (lo + hi)
    poses = mid + spread * (torch.rand(n, N_PARAMS, generator=gen, dtype=torch.float64) - 0.5) * (hi - lo)
    poses[:, 0:3] = torch.tensor([0.1, -0.2, 0.95])
    return dummy.clamp(poses)


def test_tree_and_degrees_of_freedom():
    assert len(SEGMENTS) == 15 and SEGMENTS[0].parent == -1 and SEGMENTS[0].name == "pelvis"
    assert sum(len(s.axes) for s in SEGMENTS) + 3 == N_PARAMS == 32
    assert len(SEGMENTS[0].axes) == len(SEGMENTS[1].axes) == 3 and SEGMENTS[1].parent == 0  # trunk and pelvis
    assert all(s.parent < j for j, s in enumerate(SEGMENTS))


def reference_forward(pose):
    """One segment at a time with 4x4 homogeneous transforms."""
    world = []
    for j, seg in enumerate(SEGMENTS):
        local = torch.eye(4, dtype=torch.float64)
        for k, axis in enumerate(seg.axes):
            r = torch.eye(4, dtype=torch.float64)
            r[:3, :3] = axis_rotation(axis, pose[PARAM_SLICES[j].start + k])
            local = local @ r
        shift = torch.eye(4, dtype=torch.float64)
        if seg.parent < 0:
            shift[:3, 3] = pose[0:3]
            world.append(shift @ local)
        else:
            shift[:3, 3] = torch.tensor(seg.joint, dtype=torch.float64) - torch.tensor(SEGMENTS[seg.parent].joint,
                                                                                      dtype=torch.float64)
            world.append(world[seg.parent] @ shift @ local)
    return world


def test_forward_kinematics_matches_reference(dummy):
    gen = torch.Generator().manual_seed(3)
    poses = random_poses(gen, 6, dummy, spread=1.0)
    sk = dummy(poses)
    for b in range(6):
        ref = reference_forward(poses[b])
        for j, seg in enumerate(SEGMENTS):
            assert torch.allclose(sk.joints[b, j], ref[j][:3, 3], rtol=0, atol=1e-12)
            assert torch.allclose(sk.rotations[b, j], ref[j][:3, :3], rtol=0, atol=1e-12)
            end = ref[j] @ torch.tensor([*(np.subtract(seg.end, seg.joint)), 1.0], dtype=torch.float64)
            assert torch.allclose(sk.ends[b, j], end[:3], rtol=0, atol=1e-12)


def test_rest_surface_is_closed_and_1_80_m_tall(dummy):
    mesh = dummy.rest_mesh
    assert mesh.is_watertight and mesh.is_winding_consistent and len(mesh.faces) > 600
    assert abs(mesh.bounds[1, 2] - HEIGHT) < 1e-6 and abs(mesh.bounds[0, 2]) < 1e-6
    assert torch.allclose(dummy.vertices(dummy.standing_pose()[None])[0], dummy.rest_vertices, atol=1e-12)


def _installed(name):
    import importlib.metadata

    return importlib.metadata.version(name)


def test_shipped_surface_is_the_union_of_the_solids(dummy):
    """The dummy's surface is the shipped one; it is the solids' union: exactly, with the manifold3d that made it,
    and with the same volume (to 0.2 %) with any other; its bindings are recomputed from the solids."""
    shipped = load_surface()
    assert torch.equal(dummy.rest_vertices, shipped["vertices"]) and torch.equal(dummy.faces, shipped["faces"])
    fresh = dummy._union()
    if _installed("manifold3d") == shipped["manifold3d"]:
        assert torch.equal(torch.tensor(np.asarray(fresh.vertices)), shipped["vertices"])
        assert torch.equal(torch.tensor(np.asarray(fresh.faces)), shipped["faces"])
    assert fresh.is_watertight and dummy.rest_mesh.is_watertight
    assert abs(fresh.volume / dummy.rest_mesh.volume - 1) < 2e-3
    assert torch.equal(_bind_vertices(shipped["vertices"].numpy(), dummy.solids), shipped["vertex_segments"])


def test_shipped_patch_samples_lie_on_their_patches(dummy):
    from torchcap.bodies.mesh.distances import face_segments, point_triangle

    fseg = face_segments(dummy.faces, dummy.vertex_segments)
    shipped = load_surface()
    for n in SHIPPED_SAMPLES:
        samples = shipped[f"samples_{n}"]
        assert samples.shape == (15, n, 3) and torch.equal(dummy.surface_samples(n), samples)
        if _installed("trimesh") == shipped["trimesh"]:
            assert torch.equal(_sample_patches(shipped, dummy.rest_joints, n), samples)
        for j in range(15):  # every sample on a triangle of its own patch (the reference point-triangle distance)
            tri = (dummy.rest_vertices - dummy.rest_joints[j])[dummy.faces[fseg == j]]  # (F, 3, 3)
            d2, _ = point_triangle(samples[j][:, None], tri[None, :, 0], tri[None, :, 1], tri[None, :, 2])
            assert d2.min(1).values.max() < 1e-18


def test_a_missing_surface_file_is_named(tmp_path):
    from torchcap.errors import TorchcapError

    with pytest.raises(TorchcapError, match="surface file .*gone.npz is missing"):
        load_surface(tmp_path / "gone.npz")


def test_write_surface_round_trips(tmp_path, monkeypatch):
    """write_surface writes what load_surface reads; from the shipped surface (the union, tested above, is faked
    here to keep this fast) it writes the shipped file's samples, with the trimesh that made them."""
    shipped = load_surface()
    surface = {k: shipped[k] for k in ("vertices", "faces", "vertex_segments")}
    monkeypatch.setattr(MeshDummy, "build_surface", lambda self: surface)
    written = write_surface(tmp_path / "surface.npz")
    back = load_surface(tmp_path / "surface.npz")
    keys = ("vertices", "faces", "vertex_segments", *(f"samples_{n}" for n in SHIPPED_SAMPLES))
    for key in keys:
        assert torch.equal(back[key], written[key]), key
    assert back["manifold3d"] == _installed("manifold3d") and back["trimesh"] == _installed("trimesh")
    if _installed("trimesh") == shipped["trimesh"]:
        for key in keys:
            assert torch.equal(back[key], shipped[key]), key


def test_skinning_is_rigid_per_segment(dummy):
    gen = torch.Generator().manual_seed(4)
    posed = dummy.vertices(random_poses(gen, 2, dummy, spread=1.0))
    rest = dummy.rest_vertices
    for j in range(15):
        idx = (dummy.vertex_segments == j).nonzero()[:, 0][:20]
        d_rest = torch.cdist(rest[idx], rest[idx])
        for b in range(2):
            assert torch.allclose(torch.cdist(posed[b, idx], posed[b, idx]), d_rest, atol=1e-12)


def test_vertex_gradients_finite_at_zero_angles(dummy):
    pose = dummy.standing_pose()[None].clone().requires_grad_(True)
    dummy.vertices(pose).sum().backward()
    assert torch.isfinite(pose.grad).all()
    small = torch.zeros(1, 32, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda p: dummy.vertices(p)[:, ::97], (small,))


def _inside_by_ray_parity(vertices, faces, xy, z):
    """Independent point-in-mesh: count crossings of +z rays with the triangles (numpy), for the points of
    columns ``xy`` ``(C, 2)`` at heights ``z`` ``(Z,)``; ``(C, Z)`` booleans (one ray test per column)."""
    tri = vertices[faces]  # (F, 3, 3)
    a, b, c = tri[:, 0, :2], tri[:, 1, :2], tri[:, 2, :2]
    inside = np.zeros((len(xy), len(z)), dtype=bool)
    for i, p in enumerate(xy):
        q = p + 1e-9 * np.array([1.0, math.pi])  # off any shared edge
        d1 = (b[:, 0] - a[:, 0]) * (q[1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (q[0] - a[:, 0])
        d2 = (c[:, 0] - b[:, 0]) * (q[1] - b[:, 1]) - (c[:, 1] - b[:, 1]) * (q[0] - b[:, 0])
        d3 = (a[:, 0] - c[:, 0]) * (q[1] - c[:, 1]) - (a[:, 1] - c[:, 1]) * (q[0] - c[:, 0])
        hit = ((d1 > 0) & (d2 > 0) & (d3 > 0)) | ((d1 < 0) & (d2 < 0) & (d3 < 0))
        if not hit.any():
            continue
        t = tri[hit]
        n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        crossings = t[:, 0, 2] + (n[:, 0] * (t[:, 0, 0] - q[0]) + n[:, 1] * (t[:, 0, 1] - q[1])) / n[:, 2]
        inside[i] = (crossings[None, :] > z[:, None]).sum(1) % 2 == 1
    return inside


@pytest.mark.parametrize("which", ["standing", "posed"])
def test_volume_matches_a_lattice_count(dummy, which):
    pose = dummy.standing_pose()[None]
    if which == "posed":  # a step with bent elbows, away from self-overlap
        pose = pose.clone()
        pose[0, 22], pose[0, 28], pose[0, 18], pose[0, 12] = -0.4, 0.5, -0.8, -0.3
    v = dummy.vertices(pose)[0].numpy()
    f = dummy.faces.numpy()
    lo, hi = v.min(0), v.max(0)
    step = 0.015
    axes = [np.arange(lo[k] + step / 2, hi[k], step) for k in range(3)]
    xy = np.stack(np.meshgrid(axes[0], axes[1], indexing="ij"), -1).reshape(-1, 2)
    count = _inside_by_ray_parity(v, f, xy, axes[2]).sum()
    lattice = count * step**3
    assert abs(float(dummy.volume(pose)[0]) - lattice) / lattice < 0.02


def test_vertex_error_hand_checked(dummy):
    from torchcap.bodies.mesh.model import vertex_error

    pose = dummy.standing_pose()[None]
    moved = pose.clone()
    moved[0, 0] += 0.010  # 10 mm along x: every vertex moves 10 mm
    assert torch.allclose(vertex_error(dummy, pose, moved), torch.tensor([10.0], dtype=torch.float64), atol=1e-9)
    turned = pose.clone()
    turned[0, 3] = math.pi  # half a turn about the vertical through the root: each vertex moves 2 r
    r = (dummy.rest_vertices[:, :2] - pose[0, :2]).norm(dim=-1)
    assert torch.allclose(vertex_error(dummy, pose, turned), 2000.0 * r.mean()[None], atol=1e-9)
    assert float(vertex_error(dummy, pose, pose)[0]) == 0.0


def test_every_segment_axis_lies_inside_the_surface(dummy):
    """The solids sit on their segments: points along every axis, in the rest pose and posed, are inside the mesh."""
    pose = dummy.standing_pose()[None].clone()
    pose[0, 22], pose[0, 28], pose[0, 18], pose[0, 12] = -0.4, 0.5, -0.8, -0.3
    for p in (dummy.standing_pose()[None], pose):
        sk = dummy(p)
        t = torch.linspace(0.1, 0.9, 5, dtype=torch.float64)[:, None, None]
        pts = (sk.joints[0] + t * (sk.ends[0] - sk.joints[0])).reshape(-1, 3).numpy()
        v, f = dummy.vertices(p)[0].numpy(), dummy.faces.numpy()
        inside = np.array([_inside_by_ray_parity(v, f, q[None, :2], q[2:])[0, 0] for q in pts])
        assert inside.all(), f"{(~inside).sum()} axis points outside the surface"


def test_vectorised_kinematics_equal_the_segment_by_segment_version(dummy):
    gen = torch.Generator().manual_seed(8)
    poses = random_poses(gen, 16, dummy, spread=1.0)
    a, b = dummy(poses), dummy.forward_reference(poses)
    for x, y in ((a.joints, b.joints), (a.rotations, b.rotations), (a.ends, b.ends)):
        assert torch.allclose(x, y, rtol=0, atol=1e-13)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_written_out_kinematics_gradient_equals_autograds_bit_for_bit(dummy, dtype):
    """The forward kinematics' own backward runs autograd's operations: the same values and gradients, to the
    last bit, for any mix of outputs used (the tracker amplifies last-bit differences); and it agrees with
    autograd through the segment-by-segment version."""
    gen = torch.Generator().manual_seed(9)
    for trial in range(12):
        rows = (1, 3, 6)[trial % 3]
        poses = random_poses(gen, rows, dummy, spread=1.0)
        if trial % 4 == 0:
            poses[:, 3:] = 0.0  # every angle zero
        poses = poses.to(dtype)
        weights = [torch.randn(rows, 15, *tail, generator=gen, dtype=torch.float64).to(dtype)
                   for tail in ((3,), (3, 3), (3,))]
        uses = [(True, True, True), (True, False, False), (False, True, False), (False, False, True)][trial % 4]
        results = []
        for forward in (dummy.forward, dummy.forward_autograd, dummy.forward_reference):
            p = poses.clone().requires_grad_(True)
            sk = forward(p)
            outputs = (sk.joints, sk.rotations, sk.ends)
            loss = sum((out * w).sum() for out, w, used in zip(outputs, weights, uses) if used)
            loss.backward()
            results.append((sk.joints.detach(), sk.rotations.detach(), sk.ends.detach(), p.grad))
        for mine, autograd, reference in zip(*results):
            assert torch.equal(mine, autograd)
            assert torch.allclose(mine, reference, rtol=0, atol=1e-12 if dtype == torch.float64 else 1e-4)
            assert torch.isfinite(mine).all()


def test_written_out_gradients_refuse_a_second_derivative(dummy):
    """Their backward runs on saved values, so a second derivative through it would be wrong: it raises."""
    pose = dummy.standing_pose()[None].clone().requires_grad_(True)
    (grad,) = torch.autograd.grad((dummy(pose).joints ** 2).sum(), pose, create_graph=True)
    with pytest.raises(RuntimeError, match="once_differentiable"):
        grad.sum().backward()
