"""Motions from files (torchcap.motions): BVH and ASF/AMC readers, retargeting to both dummies, round trips,
malformed files, and file motions in sweeps and commands. Every clip is made here."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from torchcap import bodies, motions
from torchcap.errors import TorchcapError
from torchcap.motions.asf import amc_clip, skeleton_for
from torchcap.motions.bvh import read_bvh, write_bvh
from torchcap.motions.retarget import retarget


@pytest.fixture(scope="module")
def simple():
    return bodies.make("simple")


@pytest.fixture(scope="module")
def mesh():
    return bodies.make("mesh")


def _directions(body, poses, segments):
    sk = body(poses)
    idx = [body.segment_names.index(s) for s in segments]
    d = sk.ends[:, idx] - sk.starts[:, idx]
    return d / d.norm(dim=-1, keepdim=True)


def _angle_deg(a, b):
    return torch.rad2deg(torch.arccos((a * b).sum(-1).clamp(-1, 1)))


LIMBS = ["right upper arm", "left upper arm", "right forearm", "left forearm", "right thigh", "left thigh",
         "right shank", "left shank"]


# --- our own BVH: exact round trips ------------------------------------------------------------------------------


@pytest.mark.parametrize("body_name, motion", [("simple", "walk"), ("simple", "gymnastics"), ("mesh", "walk"),
                                               ("mesh", "circular-walk")])
def test_bvh_round_trip_is_exact(tmp_path, body_name, motion):
    body = bodies.make(body_name)
    truth = body.motion(motion)
    path = tmp_path / "m.bvh"
    write_bvh(body, truth, 25.0, path)
    back = motions.poses(body, motions.parse({"file": str(path), "place": "keep", "fps": 25}))
    assert back.shape == truth.shape
    assert (back - truth).abs().max() < 1e-6  # radians and metres


def test_bvh_is_y_up_with_the_body_standing(tmp_path, simple):
    path = tmp_path / "m.bvh"
    write_bvh(simple, simple.standing_pose()[None], 25.0, path)
    clip = read_bvh(path)
    pos = clip.positions()[0]
    neck = clip.skeleton.index("neck_end")
    foot = clip.skeleton.index("right_shank_end")
    assert pos[neck, 1] - pos[foot, 1] > 1.4  # BVH's Y is our z: the head is up
    assert abs(pos[neck, 0] - pos[foot, 0]) < 0.25


def test_simple_clip_retargets_to_the_mesh_dummy_with_its_directions(tmp_path, simple, mesh):
    truth = simple.motion("walk")
    path = tmp_path / "walk.bvh"
    write_bvh(simple, truth, 25.0, path)
    spec = motions.parse({"file": str(path), "place": "keep"})
    result = motions.load(mesh, spec)
    assert result.scheme == "torchcap-simple" and not result.exact
    angle = _angle_deg(_directions(simple, truth, LIMBS), _directions(mesh, result.poses, LIMBS))
    assert float(angle.max()) < 1.0, angle.max(0).values
    # the hip centre follows the source's, scaled by the legs' ratio
    scale = float(sum(mesh.lengths[[9, 11]]) / sum(simple.lengths[[10, 12]]))
    hips_src = simple(truth).starts[:, [10, 11]].mean(1)
    hips_ours = mesh(result.poses).starts[:, [9, 10]].mean(1)
    assert torch.allclose(hips_ours, hips_src * scale, atol=1e-9)


# --- a BVH from another tool (bvhio's writer, Mixamo names, y up, centimetres) ---------------------------------


def _mixamo_clip(path: Path, frames: int = 12):
    """A Mixamo-named skeleton written by bvhio: T frames of a walk-like swing, y up, in centimetres."""
    bvhio = pytest.importorskip("bvhio")
    glm = pytest.importorskip("glm")

    def joint(name, offset, children=(), channels=("Zrotation", "Xrotation", "Yrotation")):
        j = bvhio.BvhJoint(f"mixamorig:{name}", glm.vec3(*offset))
        j.Channels = list(channels)
        j.Children = list(children)
        j.EndSite = glm.vec3(0, -8, 12) if "Foot" in name else glm.vec3(0, 10, 0)
        return j

    legs = [joint(f"{s}UpLeg", (x * 9, -6, 0), [joint(f"{s}Leg", (0, -44, 0), [joint(f"{s}Foot", (0, -42, 0))])])
            for s, x in (("Left", 1), ("Right", -1))]
    def arm(s, x):
        hand = joint(f"{s}Hand", (x * 26, 0, 0))
        return joint(f"{s}Shoulder", (x * 4, 10, 0), [joint(f"{s}Arm", (x * 14, 0, 0),
                                                            [joint(f"{s}ForeArm", (x * 28, 0, 0), [hand])])])

    arms = [arm("Left", 1), arm("Right", -1)]
    neck = joint("Neck", (0, 14, 0), [joint("Head", (0, 10, 0))])
    spine = joint("Spine", (0, 8, 0), [joint("Spine1", (0, 22, 0), [neck] + arms)])
    hips = joint("Hips", (0, 0, 0), [spine] + legs,
                 ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"))
    layout = [j for j, _, _ in hips.layout()]
    rng = np.random.default_rng(3)
    for f in range(frames):
        phase = 2 * math.pi * f / frames
        for j in layout:
            name = j.Name.split(":")[1]
            angles = {"LeftUpLeg": (25 * math.sin(phase), 0, 0), "RightUpLeg": (-25 * math.sin(phase), 0, 0),
                      "LeftLeg": (30 + 20 * math.cos(phase), 0, 0), "RightLeg": (30 - 20 * math.cos(phase), 0, 0),
                      "LeftArm": (0, 0, -70), "RightArm": (0, 0, 70), "LeftForeArm": (0, -40, 0),
                      "RightForeArm": (0, 40, 0)}.get(name, tuple(rng.normal(0, 3, 3)))
            # legs swing about x; rotations built from Euler angles (degrees) in the joint's channel order
            q = glm.quat(glm.radians(glm.vec3(*angles)))
            position = glm.vec3(0, 95, 40 * f) if j is hips else j.Offset
            j.Keyframes.append(bvhio.Pose(position, q))
    bvhio.writeBvh(str(path), bvhio.BvhContainer(hips, frames, 1 / 30), percision=9)
    return bvhio.readAsHierarchy(str(path))


def test_bvh_reader_matches_bvhio_forward_kinematics(tmp_path):
    hierarchy = _mixamo_clip(tmp_path / "mixamo.bvh")
    clip = read_bvh(tmp_path / "mixamo.bvh")
    positions = clip.positions()
    for frame in (0, 5, 11):
        hierarchy.loadPose(frame)
        for joint, _, _ in hierarchy.layout():
            k = clip.skeleton.index(joint.Name)
            assert np.allclose(np.array(joint.PositionWorld), positions[frame, k], atol=1e-3)  # bvhio is float32


@pytest.mark.parametrize("body_name", ["simple", "mesh"])
def test_foreign_bvh_segment_directions(tmp_path, body_name):
    """A bvhio-written Mixamo clip: every limb of the dummy points where the source's bone points (world space,
    the source turned from y up to z up)."""
    hierarchy = _mixamo_clip(tmp_path / "mixamo.bvh")
    body = bodies.make(body_name)
    result = motions.load(body, motions.parse({"file": str(tmp_path / "mixamo.bvh"), "place": "keep", "fps": 30}))
    assert result.scheme == "bvh"
    pairs = {"right thigh": ("RightUpLeg", "RightLeg"), "left thigh": ("LeftUpLeg", "LeftLeg"),
             "right shank": ("RightLeg", "RightFoot"), "left shank": ("LeftLeg", "LeftFoot"),
             "right upper arm": ("RightArm", "RightForeArm"), "left upper arm": ("LeftArm", "LeftForeArm"),
             "right forearm": ("RightForeArm", "RightHand"), "left forearm": ("LeftForeArm", "LeftHand")}
    ours = _directions(body, result.poses, list(pairs))
    for frame in range(result.poses.shape[0]):
        hierarchy.loadPose(frame)
        world = {j.Name.split(":")[1]: np.array(j.PositionWorld) for j, _, _ in hierarchy.layout()}
        for k, (start, end) in enumerate(pairs.values()):
            d = world[end] - world[start]
            d = torch.tensor([d[2], d[0], d[1]]) / np.linalg.norm(d)  # y up (z forward) to our z up (x forward)
            assert float(_angle_deg(d, ours[frame, k])) < 1.5, (frame, list(pairs)[k])


@pytest.mark.parametrize("up", ["z", "-y", "x"])
def test_units_and_up_axis_do_not_change_the_postures(tmp_path, simple, up):
    """Our BVH (y up, metres) read by the general path, and the same clip in centimetres with another axis up (the
    world turned, every rotation with it): the same postures."""
    write_bvh(simple, simple.motion("walk")[:10], 25.0, tmp_path / "m.bvh")
    clip = read_bvh(tmp_path / "m.bvh")
    general = clip.__class__(clip.skeleton, clip.rotations, clip.root, clip.fps, "a", "bvh")  # not read exactly
    turn = {"z": [[0.0, 0, 1], [1, 0, 0], [0, 1, 0]],  # BVH's y up to z up, a cyclic turn of the axes
            "-y": [[1.0, 0, 0], [0, -1, 0], [0, 0, -1]],  # upside down
            "x": [[0.0, 1, 0], [1, 0, 0], [0, 0, -1]]}[up]  # y up to x up
    other = _rewritten(clip, scale=100.0, rotate=np.array(turn))
    a, b = retarget(simple, general), retarget(simple, other)
    assert torch.allclose(a.poses[:, 4:], b.poses[:, 4:], atol=1e-7)  # every angle but the heading
    turned = float(a.poses[0, 3] - b.poses[0, 3])  # which way is forward is the up axis's choice
    assert torch.allclose(a.poses[:, 3] - b.poses[:, 3], torch.full((10,), turned, dtype=torch.float64), atol=1e-9)
    c, s = math.cos(turned), math.sin(turned)
    path = b.poses[:, :2] - b.poses[:1, :2]
    assert torch.allclose(a.poses[:, :2] - a.poses[:1, :2], path @ torch.tensor([[c, s], [-s, c]], dtype=torch.float64),
                          atol=1e-7)  # the path turned with the heading
    assert torch.allclose(a.poses[:, 2], b.poses[:, 2], atol=1e-7)


def _rewritten(clip, scale: float, rotate: np.ndarray):
    """The clip with lengths scaled and the world turned by ``rotate`` (every rotation conjugated)."""
    from torchcap.motions.source import SourceClip, SourceSkeleton

    sk = clip.skeleton
    skeleton = SourceSkeleton(sk.names, sk.parents, sk.offsets @ rotate.T * scale, sk.lines)
    rotations = rotate @ clip.rotations @ rotate.T
    return SourceClip(skeleton, rotations, clip.root @ rotate.T * scale, clip.fps, "b", "bvh")


# --- ASF/AMC --------------------------------------------------------------------------------------------------

ASF = """# a small CMU-style skeleton (y up, units of 1/0.45 inch)
:version 1.10
:name VICON
:units
  mass 1.0
  length 0.45
  angle deg
