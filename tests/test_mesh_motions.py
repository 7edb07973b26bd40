"""Mesh-dummy motions: lengths, joint limits, feet on the floor, the paths the paper describes."""

import pytest
import torch

from torchcap.bodies.mesh.model import MeshDummy
from torchcap.bodies.mesh.motions import FLOOR_CLEARANCE, MOTIONS, motion

LENGTHS = {"walk": 42, "circular-walk": 80, "run": 42, "gymnastics": 40}


@pytest.fixture(scope="module")
def dummy():
    return MeshDummy()


@pytest.mark.parametrize("name", list(MOTIONS))
def test_motion_within_limits_and_on_the_floor(dummy, name):
    poses = motion(name, dummy)
    assert poses.shape == (LENGTHS[name], 32)
    assert torch.equal(dummy.clamp(poses), poses), "a posture leaves the joint limits"
    z = dummy.vertices(poses)[..., 2]
    lowest = z.amin(-1)
    assert (lowest >= FLOOR_CLEARANCE - 1e-9).all()
    if name != "run":  # the run has flight phases
        assert torch.allclose(lowest, torch.full_like(lowest, FLOOR_CLEARANCE), atol=1e-9)
    v = dummy.vertices(poses)
    assert (v[..., 0].abs() < 2).all() and (v[..., 1].abs() < 2).all() and (z < 2.2).all()  # inside the active volume


def test_paths(dummy):
    walk = motion("walk", dummy)
    step = (walk[-1, :2] - walk[0, :2]).norm() * 42 / 41  # the cycle ends where frame 42 would start
    assert abs(float(step) - 2.0) < 1e-9  # two steps of 1 m
    circle = motion("circular-walk", dummy)[:, :2]
    assert torch.allclose(circle.norm(dim=-1), torch.full((80,), 1.0, dtype=torch.float64))  # 2 m across
    gym = motion("gymnastics", dummy)
    sk = dummy(gym)
    feet = sk.joints[:, [13, 14], :2].mean(1)
    assert torch.allclose(feet, torch.zeros_like(feet), atol=1e-9)  # feet stay planted
    assert float(gym[:, 6].max()) > 1.0  # it bends down
