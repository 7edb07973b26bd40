"""A third body and a fourth objective, defined entirely here: each is one class plus one registry line.

The toy body is a two-segment arm of ellipsoids (a trunk and a limb hinged at its top); the toy objective
is the paper's hull term with absolute instead of squared distances. Both run through render, carve,
fit, a two-frame sweep and its report without touching a file of the package.
"""

import math
from dataclasses import dataclass

import pytest
import torch

from torchcap import bodies
from torchcap.bodies.base import Body, Closest, HullDistance, detached, render_by_rig
from torchcap.bodies.frames import to_local_padded, to_local_rows
from torchcap.cameras import RigBatch, pixel_rays
from torchcap.cameras.presets import preset_rigs
from torchcap.carving.carve import carve
from torchcap.carving.grid import VoxelGrid
from torchcap.errors import TorchcapError
from torchcap.fitting import FitConfig, FrameLoss, Objective, capture, make_targets, objectives

LENGTHS = (0.8, 0.6)  # trunk, limb (m)
RADII = (0.16, 0.09)


@dataclass
class ArmSkeleton:
    starts: torch.Tensor  # (B, 2, 3)
    ends: torch.Tensor  # (B, 2, 3)
    frames: torch.Tensor  # (B, 2, 3, 3): columns local x, y and the axis


def _rot_z(a):
    c, s, z, o = torch.cos(a), torch.sin(a), torch.zeros_like(a), torch.ones_like(a)
    return torch.stack([torch.stack([c, -s, z], -1), torch.stack([s, c, z], -1), torch.stack([z, z, o], -1)], -2)


def _rot_y(a):
    c, s, z, o = torch.cos(a), torch.sin(a), torch.zeros_like(a), torch.ones_like(a)
    return torch.stack([torch.stack([c, z, s], -1), torch.stack([z, o, z], -1), torch.stack([-s, z, c], -1)], -2)


class ArmHullDistance(HullDistance):
    """Each centre assigned to the ellipsoid of smallest (approximate) signed distance, at every call."""

    def __init__(self, body, points, rows, homog, slots):
        self.body, self.points, self.rows, self.homog, self.slots = body, points, rows, homog, slots

    def closest(self, skeleton, exact=False):
        with torch.no_grad():
            j = self.body.sdf_local(to_local_padded(self.homog, self.slots, detached(skeleton))).argmin(-1)
        local = to_local_rows(self.points, self.rows, skeleton, j)  # (P, 3), with gradients
        s = self.body.sdf_local(local[:, None])[torch.arange(len(j)), j]
        return Closest(s * s, j, signed=s)