:documentation
  hand-written for the tests
:root
   order TX TY TZ RX RY RZ
   axis XYZ
   position 0 0 0
   orientation 0 0 0
:bonedata
{bones}
:hierarchy
  begin
    root lhipjoint rhipjoint lowerback
    lhipjoint lfemur
    lfemur ltibia
    ltibia lfoot
    rhipjoint rfemur
    rfemur rtibia
    rtibia rfoot
    lowerback thorax
    thorax lowerneck lclavicle rclavicle
    lowerneck head
    lclavicle lhumerus
    lhumerus lradius
    lradius lwrist
    rclavicle rhumerus
    rhumerus rradius
    rradius rwrist
  end
"""
_BONES = [  # name, direction, length, axis (deg), dof
    ("lhipjoint", (1, -0.6, 0), 2.5, (0, 0, 0), ""), ("lfemur", (0, -1, 0), 7.0, (0, 0, 0), "rx ry rz"),
    ("ltibia", (0, -1, 0), 7.0, (0, 0, 0), "rx"), ("lfoot", (0, 0, 1), 2.0, (0, 0, 0), "rx rz"),
    ("rhipjoint", (-1, -0.6, 0), 2.5, (0, 0, 0), ""), ("rfemur", (0, -1, 0), 7.0, (0, 0, -20), "rx ry rz"),
    ("rtibia", (0, -1, 0), 7.0, (0, 0, -20), "rx"), ("rfoot", (0, 0, 1), 2.0, (0, 0, 0), "rx rz"),
    ("lowerback", (0, 1, 0), 4.0, (0, 0, 0), "rx ry rz"), ("thorax", (0, 1, 0), 6.0, (0, 0, 0), "rx ry rz"),
    ("lowerneck", (0, 1, 0), 2.0, (0, 0, 0), "rx ry rz"), ("head", (0, 1, 0), 3.0, (0, 0, 0), "rx ry rz"),
    ("lclavicle", (1, 0.1, 0), 3.0, (0, 0, 0), "ry rz"), ("lhumerus", (1, 0, 0), 5.0, (0, 0, 90), "rx ry rz"),
    ("lradius", (1, 0, 0), 4.5, (0, 0, 90), "rx"), ("lwrist", (1, 0, 0), 1.5, (0, 0, 90), "ry"),
    ("rclavicle", (-1, 0.1, 0), 3.0, (0, 0, 0), "ry rz"), ("rhumerus", (-1, 0, 0), 5.0, (0, 0, -90), "rx ry rz"),
    ("rradius", (-1, 0, 0), 4.5, (0, 0, -90), "rx"), ("rwrist", (-1, 0, 0), 1.5, (0, 0, -90), "ry"),
]


def _asf_text(bones=_BONES) -> str:
    blocks = []
    for i, (name, direction, length, axis, dof) in enumerate(bones, 1):
        lines = ["  begin", f"     id {i}", f"     name {name}", f"     direction {' '.join(map(str, direction))}",
                 f"     length {length}", f"     axis {' '.join(map(str, axis))}  XYZ"]
        if dof:
            lines.append(f"    dof {dof}")
            lines.append("    limits " + "\n           ".join("(-180.0 180.0)" for _ in dof.split()))
        lines.append("  end")
        blocks.append("\n".join(lines))
    return ASF.format(bones="\n".join(blocks))


def _amc_text(frames: int, knee=lambda f: 10.0 * f, walk_mm=30.0) -> str:
    lines = ["#!OML:ASF hand-written", ":FULLY-SPECIFIED", ":DEGREES"]
    for f in range(frames):
        lines += [str(f + 1), f"root 0 {17.0} {walk_mm * f / 25.4 * 0.45 / 1000 * 1000:.6f} 0 0 0",
                  "lowerback 0 0 0", "thorax 0 0 0", "lowerneck 0 0 0", "head 0 0 0",
                  "lclavicle 0 0", "rclavicle 0 0", "lhumerus 0 0 0", "rhumerus 0 0 0", "lradius 0", "rradius 0",
                  "lwrist 0", "rwrist 0", "lfemur 0 0 0", "rfemur 0 0 0", f"ltibia {knee(f)}", f"rtibia {knee(f)}",
                  "lfoot 0 0", "rfoot 0 0"]
    return "\n".join(lines) + "\n"


@pytest.fixture
def cmu(tmp_path):
    (tmp_path / "07.asf").write_text(_asf_text())
    (tmp_path / "07_01.amc").write_text(_amc_text(9))
    return tmp_path


def test_asf_amc_forward_kinematics_by_hand(cmu):
    clip = amc_clip(cmu / "07_01.amc", cmu / "07.asf")
    pos = clip.positions()
    unit = 0.0254 / 0.45
    knee, ankle = clip.skeleton.index("rtibia"), clip.skeleton.index("rfoot")
    # at rest the shin hangs straight down from the knee, 7 units long
    assert np.allclose(pos[0, ankle] - pos[0, knee], [0, -7 * unit, 0], atol=1e-12)
    # rtibia rx = 80 degrees at frame 8, about the bone's x axis (its axis turns it by -20 degrees about z first)
    c = np.array([[math.cos(math.radians(-20)), -math.sin(math.radians(-20)), 0],
                  [math.sin(math.radians(-20)), math.cos(math.radians(-20)), 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, math.cos(math.radians(80)), -math.sin(math.radians(80))],
                   [0, math.sin(math.radians(80)), math.cos(math.radians(80))]])
    expected = c @ rx @ c.T @ np.array([0, -7 * unit, 0])
    assert np.allclose(pos[8, ankle] - pos[8, knee], expected, atol=1e-12)


def test_amc_knee_angle_is_the_dummy_knee(cmu, simple, mesh):
    spec = motions.parse({"file": str(cmu / "07_01.amc"), "fps": 120, "place": "keep"})
    assert spec.skeleton == str((cmu / "07.asf").resolve())
    for body, knee in ((simple, "left_shank_y"), (mesh, "left_shank_y")):
        result = motions.load(body, spec)
        assert result.scheme == "cmu-asf"
        angle = result.poses[:, body.parameter_names().index(knee)]
        # the left knee's bone axis is the world's: it flexes about the dummy's hinge by rx exactly
        assert torch.allclose(angle, torch.deg2rad(torch.arange(9, dtype=torch.float64) * 10), atol=1e-6), angle


def test_skeleton_lookup(tmp_path):
    (tmp_path / "02.asf").write_text(_asf_text())
    (tmp_path / "other.asf").write_text(_asf_text())
    (tmp_path / "02_05.amc").write_text(_amc_text(2))
    assert skeleton_for(tmp_path / "02_05.amc") == tmp_path / "02.asf"  # the CMU prefix
    (tmp_path / "walk.amc").write_text(_amc_text(2))
    with pytest.raises(TorchcapError, match="no skeleton"):
        skeleton_for(tmp_path / "walk.amc")  # two .asf and no prefix match
    (tmp_path / "other.asf").unlink()
    assert skeleton_for(tmp_path / "walk.amc") == tmp_path / "02.asf"  # the only one


# --- resampling, limits, placement -----------------------------------------------------------------------------


def test_resampling_interpolates_rotations_on_the_sphere(tmp_path, simple):
    from scipy.spatial.transform import Rotation

    from torchcap.motions.source import SourceClip, SourceSkeleton

    sk = SourceSkeleton(("a",), (-1,), np.zeros((1, 3)), (1,))
    start, end = Rotation.from_euler("zxy", [0, 0, 0], degrees=True), Rotation.from_euler("zxy", [80, 70, 60],
                                                                                           degrees=True)
    rotations = np.stack([start.as_matrix(), end.as_matrix()])[:, None]
    clip = SourceClip(sk, rotations, np.array([[0.0, 0, 0], [2.0, 0, 0]]), 10.0, "x", "bvh")
    fine = clip.resampled(20.0)
    assert fine.n_frames == 3
    middle = Rotation.from_matrix(fine.rotations[1, 0])
    total = (start.inv() * end).magnitude()
    assert math.isclose((start.inv() * middle).magnitude(), total / 2, rel_tol=1e-9)  # on the geodesic
    assert math.isclose((middle.inv() * end).magnitude(), total / 2, rel_tol=1e-9)
    per_angle = Rotation.from_euler("zxy", [40, 35, 30], degrees=True)
    assert (per_angle.inv() * middle).magnitude() > 1e-3  # not what interpolating each angle gives
    assert np.allclose(fine.root[1], [1.0, 0, 0])
    assert clip.resampled(10.0) is clip


def test_postures_beyond_the_limits_are_clamped_and_counted(tmp_path, simple):
    (tmp_path / "07.asf").write_text(_asf_text())
    (tmp_path / "07_01.amc").write_text(_amc_text(4, knee=lambda f: -40.0))  # the knee bent backwards
    result = motions.load(simple, motions.parse({"file": str(tmp_path / "07_01.amc"), "fps": 120}))
    assert {"left_shank_y", "right_shank_y"} <= set(result.clamped) and result.clamped_frames == 4
    frames, excess = result.clamped["left_shank_y"]
    assert frames == 4 and abs(excess - 40.0) < 1e-6
    assert float(result.poses[:, simple.parameter_names().index("left_shank_y")].abs().max()) == 0.0


def test_place_centre_and_keep(cmu, simple):
    centred = motions.load(simple, motions.parse({"file": str(cmu / "07_01.amc"), "fps": 120}))
    xy = centred.poses[:, :2]
    assert torch.allclose((xy.amax(0) + xy.amin(0)) / 2, torch.zeros(2, dtype=torch.float64), atol=1e-12)
    assert abs(float(simple.lowest_point(centred.poses).min()) - 0.002) < 1e-9
    kept = motions.load(simple, motions.parse({"file": str(cmu / "07_01.amc"), "fps": 120, "place": "keep"}))
    assert not torch.allclose(kept.poses[:, :3], centred.poses[:, :3])
    with pytest.raises(TorchcapError, match="leaves the carving bounds"):
        motions.load(simple, motions.parse({"file": str(cmu / "07_01.amc"), "place": "keep"},
                                           bounds=(5.0, 5.0, 0.0, 6.0, 6.0, 2.0)))


def test_retargeting_error_is_small_for_a_skeleton_like_ours(tmp_path, simple):
    write_bvh(simple, simple.motion("walk"), 25.0, tmp_path / "walk.bvh")
    mesh = bodies.make("mesh")
    result = motions.load(mesh, motions.parse({"file": str(tmp_path / "walk.bvh")}))
    assert 0 < float(result.error_mm.mean()) < 80  # proportions differ (the simple dummy's shoulders are wider)
    assert result.unmapped == ["spine", "toe_l", "toe_r"]


# --- malformed files ------------------------------------------------------------------------------------------

GOOD_BVH = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT LeftUpLeg
  {
    OFFSET 9 -5 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT LeftLeg
    {
      OFFSET 0 -44 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      JOINT LeftFoot
      {
        OFFSET 0 -42 0
        CHANNELS 3 Zrotation Xrotation Yrotation
        End Site
        {
          OFFSET 0 -5 12
        }
      }
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.04
0 95 0 0 0 0 0 0 0 0 0 0 0 0 0
0 95 4 0 0 0 0 10 0 0 20 0 0 0 0
"""


