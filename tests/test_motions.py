import math

import pytest
import torch

from torchcap import SimpleDummy
from torchcap.bodies.simple.distances import segment_sdf
from torchcap.bodies.simple.motions import MOTIONS, motion

FRAMES = {"walk": 42, "run": 32, "gymnastics": 40, "circular-walk": 80}


@pytest.fixture(scope="module")
def body():
    return SimpleDummy()


@pytest.mark.parametrize("name", list(MOTIONS))
def test_shape_limits_area_floor(body, name):
    poses = motion(name, body)
    assert poses.shape == (FRAMES[name], 32)
    assert body.within_limits(poses).all()
    sk = body(poses)
    pts = torch.cat([sk.starts, sk.ends], 1)
    assert pts[..., :2].abs().max() < 2.0  # inside the active area
    feet = sk.ends[:, [12, 13], 2]
    assert feet.min() > 0  # above the floor ...
    assert feet.amin(-1).max() < 0.12  # ... and always on or near it


def test_walk_two_steps_of_about_one_metre(body):
    poses = motion("walk", body)
    travel = float((poses[-1, :2] - poses[0, :2]).norm()) * 42 / 41
    assert 1.8 < travel < 2.2
    sk = body(poses)
    # the feet swap places twice: each foot leads once
    lead = sk.ends[:, 12, 0] - sk.ends[:, 13, 0]
    assert (lead > 0.3).any() and (lead < -0.3).any()


def _gap(body, poses, a, b):
    """Smallest surface gap (m) between segments a and b over the frames, sampled along b's axis."""
    sk = body(poses)
    t = torch.linspace(0, 1, 30, dtype=torch.float64)
    pts = sk.starts[:, b, None] + t[None, :, None] * (sk.ends - sk.starts)[:, b, None]
    d = segment_sdf(body, sk, pts)[..., a] - float(body.radii[b])
    return d.amin(-1)


@pytest.mark.parametrize("name", ["walk", "run", "circular-walk"])
def test_hard_cases_occur(body, name):
    poses = motion(name, body)
    arm_gap = _gap(body, poses, 0, 4)  # right upper arm to the trunk
    assert (arm_gap < 0.03).any()  # arms close to the trunk
    leg_gap = _gap(body, poses, 10, 11)  # thighs
    assert (leg_gap < 0.05).any()  # legs close together


def test_gymnastics_bends_and_ends_together(body):
    poses = motion("gymnastics", body)
    assert poses[:, 4].max() > 0.9  # bends down
    assert poses[:, 6 + 2 * 3 + 1].min() < -2.0  # right arm raised sideways
    last = poses[-1:]
    assert _gap(body, last, 0, 4).item() < 0.02 and _gap(body, last, 0, 5).item() < 0.02
    assert _gap(body, last, 10, 11).item() < 0.02


def test_circular_path(body):
    poses = motion("circular-walk", body)
    r = poses[:, :2].norm(dim=-1)
    assert torch.allclose(r, torch.ones_like(r), atol=1e-9)
    heading = poses[:, 3]
    assert float(heading[-1] - heading[0]) > 1.9 * math.pi