class Arm(Body):
    """Two ellipsoids about their axes: the trunk stands on the root; the limb hangs on at the trunk's top end,
    bent about the trunk's y axis. Parameters: root x, y, z, heading, bend."""

    name = "toy-arm"
    segment_names = ("trunk", "limb")

    def __init__(self):
        self.lower_limits = torch.tensor([-3.0, -3.0, 0.0, -8 * math.pi, -0.2], dtype=torch.float64)
        self.upper_limits = torch.tensor([3.0, 3.0, 2.0, 8 * math.pi, 2.5], dtype=torch.float64)
        self.lengths = torch.tensor(LENGTHS, dtype=torch.float64)
        self.semi = torch.tensor([[r, r, 0.5 * length] for r, length in zip(RADII, LENGTHS)], dtype=torch.float64)

    def parameter_names(self):
        return ["root_x", "root_y", "root_z", "heading", "bend"]

    def standing_pose(self, position_xy=(0.0, 0.0), heading=0.0):
        return torch.tensor([position_xy[0], position_xy[1], 0.05, heading, 0.0], dtype=torch.float64)

    def forward(self, poses):
        r0 = _rot_z(poses[:, 3])
        r1 = r0 @ _rot_y(poses[:, 4])
        frames = torch.stack([r0, r1], 1)  # (B, 2, 3, 3)
        lengths = self.lengths.to(poses.dtype)
        start0 = poses[:, :3]
        end0 = start0 + lengths[0] * r0[..., 2]
        end1 = end0 + lengths[1] * r1[..., 2]
        return ArmSkeleton(torch.stack([start0, end0], 1), torch.stack([end0, end1], 1), frames)

    def sdf_local(self, local):
        """``(P, J, 3)`` local coordinates to ``(P, J)`` signed distances (the scaled-radius bound)."""
        semi = self.semi.to(local.dtype)
        centred = local - torch.stack([torch.zeros_like(semi[:, 0])] * 2 + [semi[:, 2]], -1)
        return (torch.linalg.vector_norm(centred / semi, dim=-1) - 1) * semi.amin(-1)

    def render(self, poses, rigs):
        sk = self(poses.to(torch.float64))

        def draw(part, rig):
            w_max, h_max = (int(v) for v in rig.sizes.max(0).values)
            out = torch.zeros(len(part), len(rig), h_max, w_max, dtype=torch.bool)
            for c in range(len(rig)):
                origin, dirs = pixel_rays(rig, c)  # (3,), (H, W, 3)
                h, w = dirs.shape[:2]
                for j in range(2):
                    frame, start = sk.frames[part, j], sk.starts[part, j]  # (K, 3, 3), (K, 3)
                    centre = torch.tensor([0.0, 0.0, float(self.semi[j, 2])], dtype=torch.float64)
                    o = (torch.einsum("kij,ki->kj", frame, origin - start) - centre) / self.semi[j]  # (K, 3)
                    d = torch.einsum("kij,hwi->khwj", frame, dirs) / self.semi[j]  # (K, H, W, 3)
                    a, b = (d * d).sum(-1), 2 * (d * o[:, None, None]).sum(-1)
                    cc = (o * o).sum(-1)[:, None, None] - 1
                    disc = b * b - 4 * a * cc
                    far = (-b + torch.sqrt(disc.clamp_min(0))) / (2 * a)
                    out[:, c, :h, :w] |= (disc >= 0) & (far > 0)
            return out

        return render_by_rig(poses, rigs, 8, draw)

    def true_volume(self, poses):
        one = sum(4 / 3 * math.pi * float(s.prod()) for s in self.semi)  # the two touch at the joint only
        return torch.full((poses.shape[0],), one, dtype=torch.float64)

    def motion_names(self):
        return ("swing",)

    def motion(self, name):
        if name != "swing":
            raise TorchcapError(f"unknown motion {name!r}; choose from swing")
        t = torch.linspace(0, 1, 6, dtype=torch.float64)
        return torch.stack([0.3 * t, 0.1 * t, torch.full_like(t, 0.05), 0.4 * t, 0.4 + 0.8 * t], -1)

    def hull_distance(self, points, rows, homog, slots):
        return ArmHullDistance(self, points, rows, homog, slots)

    def surface_samples(self, per_segment):
        k = torch.arange(per_segment, dtype=torch.float64) + 0.5
        z = 1 - 2 * k / per_segment
        phi = math.pi * (3 - math.sqrt(5)) * k
        unit = torch.stack([torch.sqrt(1 - z * z) * torch.cos(phi), torch.sqrt(1 - z * z) * torch.sin(phi), z], -1)
        return torch.stack([unit * s + torch.tensor([0.0, 0.0, float(s[2])], dtype=torch.float64) for s in self.semi])

    @property
    def axis_radii(self):
        return torch.tensor(RADII, dtype=torch.float64)

    def errors(self, true_poses, fitted_poses):
        return {"posture_error_mm": self.posture_error(true_poses, fitted_poses)}


class AbsoluteLoss(FrameLoss):
    """The paper's hull term with absolute distances: each centre pays its distance, not its square."""

    def _loss(self, skeleton, closest):
        distance = torch.sqrt(closest.sq_distance + 1e-12)
        return self._row_sum(self.weights[closest.segment] * distance) / self.count


class Absolute(Objective):
    name, loss = "toy-absolute", AbsoluteLoss
    defaults = {"lr": 0.01, "lr_decay": 1.0}


@pytest.fixture
def arm():
    bodies.register(Arm.name, Arm)
    yield bodies.make(Arm.name)
    bodies.unregister(Arm.name)


