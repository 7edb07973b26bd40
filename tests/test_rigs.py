import math

import pytest
import torch

from torchcap.bodies.simple.motions import MOTIONS, motion
from torchcap.cameras.presets import PRESETS, STUDIO_BOUNDS, preset, preset_rigs, sees_box
from torchcap.errors import TorchcapError


@pytest.mark.parametrize("name", [p for p in PRESETS if p not in ("ORT", "ORT90")])
def test_fixed_presets_see_whole_area(name):
    rig = preset(name)
    assert sees_box(rig, STUDIO_BOUNDS).all()
    assert rig.sizes.tolist() == [[512, 512]] * len(rig)


@pytest.mark.parametrize("m", list(MOTIONS))
def test_ort90_follows_subject_and_sees_whole_area(m):
    poses = motion(m)
    rigs = preset_rigs("ORT90+top", poses)
    assert len(rigs) == len(poses)
    for rig, pose in zip(rigs, poses):
        assert sees_box(rig).all()
        # the four ORT90 axes pass through the subject's root (at camera height)
        target = pose[:3].clone()
        target[2] = 1.0
        for c in range(4):
            to_target = target - rig.centres[c]
            assert torch.allclose(rig.R[c, 2], to_target / to_target.norm(), atol=1e-12)


@pytest.mark.parametrize("m", list(MOTIONS))
def test_ort_is_p1_moved_with_the_subject(m):
    """The paper's ORT: P1's cameras and lenses shifted in the floor plane by the root's offset from the gait
    centre, so every axis passes through the root (at P1's aim height) and the subject stays in view."""
    from torchcap.bodies import make

    poses = motion(m)
    p1 = preset("P1")
    rigs = preset_rigs("ORT+top", poses)
    assert len(rigs) == len(poses) and [len(r) for r in rigs] == [5] * len(poses)
    for rig, pose in zip(rigs, poses):
        shift = torch.tensor([pose[0], pose[1], 0.0], dtype=torch.float64)
        assert torch.allclose(rig.centres[:4], p1.centres + shift, atol=1e-12)
        assert torch.equal(rig.K[:4], p1.K) and torch.equal(rig.R[:4], p1.R)
        target = torch.tensor([pose[0], pose[1], 1.0], dtype=torch.float64)
        for c in range(4):
            to_target = target - rig.centres[c]
            assert torch.allclose(rig.R[c, 2], to_target / to_target.norm(), atol=1e-12)
    sils = make("simple").render(poses[::7], [r[:4] for r in rigs[::7]])
    border = sils[..., 0, :] | sils[..., -1, :] | sils[..., :, 0] | sils[..., :, -1]
    assert sils.flatten(2).any(-1).all() and not border.any()  # every camera sees all of the subject


def test_two_moving_rigs_refused():
    with pytest.raises(TorchcapError, match="two moving"):
        preset_rigs("ORT+ORT90", motion("walk"))


def test_counts_heights_and_combinations():
    assert len(preset("P1+top")) == 5 and len(preset("TRI")) == 3
    for name in ("P1", "P2", "P3", "TRI"):
        assert torch.allclose(preset(name).centres[:, 2], torch.full((len(preset(name)),), 1.0, dtype=torch.float64))
    top = preset("top")
    assert torch.allclose(top.centres, torch.tensor([[0.0, 0.0, 4.0]], dtype=torch.float64))
    assert torch.allclose(top.R[0, 2], torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64))


def _axis_angles(rig):
    axes = rig.R[:, 2, :2]
    angles = []
    for i in range(len(rig)):
        for j in range(i + 1, len(rig)):
            c = float((axes[i] @ axes[j]) / (axes[i].norm() * axes[j].norm()))
            angles.append(math.degrees(math.acos(max(-1.0, min(1.0, abs(c))))))
    return angles  # angle between viewing lines, in [0, 90]


def test_p3_has_two_close_axes_and_p1_p2_do_not():
    assert min(_axis_angles(preset("P3"))) < 15
    assert min(_axis_angles(preset("P1"))) > 40
    assert min(_axis_angles(preset("P2"))) > 40


def test_unknown_preset():
    with pytest.raises(TorchcapError, match="unknown rig preset 'P9'"):
        preset("P1+P9")
