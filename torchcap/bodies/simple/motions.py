"""Built-in motion sequences of the simple dummy: ``(T, 32)`` postures within the joint limits.

Each generator is a pure function of its documented parameters. Joint angles
follow the sign conventions of :mod:`torchcap.bodies.simple.model` (thigh angle 1 < 0 swings
the leg forward, shank angle 1 > 0 flexes the knee, upper-arm angle 1 > 0
swings the arm backward, forearm angle 1 < 0 flexes the elbow). After the
angles are set, the root height is solved so that the lowest point of the
two shank end caps touches the floor (plus a 2 mm clearance), and for the
gymnastics sequence the feet are kept planted where they started.

Names on the command line: ``walk``, ``run``, ``gymnastics``, ``circular-walk``.
Arms close to the trunk (walk, run) and legs passing close to each other
(every gait) occur throughout; the gymnastics sequence ends with all limbs
together.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch

from torchcap.bodies.simple.model import SimpleDummy, param_index

FLOOR_CLEARANCE = 0.002


def _idx(name: str, angle: int) -> int:
    return param_index(name, angle)


def floor_contact_height(body: SimpleDummy, poses: torch.Tensor) -> torch.Tensor:
    """``(T,)`` root height that puts the lowest shank cap point ``FLOOR_CLEARANCE`` above the floor.

    Computed for ``poses`` with their current root z; returns the corrected z.
    """
    sk = body(poses)
    shanks = [body.segment_names.index("right shank"), body.segment_names.index("left shank")]
    ends = sk.ends[:, shanks]  # (T, 2, 3)
    axis = sk.frames[:, shanks, :, 2]  # (T, 2, 3) unit axes
    radius = body.radii[shanks].to(poses.dtype)
    # lowest point of a flat circular cap: centre z minus radius times the horizontal extent of its plane
    lowest = ends[..., 2] - radius * torch.sqrt((1 - axis[..., 2] ** 2).clamp_min(0))
    return poses[:, 2] - lowest.amin(-1) + FLOOR_CLEARANCE


def _gait(body: SimpleDummy, phase: torch.Tensor, hip_amp: float, knee_swing: float, knee_stance: float,
          arm_amp: float, elbow: float, arm_abduction: float, lean: float) -> torch.Tensor:
    """Joint angles ``(T, 32)`` of a symmetric gait at ``phase`` (radians; right heel strike at 0)."""
    poses = torch.zeros(phase.shape[0], 32, dtype=torch.float64)
    poses[:, 4] = lean
    for side, offset in (("right", 0.0), ("left", math.pi)):
        p = phase + offset
        sign = -1.0 if side == "right" else 1.0
        poses[:, _idx(f"{side} thigh", 0)] = -0.10 - hip_amp * torch.cos(p)
        # knee: flexed in swing (sin p < 0, leg moving forward), a little in stance
        swing = torch.clamp(-torch.sin(p - 0.25), min=0.0) ** 1.5
        stance = torch.clamp(torch.sin(2 * p), min=0.0)
        poses[:, _idx(f"{side} shank", 0)] = 0.05 + knee_swing * swing + knee_stance * stance
        poses[:, _idx(f"{side} thigh", 1)] = sign * 0.02  # legs nearly together
        # arms swing against the legs, close to the trunk
        poses[:, _idx(f"{side} upper arm", 0)] = arm_amp * torch.cos(p)
        poses[:, _idx(f"{side} upper arm", 1)] = sign * arm_abduction
        poses[:, _idx(f"{side} forearm", 0)] = -elbow - 0.2 * elbow * (1 - torch.cos(p))
    return poses


@dataclass(frozen=True)
class WalkParams:
    """Straight walk along a line."""

    frames: int = 42  #: frames for one gait cycle (two steps)
    start: tuple[float, float] = (-1.0, 0.0)  #: root position at frame 0 (m)
    end: tuple[float, float] = (1.0, 0.0)  #: root position after the cycle (m): two steps of 1 m
    hip_amplitude: float = 0.42  #: hip swing either side of neutral (rad)
    arm_amplitude: float = 0.30  #: upper-arm swing (rad)
    arm_abduction: float = 0.10  #: arms this far from the trunk's sides (rad): close, the hard case


def walk(body: SimpleDummy, params: WalkParams = WalkParams()) -> torch.Tensor:
    """A full gait cycle (two steps of about 1 m) along a straight line, ``(T, 32)``."""
    t = torch.arange(params.frames, dtype=torch.float64) / params.frames
    poses = _gait(body, 2 * math.pi * t, params.hip_amplitude, 1.05, 0.15, params.arm_amplitude, 0.25,
                  params.arm_abduction, 0.04)
    start, end = torch.tensor(params.start, dtype=torch.float64), torch.tensor(params.end, dtype=torch.float64)
    poses[:, 0:2] = start + t[:, None] * (end - start)
    poses[:, 3] = math.atan2(float(end[1] - start[1]), float(end[0] - start[0]))
    poses[:, 2] = floor_contact_height(body, poses)
    return poses


@dataclass(frozen=True)
class RunParams:
    """A run across the working space."""

    frames: int = 32
    start: tuple[float, float] = (-1.45, -0.45)
    end: tuple[float, float] = (1.45, 0.45)
    cycles: float = 1.5  #: gait cycles over the sequence
    hip_amplitude: float = 0.55
    flight: float = 0.05  #: extra root lift at mid-flight (m)


def run(body: SimpleDummy, params: RunParams = RunParams()) -> torch.Tensor:
    """A run through the working space with elbows bent and arms close to the trunk, ``(T, 32)``."""
    t = torch.arange(params.frames, dtype=torch.float64) / params.frames
    phase = 2 * math.pi * params.cycles * t
    poses = _gait(body, phase, params.hip_amplitude, 1.5, 0.25, 0.45, 1.2, 0.05, 0.15)
    start, end = torch.tensor(params.start, dtype=torch.float64), torch.tensor(params.end, dtype=torch.float64)
    poses[:, 0:2] = start + t[:, None] * (end - start)
    poses[:, 3] = math.atan2(float(end[1] - start[1]), float(end[0] - start[0]))
    poses[:, 2] = floor_contact_height(body, poses) + params.flight * torch.sin(2 * phase - 1.0).clamp_min(0)
    return poses


@dataclass(frozen=True)
class CircularWalkParams:
    """A walk along a circle, counter-clockwise, facing along the path."""

    frames: int = 80
    centre: tuple[float, float] = (0.0, 0.0)
    diameter: float = 2.0  #: path diameter (m)
    cycles: float = 4.0  #: gait cycles around the circle
    hip_amplitude: float = 0.36


def circular_walk(body: SimpleDummy, params: CircularWalkParams = CircularWalkParams()) -> torch.Tensor:
    """A walk once around a circular path 2 m across, ``(T, 32)``."""
    t = torch.arange(params.frames, dtype=torch.float64) / params.frames
    poses = _gait(body, 2 * math.pi * params.cycles * t, params.hip_amplitude, 1.0, 0.15, 0.28, 0.25, 0.04, 0.04)
    angle = 2 * math.pi * t
    r = params.diameter / 2
    poses[:, 0] = params.centre[0] + r * torch.cos(angle)
    poses[:, 1] = params.centre[1] + r * torch.sin(angle)
    poses[:, 3] = angle + math.pi / 2
    poses[:, 5] = -0.05  # lean into the turn
    poses[:, 2] = floor_contact_height(body, poses)
    return poses


# Gymnastics keyframes: (frame, {parameter: value}); unspecified parameters are 0.
def _gym_keyframes() -> list[tuple[int, dict[int, float]]]:
    def both(seg: str, a0: float, a1: float) -> dict[int, float]:
        return {_idx(f"right {seg}", 0): a0, _idx(f"right {seg}", 1): -a1,
                _idx(f"left {seg}", 0): a0, _idx(f"left {seg}", 1): a1}

    rest = {**both("upper arm", 0.0, 0.12), **both("thigh", 0.0, 0.08)}
    arms_up = {**both("upper arm", 0.0, 2.6), **both("forearm", -0.1, 0.0), **both("thigh", 0.0, 0.25),
               _idx("right shoulder", 0): -0.2, _idx("left shoulder", 0): 0.2}
    # thighs hang from the trunk, so a forward bend of the trunk is undone at the hips
    bend = {4: 1.1, **both("upper arm", -1.3, 0.2), **both("thigh", -1.2, 0.2), **both("shank", 0.2, 0.0),
            _idx("neck", 0): 0.3}
    squat = {4: 0.6, **both("upper arm", -1.7, 0.1), **both("forearm", -0.3, 0.0), **both("thigh", -1.9, 0.15),
             **both("shank", 1.5, 0.0)}
    together = {**both("upper arm", 0.0, -0.02), **both("thigh", 0.0, -0.05), **both("forearm", -0.05, 0.0)}
    return [(0, rest), (9, arms_up), (17, bend), (26, squat), (33, rest), (39, together)]


@dataclass(frozen=True)
class GymnasticsParams:
    """Arms up, bend down, squat, stand, limbs together: keyframes eased with a cosine."""

    frames: int = 40
    position: tuple[float, float] = (0.0, 0.0)  #: where the feet stay planted (m)
    heading: float = 0.0  #: facing direction (rad)


def gymnastics(body: SimpleDummy, params: GymnasticsParams = GymnasticsParams()) -> torch.Tensor:
    """The dummy moves its limbs and bends down, ending with all limbs close together, ``(T, 32)``."""
    keys = _gym_keyframes()
    last = keys[-1][0]
    key_frames = torch.tensor([round(k * (params.frames - 1) / last) for k, _ in keys], dtype=torch.float64)
    key_poses = torch.zeros(len(keys), 32, dtype=torch.float64)
    for i, (_, values) in enumerate(keys):
        for index, value in values.items():
            key_poses[i, index] = value
    f = torch.arange(params.frames, dtype=torch.float64)
    seg = torch.searchsorted(key_frames, f, right=True).clamp(1, len(keys) - 1) - 1
    span = key_frames[seg + 1] - key_frames[seg]
    s = ((f - key_frames[seg]) / span).clamp(0, 1)
    ease = (0.5 - 0.5 * torch.cos(math.pi * s))[:, None]
    poses = key_poses[seg] * (1 - ease) + key_poses[seg + 1] * ease
    poses[:, 3] = params.heading
    # keep the midpoint of the two shank ends planted at `position`
    sk = body(poses)
    shanks = [body.segment_names.index("right shank"), body.segment_names.index("left shank")]
    feet = sk.ends[:, shanks, :2].mean(1)  # (T, 2) relative to a root at the origin
    poses[:, 0:2] = torch.tensor(params.position, dtype=torch.float64) - feet
    poses[:, 2] = floor_contact_height(body, poses)
    return poses


MOTIONS: dict[str, Callable[[SimpleDummy], torch.Tensor]] = {
    "walk": walk,
    "run": run,
    "gymnastics": gymnastics,
    "circular-walk": circular_walk,
}


def motion(name: str, body: SimpleDummy | None = None) -> torch.Tensor:
    """A built-in motion by its command-line name, ``(T, 32)`` float64."""
    from torchcap.errors import TorchcapError

    if name not in MOTIONS:
        raise TorchcapError(f"unknown motion {name!r}; choose from {', '.join(MOTIONS)}")
    return MOTIONS[name](body or SimpleDummy())