@pytest.fixture
def absolute():
    objectives.register(Absolute())
    yield objectives.get(Absolute.name)
    objectives.unregister(Absolute.name)


def test_the_toy_body_renders_carves_and_fits(arm):
    """Render, carve and track the toy arm: the hull holds it, and the fit finds its bend."""
    poses = arm.motion("swing")
    rigs = preset_rigs("P1+top", poses)
    masks = arm.render(poses, rigs)
    assert masks.shape[:2] == (6, 5) and masks.any((2, 3)).all()
    grid = VoxelGrid.from_bounds(voxel_size=0.05)
    hulls = carve(masks, RigBatch.stack(rigs), [grid])
    ratio = torch.tensor([h.volume_m3 for h in hulls]) / arm.true_volume(poses)
    assert ((ratio > 1.0) & (ratio < 2.0)).all()  # the hull holds the body, with the usual excess
    frames = (make_targets([h]) for h in hulls)
    result = capture(arm, frames, float(poses[0, 3]), FitConfig())
    error = arm.posture_error(poses, result.poses[:, 0])
    # the bend is ambiguous while small; once it is clear the fit follows it
    assert torch.isfinite(result.objective_D).all() and float(error.mean()) < 30.0 and float(error[-3:].max()) < 15.0
    assert float((result.poses[-3:, 0, 4] - poses[-3:, 4]).abs().max()) < 0.1  # the bend, in radians


def test_an_unknown_body_is_an_error_naming_the_known_ones(arm):
    with pytest.raises(TorchcapError, match="simple, mesh, toy-arm"):
        bodies.make("nope")
    with pytest.raises(TorchcapError, match="not a torchcap body"):
        bodies.check(object())
    with pytest.raises(TorchcapError, match="already registered"):
        bodies.register("simple", Arm)


def _sweep(tmp_path, text):
    from torchcap.report import write_report
    from torchcap.sweep import load_config, run

    config = tmp_path / "sweep.toml"
    config.write_text(text)
    table = run(load_config(config), tmp_path / "out")
    return table, write_report(tmp_path / "out").read_text()


def test_a_two_frame_sweep_of_the_toy_body_with_its_report(arm, tmp_path):
    table, report = _sweep(tmp_path, f'body = "{Arm.name}"\nmotions = ["swing"]\nrigs = ["P1+top"]\n'
                                     'voxel_mm = [50]\nframes = "0:2"\n[fit]\nobjective = ["paper", "improved"]\n')
    assert len(table) == 4 and set(table["objective"]) == {"paper", "improved"}
    assert table["posture_error_mm"].notna().all() and (table["iterations"] > 0).all()
    assert (table[table["objective"] == "improved"]["posture_error_mm"] < 10).all()  # the silhouettes settle the bend
    parts = (tmp_path / "out" / "parts.csv").read_text().splitlines()[0].split(",")
    poses = (tmp_path / "out" / "poses.csv").read_text().splitlines()[0].split(",")
    assert parts[-2:] == ["trunk", "limb"] and poses[-5:] == arm.parameter_names()
    assert "## swing" in report and "objective `improved`" in report
    assert "views.html" not in report and not (tmp_path / "out" / "views.html").exists()  # no mesh: no 3D page


def test_a_sweep_with_the_toy_objective(absolute, tmp_path):
    """The simple dummy fitted with the toy objective: its rows, its own defaults, and the paper's D beside."""
    assert FitConfig(objective=absolute.name).resolved("simple").lr == 0.01
    table, report = _sweep(tmp_path, 'motions = ["walk"]\nrigs = ["P1+top"]\nvoxel_mm = [100]\nframes = "0:2"\n'
                                     f'[fit]\nobjective = ["{absolute.name}"]\n')
    assert len(table) == 2 and set(table["objective"]) == {absolute.name}
    assert torch.isfinite(torch.tensor(table["objective_D"].to_numpy())).all()
    assert (table["posture_error_mm"] < 80).all()
    assert f"objective `{absolute.name}`" in report