@pytest.mark.parametrize("change, line, message", [
    (lambda t: t.split("MOTION")[0], 25, "no MOTION section"),
    (lambda t: t.replace("0 95 4 0 0 0 0 10 0 0 20 0 0 0 0", "0 95 4 0 0 0 0 10 0 0 20 0 0 0"), 30,
     "has 14 values, the hierarchy's channels are 15"),
    (lambda t: t.replace("0 95 4 0 0 0 0 10", "0 95 4 0 0 zero 0 10"), 30, "'zero' is not a number"),
    (lambda t: t.replace("Frames: 2", "Frames: 3"), 30, "'Frames: 3' but 2 frame lines"),
    (lambda t: t.replace("CHANNELS 3 Zrotation Xrotation Yrotation\n    JOINT LeftLeg",
                         "CHANNELS 3 Zrotation Xrotation\n    JOINT LeftLeg"), 9, "CHANNELS says 3 but names 2"),
    (lambda t: t.replace("OFFSET 0 -44 0", "OFFSET 0 -44"), 12, "OFFSET needs 3 numbers"),
    (lambda t: t.replace("Zrotation Xrotation Yrotation\n    JOINT LeftLeg",
                         "Zrotation Xrotation Wrotation\n    JOINT LeftLeg"), 9, "unknown channel 'Wrotation'"),
])
def test_malformed_bvh_is_refused_with_its_line(tmp_path, change, line, message):
    path = tmp_path / "bad.bvh"
    path.write_text(change(GOOD_BVH))
    with pytest.raises(TorchcapError) as err:
        read_bvh(path)
    assert f"{path}, line {line}: " in str(err.value) and message in str(err.value), str(err.value)


