"""Motion sequences of the mesh dummy (section 4.4 of the paper): ``(T, 32)`` postures in its layout.

The same spirit as :mod:`torchcap.bodies.simple.motions`: each generator is a pure function of its
documented parameters; after the angles are set the root height is solved so that the
lowest foot vertex is ``FLOOR_CLEARANCE`` above the floor (for the run, plus a flight lift),
and the gymnastics keeps the feet planted where they started. Names: ``walk`` (a full gait
cycle, two steps of 1 m, 42 frames), ``circular-walk`` (a path 2 m across, 80 frames),
``run`` (42 frames) and ``gymnastics`` (40 frames).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch

from torchcap.bodies.mesh.model import MeshDummy

FLOOR_CLEARANCE = 0.002
DTYPE = torch.float64

# parameter indices of the mesh dummy's layout (torchcap.bodies.mesh.model)
HEADING, PELVIS_TILT, TRUNK_FLEX, HEAD_FLEX = 3, 4, 6, 9
ARM = {"right": (12, 13), "left": (15, 16)}  # swing (y, negative forward), abduction (x)
ELBOW = {"right": 18, "left": 20}  # negative flexes
THIGH = {"right": (22, 23), "left": (25, 26)}  # swing (y, negative forward), abduction (x)
KNEE = {"right": 28, "left": 29}  # positive flexes
ANKLE = {"right": 30, "left": 31}
SIDE_SIGN = {"right": -1.0, "left": 1.0}  # abduction away from the body


def floor_height(dummy: MeshDummy, poses: torch.Tensor) -> torch.Tensor:
    """``(T,)`` root heights that put the lowest foot vertex ``FLOOR_CLEARANCE`` above the floor."""
    feet = (dummy.vertex_segments >= dummy.segment_names.index("right foot")).nonzero()[:, 0]
    lowest = dummy.vertices(poses)[:, feet, 2].amin(-1)
    return poses[:, 2] - lowest + FLOOR_CLEARANCE


def _gait(phase: torch.Tensor, hip: float, knee_swing: float, arm: float, elbow: float, lean: float) -> torch.Tensor:
    """Joint angles ``(T, 32)`` of a symmetric gait (right heel strike at phase 0)."""
    poses = torch.zeros(phase.shape[0], 32, dtype=DTYPE)
    poses[:, TRUNK_FLEX] = lean
    for side, offset in (("right", 0.0), ("left", math.pi)):
        p = phase + offset
        poses[:, THIGH[side][0]] = -0.1 - hip * torch.cos(p)
        poses[:, THIGH[side][1]] = SIDE_SIGN[side] * 0.02
        swing = torch.clamp(-torch.sin(p - 0.25), min=0.0) ** 1.5
        poses[:, KNEE[side]] = 0.05 + knee_swing * swing + 0.15 * torch.clamp(torch.sin(2 * p), min=0.0)
        poses[:, ANKLE[side]] = 0.15 * torch.sin(p)
        poses[:, ARM[side][0]] = arm * torch.cos(p)  # against the leg of the same side
        poses[:, ARM[side][1]] = SIDE_SIGN[side] * 0.08
        poses[:, ELBOW[side]] = -elbow - 0.2 * elbow * (1 - torch.cos(p))
    return poses


def _straight_path(poses: torch.Tensor, t: torch.Tensor, start, end) -> None:
    """Root moved from ``start`` to ``end`` (m) over times ``t`` in [0, 1), facing along the line (in place)."""
    a, b = torch.tensor(start, dtype=DTYPE), torch.tensor(end, dtype=DTYPE)
    poses[:, 0:2] = a + t[:, None] * (b - a)
    poses[:, HEADING] = math.atan2(end[1] - start[1], end[0] - start[0])


@dataclass(frozen=True)
class WalkParams:
    frames: int = 42  #: one gait cycle
    start: tuple[float, float] = (-1.0, 0.0)
    end: tuple[float, float] = (1.0, 0.0)  #: two steps of 1 m
    hip: float = 0.40
    arm: float = 0.30


def walk(dummy: MeshDummy, params: WalkParams = WalkParams()) -> torch.Tensor:
    t = torch.arange(params.frames, dtype=DTYPE) / params.frames
    poses = _gait(2 * math.pi * t, params.hip, 1.0, params.arm, 0.25, 0.04)
    _straight_path(poses, t, params.start, params.end)
    poses[:, 2] = floor_height(dummy, poses)
    return poses


@dataclass(frozen=True)
class CircularWalkParams:
    frames: int = 80
    diameter: float = 2.0
    cycles: float = 4.0
    hip: float = 0.35


def circular_walk(dummy: MeshDummy, params: CircularWalkParams = CircularWalkParams()) -> torch.Tensor:
    t = torch.arange(params.frames, dtype=DTYPE) / params.frames
    poses = _gait(2 * math.pi * params.cycles * t, params.hip, 0.9, 0.28, 0.25, 0.04)
    angle = 2 * math.pi * t
    poses[:, 0] = 0.5 * params.diameter * torch.cos(angle)
    poses[:, 1] = 0.5 * params.diameter * torch.sin(angle)
    poses[:, HEADING] = angle + math.pi / 2  # counter-clockwise, facing along the path
    poses[:, 2] = floor_height(dummy, poses)
    return poses


@dataclass(frozen=True)
class RunParams:
    frames: int = 42
    start: tuple[float, float] = (-1.45, -0.45)
    end: tuple[float, float] = (1.45, 0.45)
    cycles: float = 2.0
    hip: float = 0.55
    flight: float = 0.05  #: extra root lift at mid-flight (m)


def run(dummy: MeshDummy, params: RunParams = RunParams()) -> torch.Tensor:
    t = torch.arange(params.frames, dtype=DTYPE) / params.frames
    phase = 2 * math.pi * params.cycles * t
    poses = _gait(phase, params.hip, 1.5, 0.45, 1.0, 0.15)
    _straight_path(poses, t, params.start, params.end)
    poses[:, 2] = floor_height(dummy, poses) + params.flight * torch.sin(2 * phase - 1.0).clamp_min(0)
    return poses


@dataclass(frozen=True)
class GymnasticsParams:
    frames: int = 40
    position: tuple[float, float] = (0.0, 0.0)  #: where the feet stay planted
    heading: float = 0.0


def _keyframes() -> list[tuple[int, dict[int, float]]]:
    def both(table: dict, k: int, value: float, mirrored: bool = False) -> dict[int, float]:
        out = {}
        for side in ("right", "left"):
            index = table[side][k] if isinstance(table[side], tuple) else table[side]
            out[index] = SIDE_SIGN[side] * value if mirrored else value
        return out

    rest = {**both(ARM, 1, 0.12, True), **both(THIGH, 1, 0.08, True)}
    arms_up = {**both(ARM, 0, -2.6), **both(ARM, 1, 0.3, True), HEAD_FLEX: -0.2}
    bend = {TRUNK_FLEX: 1.1, **both(ARM, 0, -1.3), **both(THIGH, 0, -0.3), **both(KNEE, 0, 0.2), HEAD_FLEX: 0.3}
    squat = {TRUNK_FLEX: 0.5, **both(ARM, 0, -1.5), **both(ELBOW, 0, -0.3), **both(THIGH, 0, -1.7),
             **both(KNEE, 0, 1.6), **both(ANKLE, 0, -0.4)}
    together = {**both(ARM, 1, 0.01, True), **both(THIGH, 1, -0.02, True), **both(ELBOW, 0, -0.05)}
    return [(0, rest), (9, arms_up), (17, bend), (26, squat), (33, rest), (39, together)]


def gymnastics(dummy: MeshDummy, params: GymnasticsParams = GymnasticsParams()) -> torch.Tensor:
    keys = _keyframes()
    last = keys[-1][0]
    key_frames = torch.tensor([round(k * (params.frames - 1) / last) for k, _ in keys], dtype=DTYPE)
    key_poses = torch.zeros(len(keys), 32, dtype=DTYPE)
    for i, (_, values) in enumerate(keys):
        for index, value in values.items():
            key_poses[i, index] = value
    f = torch.arange(params.frames, dtype=DTYPE)
    seg = torch.searchsorted(key_frames, f, right=True).clamp(1, len(keys) - 1) - 1
    s = ((f - key_frames[seg]) / (key_frames[seg + 1] - key_frames[seg])).clamp(0, 1)
    ease = (0.5 - 0.5 * torch.cos(math.pi * s))[:, None]
    poses = key_poses[seg] * (1 - ease) + key_poses[seg + 1] * ease
    poses[:, HEADING] = params.heading
    poses[:, 2] = 0.95
    sk = dummy(poses)
    feet = sk.joints[:, [dummy.segment_names.index("right foot"), dummy.segment_names.index("left foot")], :2].mean(1)
    poses[:, 0:2] = poses[:, 0:2] + torch.tensor(params.position, dtype=DTYPE) - feet
    poses[:, 2] = floor_height(dummy, poses)
    return poses


MOTIONS: dict[str, Callable[[MeshDummy], torch.Tensor]] = {
    "walk": walk, "circular-walk": circular_walk, "run": run, "gymnastics": gymnastics}


def motion(name: str, dummy: MeshDummy | None = None) -> torch.Tensor:
    """A built-in motion of the mesh dummy by name, ``(T, 32)`` float64."""
    from torchcap.errors import TorchcapError

    if name not in MOTIONS:
        raise TorchcapError(f"unknown motion {name!r}; choose from {', '.join(MOTIONS)}")
    return MOTIONS[name](dummy or MeshDummy())
