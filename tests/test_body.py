import math

import pytest
import torch

from torchcap import SimpleDummy
from torchcap.bodies.simple.model import N_PARAMS, SEGMENT_NAMES, param_index, parameter_names
from torchcap.testing import random_poses


@pytest.fixture(scope="module")
def body():
    return SimpleDummy()


def test_names_and_layout(body):
    assert SEGMENT_NAMES == ("breast", "neck", "right shoulder", "left shoulder", "right upper arm", "left upper arm",
                             "right forearm", "left forearm", "right pelvis", "left pelvis", "right thigh",
                             "left thigh", "right shank", "left shank")
    assert len(parameter_names()) == N_PARAMS == 32
    assert parameter_names()[:3] == ["root_x", "root_y", "root_z"]
    indices = [param_index(n, a) for n in SEGMENT_NAMES[1:] for a in (0, 1)]
    assert indices == list(range(6, 32))


@pytest.mark.parametrize("batch", [1, 3])
def test_forward_shapes(body, batch):
    sk = body(torch.zeros(batch, 32, dtype=torch.float64))
    assert sk.axes.shape == (batch, 14, 2, 3)
    assert sk.frames.shape == (batch, 14, 3, 3)
    eye = torch.eye(3, dtype=torch.float64)
    assert torch.allclose(sk.frames @ sk.frames.transpose(-1, -2), eye.expand_as(sk.frames), atol=1e-12)


def test_standing_geometry(body):
    sk = body(body.standing_pose()[None])
    lengths = (sk.ends - sk.starts).norm(dim=-1)[0]
    assert torch.allclose(lengths, body.lengths)
    # segment axis is the frame's third column
    axis = (sk.ends - sk.starts) / lengths[None, :, None]
    assert torch.allclose(axis, sk.frames[..., 2], atol=1e-12)
    # upright, about 1.50 m without the head, feet 2 mm above the floor
    top = sk.ends[0, SEGMENT_NAMES.index("neck"), 2]
    assert 1.45 < float(top) < 1.55
    shank = sk.ends[0, SEGMENT_NAMES.index("left shank")]
    assert abs(float(shank[2]) - 0.002) < 1e-9
    # left is +y at heading 0, and children start where their parents end
    assert sk.ends[0, SEGMENT_NAMES.index("left shoulder"), 1] > 0
    assert torch.allclose(sk.starts[0, SEGMENT_NAMES.index("left forearm")],
                          sk.ends[0, SEGMENT_NAMES.index("left upper arm")])


def test_heading_turns_body(body):
    pose = body.standing_pose(heading=math.pi / 2)[None]
    sk = body(pose)
    # facing +y: left side is now -x
    assert sk.ends[0, SEGMENT_NAMES.index("left shoulder"), 0] < -0.1


def test_translation_moves_everything(body):
    gen = torch.Generator().manual_seed(0)
    poses = random_poses(gen, 4, body)
    moved = poses.clone()
    moved[:, :3] += torch.tensor([0.1, -0.2, 0.3], dtype=torch.float64)
    a, b = body(poses), body(moved)
    assert torch.allclose(b.starts - a.starts, torch.tensor([0.1, -0.2, 0.3], dtype=torch.float64).expand_as(a.starts))


def test_gradients_finite_at_zero_pose(body):
    poses = torch.zeros(2, 32, dtype=torch.float64, requires_grad=True)
    sk = body(poses)
    (sk.starts.sum() + sk.ends.pow(2).sum() + sk.frames.sum()).backward()
    assert torch.isfinite(poses.grad).all()


def test_gradcheck_forward(body):
    gen = torch.Generator().manual_seed(1)
    poses = random_poses(gen, 2, body).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda p: body(p).ends, (poses,))


def test_limits_clamp_and_penalty(body):
    gen = torch.Generator().manual_seed(2)
    wild = 10 * torch.randn(16, 32, generator=gen, dtype=torch.float64)
    clamped = body.clamp(wild)
    assert body.within_limits(clamped).all()
    assert not body.within_limits(wild).all()
    assert torch.all(body.limit_penalty(clamped) == 0)
    pen = body.limit_penalty(wild)
    assert torch.all(pen > 0)
    # penalty is the squared excess
    p = body.standing_pose()[None].clone()
    knee = param_index("right shank", 0)
    p[0, knee] = -0.3  # knees do not bend forwards
    assert torch.isclose(body.limit_penalty(p), torch.tensor([0.09], dtype=torch.float64)).all()
    p.requires_grad_(True)
    body.limit_penalty(p).sum().backward()
    assert torch.isfinite(p.grad).all() and p.grad[0, knee] < 0


def reference_forward(body, poses):
    """The obvious loop: one segment at a time, rotations from axis_rotation."""
    from torchcap.bodies.simple.model import SEGMENTS
    from torchcap.rotations import axis_rotation

    rot = [axis_rotation("z", poses[:, 3]) @ axis_rotation("y", poses[:, 4]) @ axis_rotation("x", poses[:, 5])]
    starts, ends = [poses[:, :3]], [poses[:, :3] + body.lengths[0] * (rot[0] @ body.rest_directions[0])]
    for j in range(1, 14):
        seg = SEGMENTS[j]
        k = 6 + 2 * (j - 1)
        r = rot[seg.parent] @ axis_rotation(seg.axes[0], poses[:, k]) @ axis_rotation(seg.axes[1], poses[:, k + 1])
        start = ends[seg.parent] if seg.hangs_at == "end" else starts[seg.parent]
        rot.append(r)
        starts.append(start)
        ends.append(start + body.lengths[j] * (r @ body.rest_directions[j]))
    return torch.stack(starts, 1), torch.stack(ends, 1), torch.stack(rot, 1) @ body.solid_offsets


def test_forward_matches_reference_loop(body):
    gen = torch.Generator().manual_seed(11)
    for spread in (0.3, 1.0, 3.0):
        poses = random_poses(gen, 20, body, spread=spread)
        poses[:, 3:] += spread * torch.randn(20, 29, generator=gen, dtype=torch.float64)
        sk = body(poses)
        s, e, f = reference_forward(body, poses)
        assert torch.allclose(sk.starts, s, atol=1e-12) and torch.allclose(sk.ends, e, atol=1e-12)
        assert torch.allclose(sk.frames, f, atol=1e-12)