def test_good_bvh_reads(tmp_path):
    (tmp_path / "good.bvh").write_text(GOOD_BVH)
    clip = read_bvh(tmp_path / "good.bvh")
    assert clip.n_frames == 2 and clip.fps == 25.0
    assert clip.skeleton.names == ("Hips", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftFoot_end")


def test_amc_with_a_joint_the_skeleton_lacks(cmu):
    text = _amc_text(3).replace("rfoot 0 0\n2\n", "rfoot 0 0\nrtail 1 2\n2\n")
    (cmu / "07_01.amc").write_text(text)
    line = text.splitlines().index("rtail 1 2") + 1
    with pytest.raises(TorchcapError, match=rf"07_01.amc, line {line}: joint 'rtail' is not in the skeleton"):
        amc_clip(cmu / "07_01.amc", cmu / "07.asf")


def test_amc_values_must_match_the_dof(cmu):
    text = _amc_text(2).replace("ltibia 0.0", "ltibia 0.0 3")
    (cmu / "07_01.amc").write_text(text)
    line = text.splitlines().index("ltibia 0.0 3") + 1
    with pytest.raises(TorchcapError, match=rf"line {line}: joint 'ltibia' needs 1 numbers, got 2"):
        amc_clip(cmu / "07_01.amc", cmu / "07.asf")


def test_skeleton_with_none_of_our_joints(tmp_path, simple):
    text = GOOD_BVH.replace("Hips", "Base").replace("LeftUpLeg", "Link1").replace("LeftLeg", "Link2").replace(
        "LeftFoot", "Link3")
    (tmp_path / "robot.bvh").write_text(text)
    with pytest.raises(TorchcapError, match=r"robot.bvh, line 2: none of the skeleton's joints maps"):
        motions.load(simple, motions.parse(str(tmp_path / "robot.bvh")))
    # a joints table maps them, but one leg is not a body: the missing landmarks are named
    with pytest.raises(TorchcapError, match=r"line 2: the skeleton has no joint for hip_r, knee_r, ankle_r"):
        motions.load(simple, motions.parse({"file": str(tmp_path / "robot.bvh"),
                                            "joints": {"hip_l": "Link1", "knee_l": "Link2", "ankle_l": "Link3"}}))


def test_bad_motion_tables(tmp_path):
    (tmp_path / "a.bvh").write_text(GOOD_BVH)
    for table, message in (({"file": "a.bvh", "speed": 2}, "unknown key 'speed'"),
                           ({"file": "b.bvh"}, "no such file"),
                           ({"file": "a.bvh", "fps": 0}, "fps must be"),
                           ({"file": "a.bvh", "place": "left"}, "place must be one of"),
                           ({"file": "a.bvh", "label": "x/y"}, "label must be"),
                           ({"file": "a.bvh", "skeleton": "a.asf"}, "skeleton is for an .amc"),
                           ({"file": "a.bvh", "joints": {"elbow": "x"}}, "unknown landmark 'elbow'"),
                           ({"file": "a.bvh", "frames": "x"}, "frames")):
        with pytest.raises(TorchcapError, match=message):
            motions.parse(table, tmp_path, "test")
    assert motions.parse({"file": "a.bvh", "place": "rig"}, tmp_path).place == "rig"  # moved by each rig's sweep


# --- sweeps and commands ---------------------------------------------------------------------------------------


def test_sweep_config_takes_files(cmu):
    from torchcap.sweep.config import parse_config

    raw = {"motions": ["walk", "07_01.amc", {"file": "07_01.amc", "fps": 120, "frames": "0:5", "label": "short"}],
           "rigs": ["P1"], "voxel_mm": [35]}
    config = parse_config(raw, base=cmu)
    assert config.motions == ("walk", "07_01.amc", "short")
    spec = config.motion("short")
    assert spec.fps == 120 and spec.frames == "0:5" and bodies.motion_length("simple", spec) == 5
    assert bodies.motion_length("simple", config.motion("07_01.amc")) == 2  # 9 frames at 120 fps: 0.067 s at 25
    assert "motion_files" in config.settings()
    again = parse_config({k: v for k, v in config.to_toml().items() if k != "base"}, base=cmu)
    assert again.motion_files == config.motion_files  # the stored config parses back to the same clips
    with pytest.raises(TorchcapError, match="lists '07_01.amc' twice"):
        parse_config({**raw, "motions": ["07_01.amc", "07_01.amc"]}, base=cmu)
    with pytest.raises(TorchcapError, match="must not be a built-in motion's name, got 'walk'"):
        parse_config({**raw, "motions": [{"file": "07_01.amc", "label": "walk"}]}, base=cmu)
    (cmu / "07_01.amc").write_text(_amc_text(9, knee=lambda f: 5.0))
    assert parse_config(raw, base=cmu).settings() != config.settings()  # a changed file is another motion


@pytest.mark.parametrize("body_name", ["simple", "mesh"])
def test_sweep_runs_a_clip_and_exports_its_fits(tmp_path, cmu, body_name):
    from torchcap.motions.bvh import own_poses
    from torchcap.sweep import run
    from torchcap.sweep.config import parse_config

    raw = {"body": body_name, "motions": [{"file": "07_01.amc", "fps": 120, "frames": "0:2"}], "rigs": ["P1+top"],
           "voxel_mm": [50], "fit": {"objective": "paper", "max_iterations": 30}, "run": {"export": ["bvh", "trc"]}}
    config = parse_config(raw, base=cmu)
    table = run(config, tmp_path / "out", progress=False)
    assert list(table["motion"].unique()) == ["07_01.amc"] and len(table) == 2
    bvh = tmp_path / "out" / "exports" / "07_01.amc-P1+top-50mm-ideal-paper.bvh"
    assert bvh.is_file() and bvh.with_suffix(".trc").is_file()
    body = bodies.make(body_name)
    fitted = own_poses(body, read_bvh(bvh))
    assert np.allclose(fitted, table[body.parameter_names()].to_numpy(), atol=1e-6)
    if body_name == "mesh":
        return
    from torchcap.report import write_report

    text = write_report(tmp_path / "out", views=False).read_text()
    assert "Retargeted from a clip" in text and "hip_l <- lfemur" in text and "overlay-07_01.amc" in text
    (cmu / "07_01.amc").write_text(_amc_text(9, knee=lambda f: 5.0))  # changed since the sweep
    text = write_report(tmp_path / "out", views=False).read_text()
    assert "is not the file the sweep read" in text and "overlay-07_01.amc" not in text
    (cmu / "07_01.amc").unlink()  # gone: the report still has its numbers
    text = write_report(tmp_path / "out", views=False).read_text()
    assert "is not here" in text and "| Mean |" in text


def test_commands_take_clip_files(tmp_path, cmu, capsys):
    from torchcap.cli import main

    amc = str(cmu / "07_01.amc")
    assert main(["render", "--motion", amc, "--fps", "120", "--rig", "P1", "--size", "64", "64", "--out",
                 str(tmp_path / "r"), "--quiet"]) == 0
    assert len(list((tmp_path / "r" / "masks" / "P1_0").glob("*.png"))) == 9
    assert "retargeted by the cmu-asf names: error" in capsys.readouterr().out
    assert main(["motion-info", amc, "--body", "mesh"]) == 0
    out = capsys.readouterr().out
    assert "AMC clip, 9 frames at 120 fps" in out and "hip_l <- lfemur" in out and "retargeting error" in out
    assert main(["mesh", "--motion", amc, "--frame", "1", "--out", str(tmp_path / "m.ply")]) == 0
    for suffix in (".bvh", ".c3d", ".trc", ".csv", ".glb"):
        assert main(["export", "--poses", str(tmp_path / "r" / "poses.csv"), "--out", str(tmp_path / f"x{suffix}"),
                     "--fps", "120"]) == 0
        assert (tmp_path / f"x{suffix}").stat().st_size > 100
    back = own_bvh_poses(tmp_path / "x.bvh")
    from torchcap.io import read_poses

    assert np.allclose(back, read_poses(tmp_path / "r" / "poses.csv")[1].numpy(), atol=1e-6)


def own_bvh_poses(path):
    from torchcap.motions.bvh import own_poses

    return own_poses(bodies.make("simple"), read_bvh(path))


def test_bad_rates_are_refused(tmp_path, simple, capsys):
    from torchcap.cli import main

    with pytest.raises(TorchcapError, match="positive number of frames per second"):
        write_bvh(simple, simple.motion("walk"), -5.0, tmp_path / "x.bvh")
    with pytest.raises(TorchcapError, match=r"must be \(T, 32\)"):
        write_bvh(simple, torch.zeros(3, 30), 25.0, tmp_path / "x.bvh")
    with pytest.raises(SystemExit) as exit_:
        main(["export", "--motion", "walk", "--fps", "0", "--out", str(tmp_path / "x.bvh")])
    assert exit_.value.code == 2 and "positive number of frames per second" in capsys.readouterr().err


def test_bad_clip_on_the_command_line_exits_2(tmp_path, capsys):
    from torchcap.cli import main

    (tmp_path / "bad.bvh").write_text(GOOD_BVH.replace("Frames: 2", "Frames: 5"))
    for argv in (["motion-info", str(tmp_path / "bad.bvh")],
                 ["render", "--motion", str(tmp_path / "bad.bvh"), "--rig", "P1", "--out", str(tmp_path / "r")]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert "bad.bvh, line 30: 'Frames: 5' but 2 frame lines" in err and "Traceback" not in err


def test_synthetic_clip_imports_within_the_limits(tmp_path):
    from torchcap.testing import synthetic_bvh

    (tmp_path / "walk.bvh").write_text(synthetic_bvh(240))
    for name in ("simple", "mesh"):
        body = bodies.make(name)
        result = motions.load(body, motions.parse({"file": str(tmp_path / "walk.bvh"), "fps": 30}))
        assert result.poses.shape[0] == 60 and not result.clamped and result.scheme == "bvh"
        x = result.poses[:, 0]
        assert 1.5 < float(x[-1] - x[0]) < 2.5  # 1.2 m/s for 2 s, scaled to our legs; along +x, facing +x
        assert float(result.poses[:, 3].abs().max()) < 0.05


def test_bench_motions_table():
    from torchcap.bench import bench_motions

    table = bench_motions(repeats=1, frames=100)
    assert "read and retarget to the simple dummy" in table and "read and retarget to the mesh dummy" in table


def test_plan_config_takes_clips(tmp_path, cmu):
    from torchcap.planner.config import parse_plan
    from torchcap.planner.confirm import sweep_config

    raw = {"cameras": 4, "room": [-4, -4, 0, 4, 4, 3], "motions": ["07_01.amc"], "validate": ["walk"],
           "screen_frames": 1, "generations": 1, "population": 2}
    config = parse_plan({**raw, "motions": [{"file": "07_01.amc", "fps": 120}]}, base=cmu)
    assert config.motions == ("07_01.amc",) and isinstance(config.motion("07_01.amc"), motions.MotionSpec)
    assert config.settings()["motion_files"]["07_01.amc"]["fps"] == 120
    sweep = sweep_config(config, ["P1"], config.motions, ("paper",), tmp_path, "t")
    assert sweep.motions == ("07_01.amc",) and sweep.motion("07_01.amc") == config.motion("07_01.amc")
    with pytest.raises(TorchcapError, match="no such file"):
        parse_plan({**raw, "motions": ["missing.bvh"]}, base=cmu)


def _random_in_limits(body, n: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    lo, hi = body.lower_limits, body.upper_limits
    poses = lo + (hi - lo) * torch.rand(n, body.n_params, generator=g, dtype=torch.float64)
    poses[:, :3] = torch.tensor([0.0, 0.0, 1.0])
    poses[:, 3] = poses[:, 3] / 8  # a heading within a turn
    return poses


def test_random_postures_come_back_through_the_generic_path(tmp_path):
    """Random postures within the limits, written as our BVH and read back by the general retargeting (a joints
    table turns the exact reading off): every segment's direction comes back, also where a joint's two solutions
    are both within its limits and only one lets the elbow or knee below it bend its way. What the landmarks do
    not show is left out: the simple dummy's pelvis and shoulder segments (retargeting keeps the first at zero
    and the trunk's left follows the shoulder line), and an arm whose elbow is straight (its twist)."""
    for name in ("simple", "mesh"):
        body = bodies.make(name)
        poses = _random_in_limits(body, 300, seed=4)
        params = body.parameter_names()
        if name == "simple":
            poses[:, [params.index(f"{s}_{p}_{a}") for s in ("right", "left") for p in ("pelvis", "shoulder")
                      for a in ("x", "z")]] = 0
        else:  # straight knees: the thigh's twist shows in the foot only
            poses[:50, [params.index("right_shank_y"), params.index("left_shank_y")]] = 0
        write_bvh(body, poses, 25.0, tmp_path / f"{name}.bvh")
        spec = motions.parse({"file": str(tmp_path / f"{name}.bvh"), "place": "keep",
                              "joints": {"hip_l": "left_thigh"}})
        result = motions.load(body, spec)
        assert not result.exact
        segments = [s for s in body.segment_names if "hand" not in s and "pelvis" not in s]
        angle = _angle_deg(_directions(body, poses, segments), _directions(body, result.poses, segments))
        if name == "mesh":  # an arm with a straight elbow hides its twist, and with it the forearm's plane
            for side in ("right", "left"):
                elbow = poses[:, params.index(f"{side}_forearm_y")]
                straight = torch.sin(elbow).abs() < 0.2
                for part in ("upper arm", "forearm"):
                    angle[straight, segments.index(f"{side} {part}")] = 0
        assert float(angle.max()) < 1e-4, {s: float(a) for s, a in zip(segments, angle.max(0).values)}
