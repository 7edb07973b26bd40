"""The paper's error measures on hand-checked cases and against quadrature."""

import math

import pytest
import torch

from torchcap import SimpleDummy
from torchcap.bodies.simple.model import SEGMENT_NAMES, param_index
from torchcap.bodies.simple.motions import motion
from torchcap.metrics import mean_axis_distance, part_errors, posture_error, summary
from torchcap.testing import random_poses


def quadrature(s1, e1, s2, e2, n=200001):
    t = torch.linspace(0, 1, n, dtype=torch.float64)
    d = ((s1 - s2)[..., None, :] + t[:, None] * ((e1 - s1) - (e2 - s2))[..., None, :]).norm(dim=-1)
    return torch.trapezoid(d, t, dim=-1)


def test_closed_form_matches_quadrature():
    gen = torch.Generator().manual_seed(0)
    s1, e1, s2, e2 = (torch.randn(200, 3, generator=gen, dtype=torch.float64) for _ in range(4))
    # include exact zero crossings (axes that cross) and parallel moves
    s2[:20] = s1[:20] + (e1[:20] - s1[:20]) * 0.3 - (e2[:20] - s2[:20]) * 0.3
    e2[20:40] = s2[20:40] + (e1[20:40] - s1[20:40])
    closed = mean_axis_distance(s1, e1, s2, e2)
    ref = quadrature(s1, e1, s2, e2)
    assert torch.allclose(closed, ref, rtol=1e-6, atol=1e-9)


def test_translation_of_10mm_is_exactly_10mm():
    body = SimpleDummy()
    gen = torch.Generator().manual_seed(1)
    poses = random_poses(gen, 5, body)
    moved = poses.clone()
    moved[:, 0] += 0.006
    moved[:, 1] -= 0.008
    err = posture_error(body, poses, moved)
    assert torch.allclose(err, torch.full((5,), 10.0, dtype=torch.float64), atol=1e-9)
    assert torch.allclose(part_errors(body, poses, moved), torch.full((5, 14), 10.0, dtype=torch.float64), atol=1e-9)


@pytest.mark.parametrize("theta", [0.1, 0.5, 1.2])
def test_single_rotated_limb(theta):
    body = SimpleDummy()
    pose = body.standing_pose()[None]
    bent = pose.clone()
    bent[0, param_index("right forearm", 0)] -= theta  # the forearm (a leaf) rotates about the elbow
    parts = part_errors(body, pose, bent)[0]
    j = SEGMENT_NAMES.index("right forearm")
    length = float(body.lengths[j])
    # the end moves 2 L sin(theta/2) and the error grows linearly along the axis: mean L sin(theta/2)
    assert parts[j] == pytest.approx(1000 * length * math.sin(theta / 2), rel=1e-12)
    others = torch.cat([parts[:j], parts[j + 1:]])
    assert torch.all(others.abs() < 1e-9)
    expected = 1000 * length * length * math.sin(theta / 2) / float(body.lengths.sum())
    assert float(posture_error(body, pose, bent)[0]) == pytest.approx(expected, rel=1e-12)


def test_identical_postures_have_zero_error():
    body = SimpleDummy()
    poses = motion("walk", body)
    assert torch.all(posture_error(body, poses, poses) == 0)


def test_summary_statistics():
    s = summary(torch.tensor([1.0, 2.0, 3.0, 4.0], dtype=torch.float64))
    assert s == {"mean": 2.5, "std": pytest.approx(math.sqrt(1.25)), "variance": pytest.approx(1.25), "min": 1.0,
                 "max": 4.0}


def test_public_api_path():
    import torchcap

    body = torchcap.SimpleDummy()
    pose = body.standing_pose()[None]
    moved = pose.clone()
    moved[0, 2] += 0.01
    assert float(torchcap.metrics.posture_error(body, pose, moved)[0]) == pytest.approx(10.0, abs=1e-9)
