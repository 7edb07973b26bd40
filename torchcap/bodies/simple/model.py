"""The simple dummy: 14 rigid segments joined by ball joints (the paper's first model).

World frame
-----------
Metres, z up, floor at z = 0. At heading 0 the dummy faces +x and its left side is +y.

Segments (index, name, parent, where it hangs, rest direction in the parent frame)
--------------------------------------------------------------------------------
=====  ================  ================  =========  =========================
index  name              parent            hangs at   rest direction
=====  ================  ================  =========  =========================
0      breast            (root)            root       +z (the trunk)
1      neck              breast            top        +z
2      right shoulder    breast            top        -y
3      left shoulder     breast            top        +y
4      right upper arm   right shoulder    end        -z
5      left upper arm    left shoulder     end        -z
6      right forearm     right upper arm   end        -z
7      left forearm      left upper arm    end        -z
8      right pelvis      breast            root       (0, -0.09, -0.07) normalised
9      left pelvis       breast            root       (0, +0.09, -0.07) normalised
10     right thigh       right pelvis      end        -z
11     left thigh        left pelvis       end        -z
12     right shank       right thigh       end        -z
13     left shank        left thigh        end        -z
=====  ================  ================  =========  =========================

Each segment is a solid about its axis from its start to its end point: a
cylinder of the listed radius, except the breast, whose cross-section is a
rectangle with rounded corners (depth along the body's forward axis, width
along its left axis). Lengths and widths follow average adult male
anthropometry; the standing body without the head is 1.50 m high.

Posture layout (32 parameters)
------------------------------
======  =====================================================================
index   meaning
======  =====================================================================
0-2     (x, y, z) of the root: the bottom centre of the breast (mid-hip level)
3       breast heading: twist about the world z axis (the extra trunk angle)
4       breast flexion: rotation about the body's left axis (+ bends forward)
5       breast lateral bend: rotation about the body's forward axis
6 + 2k  first angle of segment k + 1 (k = 0..12)
7 + 2k  second angle of segment k + 1
======  =====================================================================

A segment's frame is its parent's frame times ``Rot(a1, angle1) @ Rot(a2, angle2)``
with two fixed axes ``a1, a2`` perpendicular to its rest direction (see
``SEGMENTS``); the breast's frame is ``Rz(heading) @ Ry(flexion) @ Rx(bend)``.
Every rotation is a product of axis rotations, so forward kinematics is smooth
in all 32 parameters (no poles, finite gradients everywhere). The zero posture
stands upright at the origin (root at z = 0) with arms hanging and legs
straight; :meth:`SimpleDummy.standing_pose` lifts it onto the floor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import torch

from torchcap.bodies.base import Body
from torchcap.bodies.shape import ShapeLayout

N_PARAMS = 32
N_SEGMENTS = 14

SEGMENT_NAMES = (
    "breast",
    "neck",
    "right shoulder",
    "left shoulder",
    "right upper arm",
    "left upper arm",
    "right forearm",
    "left forearm",
    "right pelvis",
    "left pelvis",
    "right thigh",
    "left thigh",
    "right shank",
    "left shank",
)


@dataclass(frozen=True)
class Segment:
    """One rigid segment: its place in the tree, its solid and its two joint angles."""

    name: str
    parent: int  # -1 for the root segment
    hangs_at: str  # "start" or "end" of the parent ("root" for the breast)
    rest_direction: tuple[float, float, float]  # unit axis in the parent's frame at zero angles
    length: float  # metres, start to end along the axis
    radius: float  # cylinder radius (for the breast: unused, see TRUNK_*)
    axes: tuple[str, str]  # rotation axes of the two joint angles, in the parent's frame
    limits: tuple[tuple[float, float], tuple[float, float]]  # radians, for the two angles
    flexion_sign: float = 1.0  # documentation aid: sign of angle 1 for "flexion"


def _unit(v: tuple[float, float, float]) -> tuple[float, float, float]:
    n = math.sqrt(sum(c * c for c in v))
    return tuple(c / n for c in v)  # type: ignore[return-value]


# Trunk cross-section: half depth (body forward axis), half width (left axis), corner radius.
TRUNK_HALF_DEPTH = 0.105
TRUNK_HALF_WIDTH = 0.160
TRUNK_CORNER_RADIUS = 0.050

_PELVIS_R = _unit((0.0, -0.09, -0.07))
_PELVIS_L = _unit((0.0, 0.09, -0.07))
_PELVIS_LEN = math.hypot(0.09, 0.07)

SEGMENTS: tuple[Segment, ...] = (
    Segment("breast", -1, "root", (0.0, 0.0, 1.0), 0.46, 0.0, ("y", "x"), ((-0.5, 1.6), (-0.6, 0.6))),
    Segment("neck", 0, "end", (0.0, 0.0, 1.0), 0.12, 0.058, ("y", "x"), ((-0.6, 0.8), (-0.5, 0.5))),
    Segment("right shoulder", 0, "end", (0.0, -1.0, 0.0), 0.20, 0.052, ("x", "z"), ((-0.35, 0.35), (-0.35, 0.35))),
    Segment("left shoulder", 0, "end", (0.0, 1.0, 0.0), 0.20, 0.052, ("x", "z"), ((-0.35, 0.35), (-0.35, 0.35))),
    # upper arm: angle 1 about y (negative swings the arm forward), angle 2 about x (abduction)
    Segment("right upper arm", 2, "end", (0.0, 0.0, -1.0), 0.30, 0.045, ("y", "x"), ((-3.0, 1.0), (-2.8, 0.1))),
    Segment("left upper arm", 3, "end", (0.0, 0.0, -1.0), 0.30, 0.045, ("y", "x"), ((-3.0, 1.0), (-0.1, 2.8))),
    # forearm (with hand): angle 1 is the elbow (negative flexes), angle 2 a small side play
    Segment("right forearm", 4, "end", (0.0, 0.0, -1.0), 0.29, 0.036, ("y", "x"), ((-2.6, 0.0), (-0.3, 0.3))),
    Segment("left forearm", 5, "end", (0.0, 0.0, -1.0), 0.29, 0.036, ("y", "x"), ((-2.6, 0.0), (-0.3, 0.3))),
    Segment("right pelvis", 0, "start", _PELVIS_R, _PELVIS_LEN, 0.070, ("x", "z"), ((-0.25, 0.25), (-0.25, 0.25))),
    Segment("left pelvis", 0, "start", _PELVIS_L, _PELVIS_LEN, 0.070, ("x", "z"), ((-0.25, 0.25), (-0.25, 0.25))),
    # thigh: angle 1 about y (negative flexes the hip, thigh forward), angle 2 about x (abduction)
    Segment("right thigh", 8, "end", (0.0, 0.0, -1.0), 0.43, 0.068, ("y", "x"), ((-2.2, 0.6), (-0.8, 0.3))),
    Segment("left thigh", 9, "end", (0.0, 0.0, -1.0), 0.43, 0.068, ("y", "x"), ((-2.2, 0.6), (-0.3, 0.8))),
    # shank: angle 1 is the knee (positive flexes, foot backwards), angle 2 a small side play
    Segment("right shank", 10, "end", (0.0, 0.0, -1.0), 0.42, 0.050, ("y", "x"), ((0.0, 2.5), (-0.15, 0.15))),
    Segment("left shank", 11, "end", (0.0, 0.0, -1.0), 0.42, 0.050, ("y", "x"), ((0.0, 2.5), (-0.15, 0.15))),
)

ROOT_LIMITS = ((-3.0, 3.0), (-3.0, 3.0), (0.0, 2.5))
HEADING_LIMITS = (-8.0 * math.pi, 8.0 * math.pi)
# Lift that puts the ends of straight legs 2 mm above the floor.
STANDING_ROOT_HEIGHT = 0.07 + 0.43 + 0.42 + 0.002


def param_index(segment: str, angle: int) -> int:
    """Index in the 32-vector of ``angle`` (0 or 1) of a segment other than the breast.

    >>> param_index("neck", 0), param_index("left shank", 1)
    (6, 31)
    """
    j = SEGMENT_NAMES.index(segment)
    if j == 0:
        raise ValueError("the breast has parameters 3 (heading), 4 (flexion), 5 (bend)")
    return 6 + 2 * (j - 1) + angle


def parameter_names() -> list[str]:
    """Column names of the 32 posture parameters, in layout order."""
    names = ["root_x", "root_y", "root_z", "breast_heading", "breast_flexion", "breast_bend"]
    for seg in SEGMENTS[1:]:
        key = seg.name.replace(" ", "_")
        names += [f"{key}_{seg.axes[0]}", f"{key}_{seg.axes[1]}"]
    return names


def _limit_table() -> tuple[list[float], list[float]]:
    lo = [ROOT_LIMITS[i][0] for i in range(3)] + [HEADING_LIMITS[0]]
    hi = [ROOT_LIMITS[i][1] for i in range(3)] + [HEADING_LIMITS[1]]
    for seg in SEGMENTS:
        for a in range(2):
            lo.append(seg.limits[a][0])
            hi.append(seg.limits[a][1])
    return lo, hi


def _solid_frame_offset(rest_direction: tuple[float, float, float]) -> torch.Tensor:
    """Constant rotation whose third column is ``rest_direction``: maps solid-local z to the axis.

    For axes along +-z the local x stays the body's forward axis (so the trunk's
    depth lies along forward and its width along left).
    """
    d = torch.tensor(rest_direction, dtype=torch.float64)
    ref = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
    if abs(float(d @ ref)) > 0.9:
        ref = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    x = ref - (ref @ d) * d
    x = x / x.norm()
    y = torch.linalg.cross(d, x)
    return torch.stack([x, y, d], dim=1)


def _angle_axes() -> list[str]:
    """Rotation axis of each of the 29 angles (parameters 3..31), in layout order."""
    axes = ["z", "y", "x"]
    for seg in SEGMENTS[1:]:
        axes += list(seg.axes)
    return axes


def _skew(axis: str) -> torch.Tensor:
    k = torch.zeros(3, dtype=torch.float64)
    k["xyz".index(axis)] = 1.0
    return torch.tensor([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]], dtype=torch.float64)


def _depth(j: int) -> int:
    return 0 if SEGMENTS[j].parent < 0 else 1 + _depth(SEGMENTS[j].parent)


_LEVELS = [[j for j in range(1, N_SEGMENTS) if _depth(j) == d]
           for d in range(1, 1 + max(_depth(j) for j in range(N_SEGMENTS)))]


def _level_table() -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
    """Per depth ``d >= 1``: its segments ``(L,)``, their parents' places in depth ``d - 1`` ``(L,)`` and
    whether each hangs at its parent's end ``(L,)`` (else at its start)."""
    table, above = [], [0]
    for level in _LEVELS:
        parents = [above.index(SEGMENTS[j].parent) for j in level]
        hang_end = [SEGMENTS[j].hangs_at == "end" for j in level]
        table.append((torch.tensor(level), torch.tensor(parents), torch.tensor(hang_end)))
        above = level
    return table


_LEVEL_TABLE = _level_table()
#: each angle's segment ``(29,)`` (the breast's three first), each non-breast segment's parent ``(13,)``, and
#: which segments each angle moves ``(J, 29)``: its own and every one below it
_ANGLE_SEGMENT = torch.tensor([0, 0, 0] + [j for j in range(1, N_SEGMENTS) for _ in range(2)])
_PARENTS = torch.tensor([SEGMENTS[j].parent for j in range(1, N_SEGMENTS)])


def _moves() -> torch.Tensor:
    def below(j: int, k: int) -> bool:
        return j == k or (SEGMENTS[j].parent >= 0 and below(SEGMENTS[j].parent, k))

    return torch.tensor([[below(j, int(k)) for k in _ANGLE_SEGMENT] for j in range(N_SEGMENTS)])


_MOVES = _moves()
#: segment order from depth order (the breast, then every depth's segments): ``depth_ordered[:, _FROM_DEPTHS]``
_FROM_DEPTHS = torch.argsort(torch.tensor([0] + [j for level in _LEVELS for j in level]))


@dataclass
class Skeleton:
    """Forward-kinematics output for a batch of postures.

    Attributes:
        starts: ``(B, J, 3)`` segment start points (world, metres).
        ends: ``(B, J, 3)`` segment end points.
        frames: ``(B, J, 3, 3)`` solid frames: columns are the solid's local x, y and
            its axis (start to end) in world coordinates.
    """

    starts: torch.Tensor
    ends: torch.Tensor
    frames: torch.Tensor

    @property
    def axes(self) -> torch.Tensor:
        """``(B, J, 2, 3)`` start and end points together."""
        return torch.stack([self.starts, self.ends], dim=-2)


class SimpleDummy(torch.nn.Module, Body):
    """The paper's simple dummy: constants as buffers, posture in :meth:`forward` (:class:`Body`).

    >>> body = SimpleDummy()
    >>> body(torch.zeros(2, 32)).axes.shape
    torch.Size([2, 14, 2, 3])
    """

    name = "simple"
    segment_names = SEGMENT_NAMES
    estimates_shape = True
    linearises = True

    # buffers (registered in __init__)
    lower_limits: torch.Tensor
    upper_limits: torch.Tensor
    lengths: torch.Tensor
    radii: torch.Tensor
    rest_directions: torch.Tensor
    solid_offsets: torch.Tensor
    angle_skews: torch.Tensor
    angle_skews_sq: torch.Tensor
    trunk: tuple  # half depth, half width, corner radius (m): floats, or 0-d tensors for a shape being estimated

    def __init__(self, shape: torch.Tensor | None = None) -> None:
        """``shape``: ``(S,)`` dimensions (m) in :data:`SHAPE`'s order (None: the nominal dummy); a shape that
        requires gradients gives a dummy differentiable in it (the shape estimate's)."""
        super().__init__()
        lo, hi = _limit_table()
        self.register_buffer("lower_limits", torch.tensor(lo, dtype=torch.float64))
        self.register_buffer("upper_limits", torch.tensor(hi, dtype=torch.float64))
        if shape is None:
            self.register_buffer("lengths", torch.tensor([s.length for s in SEGMENTS], dtype=torch.float64))
            self.register_buffer("radii", torch.tensor([s.radius for s in SEGMENTS], dtype=torch.float64))
            self.trunk = (TRUNK_HALF_DEPTH, TRUNK_HALF_WIDTH, TRUNK_CORNER_RADIUS)
            self._shape = SHAPE.nominal_tensor()
        else:
            shape = torch.as_tensor(shape, dtype=torch.float64)
            if shape.shape != (SHAPE.size,):
                raise ValueError(f"a simple dummy's shape has {SHAPE.size} dimensions, got {tuple(shape.shape)}")
            lengths, radii, trunk = shape_dimensions(shape)
            self.register_buffer("lengths", lengths)
            self.register_buffer("radii", radii)
            self.trunk = trunk if shape.requires_grad else tuple(float(v) for v in trunk)
            self._shape = shape if shape.requires_grad else shape.clone()  # (the caller's tensor may change later)
        self.register_buffer("rest_directions", torch.tensor([s.rest_direction for s in SEGMENTS], dtype=torch.float64))
        self.register_buffer("solid_offsets", _constants()[0].clone())
        skews = _constants()[1].clone()  # (29, 3, 3)
        self.register_buffer("angle_skews", skews)
        self.register_buffer("angle_skews_sq", skews @ skews)

    # --- shape ------------------------------------------------------------------------------
    @property
    def shape(self) -> torch.Tensor:
        """``(S,)`` this dummy's dimensions (m), in :data:`SHAPE`'s order."""
        return self._shape

    def with_shape(self, shape: torch.Tensor) -> SimpleDummy:
        return SimpleDummy(shape)

    # --- kinematics -------------------------------------------------------------------------
    def forward(self, poses: torch.Tensor) -> Skeleton:
        """Batched forward kinematics.

        Args:
            poses: ``(B, 32)`` postures (layout in the module docstring).

        Returns:
            :class:`Skeleton` with ``(B, J, ...)`` tensors in the dtype of ``poses``.
        """
        if poses.shape[-1] != N_PARAMS:
            raise ValueError(f"poses must have {N_PARAMS} parameters in the last dimension, got {tuple(poses.shape)}")
        dtype = poses.dtype
        # 1. every joint rotation at once (Rodrigues about fixed unit axes): (B, 29, 3, 3)
        angles = poses[:, 3:]
        s, c = torch.sin(angles)[..., None, None], torch.cos(angles)[..., None, None]
        K, K2 = self.angle_skews.to(dtype), self.angle_skews_sq.to(dtype)
        R = torch.eye(3, dtype=dtype) + s * K + (1 - c) * K2
        # 2. the breast, then each segment's own two rotations
        rot0 = R[:, 0] @ R[:, 1] @ R[:, 2]
        local = R[:, 3::2] @ R[:, 4::2]  # (B, 13, 3, 3), segment j at j - 1
        rest = self.rest_directions.to(dtype)
        lengths = self.lengths.to(dtype)
        start0 = poses[:, 0:3]
        rots, starts, ends = [rot0[:, None]], [start0[:, None]], [(start0 + lengths[0] * (rot0 @ rest[0]))[:, None]]
        # 3. down the tree one depth at a time: every segment of a depth in one product, each tensor (B, L, ...)
        for level, parents, hang_end in _LEVEL_TABLE:
            r = rots[-1].index_select(1, parents) @ local[:, level - 1]
            axis = (r @ rest[level][..., None])[..., 0]  # (B, L, 3)
            start = torch.where(hang_end[:, None], ends[-1].index_select(1, parents),
                                starts[-1].index_select(1, parents))
            rots.append(r)
            starts.append(start)
            ends.append(start + lengths[level][:, None] * axis)
        frames = torch.cat(rots, 1)[:, _FROM_DEPTHS] @ self.solid_offsets.to(dtype)  # (B, J, 3, 3)
        return Skeleton(torch.cat(starts, 1)[:, _FROM_DEPTHS], torch.cat(ends, 1)[:, _FROM_DEPTHS], frames)

    # --- postures ---------------------------------------------------------------------------
    def parameter_names(self) -> list[str]:
        return parameter_names()

    def standing_pose(self, position_xy=(0.0, 0.0), heading: float = 0.0, dtype=torch.float64) -> torch.Tensor:
        """The standard standing posture ``(32,)``: upright, arms hanging, feet on the floor."""
        pose = torch.zeros(N_PARAMS, dtype=dtype)
        pose[0], pose[1] = float(position_xy[0]), float(position_xy[1])
        pose[2] = self.standing_root_height
        pose[3] = heading
        return pose

    @property
    def standing_root_height(self) -> float:
        """The root's height (m) standing straight: the pelvis' drop, thigh and shank, plus a 2 mm clearance."""
        if self._shape is SHAPE_NOMINAL or torch.equal(self._shape, SHAPE_NOMINAL):
            return STANDING_ROOT_HEIGHT
        drop = 0.07 * (float(self.lengths[8]) / _PELVIS_LEN)
        return drop + float(self.lengths[10]) + float(self.lengths[12]) + 0.002

    def limit_penalty(self, poses: torch.Tensor) -> torch.Tensor:
        """Differentiable joint-limit penalty ``(B,)``: sum of squared excess over the limits (rad^2 / m^2)."""
        lo, hi = self.lower_limits.to(poses.dtype), self.upper_limits.to(poses.dtype)
        return (torch.relu(lo - poses) ** 2 + torch.relu(poses - hi) ** 2).sum(-1)

    def within_limits(self, poses: torch.Tensor, tol: float = 1e-9) -> torch.Tensor:
        """``(B,)`` booleans: every parameter inside its limits."""
        lo, hi = self.lower_limits.to(poses.dtype), self.upper_limits.to(poses.dtype)
        return ((poses >= lo - tol) & (poses <= hi + tol)).all(-1)

    # --- the Body interface's rest: each delegates to the module that owns it -----------------
    def render(self, poses: torch.Tensor, rigs) -> torch.Tensor:
        from torchcap.bodies.simple.silhouettes import render

        return render(self, poses, rigs)

    def true_volume(self, poses: torch.Tensor) -> torch.Tensor:
        """``(T,)`` volume of the union of the solids (:func:`torchcap.bodies.simple.volume.union_volume`)."""
        from torchcap.bodies.simple.volume import union_volume

        return union_volume(self, poses)

    def posed_mesh(self, pose: torch.Tensor):
        from torchcap.bodies.simple.meshes import posture_mesh

        return posture_mesh(self, pose)

    def motion_names(self) -> tuple[str, ...]:
        from torchcap.bodies.simple.motions import MOTIONS

        return tuple(MOTIONS)

    def motion(self, name: str) -> torch.Tensor:
        from torchcap.bodies.simple.motions import motion

        return motion(name, self)

    def segment_twists(self, poses: torch.Tensor) -> torch.Tensor:
        """:meth:`Body.segment_twists` written out: angle ``k`` turns its segment and every segment below it about
        its joint (the breast's about the root) with the angular velocity of its axis as the rotations before it
        in the chain carry it, and the root's three coordinates shift every segment."""
        dtype = poses.dtype
        skeleton = self(poses)
        b = poses.shape[0]
        angles = poses[:, 3:]
        s, c = torch.sin(angles)[..., None, None], torch.cos(angles)[..., None, None]
        K, K2 = self.angle_skews.to(dtype), self.angle_skews_sq.to(dtype)
        R = torch.eye(3, dtype=dtype) + s * K + (1 - c) * K2  # (B, 29, 3, 3), as forward
        rots = skeleton.frames @ self.solid_offsets.to(dtype).transpose(-1, -2)  # (B, J, 3, 3) the chain's own
        parents = rots[:, _PARENTS]  # (B, 13, 3, 3)
        eye = torch.eye(3, dtype=dtype).expand(b, 3, 3)
        before = torch.stack([eye, R[:, 0], R[:, 0] @ R[:, 1]], 1)  # the breast's three angles
        before = torch.cat([before, torch.stack([parents, parents @ R[:, 3::2]], 2).reshape(b, -1, 3, 3)], 1)
        axes = torch.stack([K[:, 2, 1], K[:, 0, 2], K[:, 1, 0]], -1)  # (29, 3) unit axes
        omega = (before @ axes[:, :, None])[..., 0]  # (B, 29, 3)
        pivots = torch.cat([poses[:, None, 0:3].expand(b, 3, 3), skeleton.starts[:, _ANGLE_SEGMENT[3:]]], 1)
        velocity = -torch.linalg.cross(omega, pivots, dim=-1)
        moved = _MOVES.to(dtype)[None, :, None, :]  # (1, J, 1, 29)
        out = poses.new_zeros(b, N_SEGMENTS, 6, N_PARAMS)
        out[:, :, 3:, :3] = torch.eye(3, dtype=dtype)
        out[:, :, :3, 3:] = omega.transpose(1, 2)[:, None] * moved
        out[:, :, 3:, 3:] = velocity.transpose(1, 2)[:, None] * moved
        return out

    def hull_distance(self, points, rows, homog, slots):
        from torchcap.bodies.simple.hull_distance import SimpleHullDistance

        return SimpleHullDistance(self, points, rows, homog, slots)

    def surface_samples(self, per_segment: int) -> torch.Tensor:
        """``(14, M, 3)`` points evenly on each solid's surface in its local frame, cached by the dimensions.

        For a shape that requires gradients (the estimate's), the nominal dummy's samples stretched to this one's
        dimensions, differentiably: on its surface for the cylinders, off the trunk's by up to 2.3 mm near its rounded
        corners (whose radius scales with the depth only; measured over sweeps/subjects.toml's twelve subjects)."""
        if self.lengths.requires_grad:
            nominal = _nominal()  # (one dummy: its samples are cached per dummy, and this runs at every step)
            base = nominal.surface_samples(per_segment)
            (d, w, _), (d0, w0, _) = self.trunk, nominal.trunk
            trunk = torch.stack([torch.as_tensor(d / d0), torch.as_tensor(w / w0)])[None]
            radial = torch.cat([trunk, (self.radii[1:] / nominal.radii[1:])[:, None].expand(-1, 2)])  # (J, 2)
            scale = torch.cat([radial, (self.lengths / nominal.lengths)[:, None]], 1)  # (J, 3)
            return base * scale[:, None, :]
        dims = (tuple(self.radii.tolist()), tuple(self.lengths.tolist()), tuple(self.trunk))
        return _surface_samples(self, dims, per_segment).clone()

    def lowest_point(self, poses: torch.Tensor) -> torch.Tensor:
        from torchcap.bodies.simple.motions import FLOOR_CLEARANCE, floor_contact_height

        return poses[:, 2] - floor_contact_height(self, poses) + FLOOR_CLEARANCE

    @property
    def chain(self):
        return _chain()

    @property
    def limbs(self):
        from torchcap.bodies.limbs import humanoid_limbs

        return humanoid_limbs(self.parameter_names(), self.segment_names)

    @property
    def axis_radii(self) -> torch.Tensor:
        """``(14,)`` the segments' radii; the trunk's is its mean half width."""
        radii = self.radii.clone()
        half_depth, half_width, _ = self.trunk
        radii[0] = 0.5 * (half_depth + half_width)
        return radii

    def errors(self, true_poses: torch.Tensor, fitted_poses: torch.Tensor, fitted_body=None) -> dict[str, torch.Tensor]:
        return {"posture_error_mm": self.posture_error(true_poses, fitted_poses, fitted_body)}


def _part(segment: str) -> str:
    """A segment's name without its side, with underscores: ``"right upper arm"`` -> ``"upper_arm"``."""
    return segment.removeprefix("right ").removeprefix("left ").replace(" ", "_")


_PARTS = tuple(dict.fromkeys(_part(s.name) for s in SEGMENTS))  # breast, neck, shoulder, ..., shank
#: The simple dummy's shape: every segment's length (``<part>_length``, left and right alike) and thickness
#: (``<part>_width``, its cylinder's diameter), and the trunk's width and depth; nominal values are the dummy's.
SHAPE = ShapeLayout(
    names=tuple(f"{p}_length" for p in _PARTS) + tuple(f"{p}_width" for p in _PARTS[1:]) + ("trunk_width",
                                                                                              "trunk_depth"),
    nominal=tuple(next(s.length for s in SEGMENTS if _part(s.name) == p) for p in _PARTS)
    + tuple(2 * next(s.radius for s in SEGMENTS if _part(s.name) == p) for p in _PARTS[1:])
    + (2 * TRUNK_HALF_WIDTH, 2 * TRUNK_HALF_DEPTH),
    # standing, the shank, thigh, the pelvis' vertical share, trunk and neck are stacked; the head, which this
    # dummy lacks, is the nominal subject's 0.30 m of 1.80 m
    vertical=(("shank_length", 1.0), ("thigh_length", 1.0), ("pelvis_length", 0.07 / _PELVIS_LEN),
              ("breast_length", 1.0), ("neck_length", 1.0)),
    head=1.0 / 6.0)
SimpleDummy.shape_layout = SHAPE
SHAPE_NOMINAL = SHAPE.nominal_tensor()
_LENGTH_OF = torch.tensor([SHAPE.names.index(f"{_part(s.name)}_length") for s in SEGMENTS])
_WIDTH_OF = torch.tensor([SHAPE.names.index(f"{_part(s.name)}_width") for s in SEGMENTS[1:]])


def shape_dimensions(shape: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, tuple[torch.Tensor, ...]]:
    """A shape ``(S,)`` as the dummy's ``(J,)`` segment lengths, ``(J,)`` radii (the breast's 0) and trunk half
    depth, half width and corner radius (the corner scales with the depth); differentiable."""
    lengths = shape[_LENGTH_OF]
    radii = torch.cat([shape.new_zeros(1), shape[_WIDTH_OF] / 2])
    depth, width = shape[SHAPE.names.index("trunk_depth")], shape[SHAPE.names.index("trunk_width")]
    return lengths, radii, (depth / 2, width / 2, TRUNK_CORNER_RADIUS * (depth / (2 * TRUNK_HALF_DEPTH)))


@lru_cache(maxsize=1)
def _nominal() -> SimpleDummy:
    """The nominal dummy, once (the shape estimate stretches its surface samples at every step)."""
    return SimpleDummy()


@lru_cache(maxsize=1)
def _constants() -> tuple[torch.Tensor, torch.Tensor]:
    """The solid frames' fixed rotations ``(J, 3, 3)`` and the joint axes' cross-product matrices ``(29, 3, 3)``."""
    return (torch.stack([_solid_frame_offset(s.rest_direction) for s in SEGMENTS]),
            torch.stack([_skew(a) for a in _angle_axes()]))


#: the landmarks each segment's axis follows in a recorded clip (torchcap.bodies.chain); the pelvis segments keep
#: zero angles (a recording's hip offsets are its own skeleton's, not a posture)
_LANDMARKS = {"breast": ("root", "neck"), "neck": ("neck", "head"), "right shoulder": ("neck", "shoulder_r"),
              "left shoulder": ("neck", "shoulder_l"), "right upper arm": ("shoulder_r", "elbow_r"),
              "left upper arm": ("shoulder_l", "elbow_l"), "right forearm": ("elbow_r", "wrist_r"),
              "left forearm": ("elbow_l", "wrist_l"), "right thigh": ("hip_r", "knee_r"),
              "left thigh": ("hip_l", "knee_l"), "right shank": ("knee_r", "ankle_r"),
              "left shank": ("knee_l", "ankle_l")}


@lru_cache(maxsize=1)
def _chain():
    from torchcap.bodies.chain import Chain, Link

    links = [Link(0, -1, (3, 4, 5), "zyx", (0.0, 0.0, 1.0), "root", "neck",
                  (HEADING_LIMITS, SEGMENTS[0].limits[0], SEGMENTS[0].limits[1]), twist="left",
                  pairs=(("hip_l", "hip_r"), ("shoulder_l", "shoulder_r")))]
    for j, seg in enumerate(SEGMENTS[1:], 1):
        start, end = _LANDMARKS.get(seg.name, (None, None))
        links.append(Link(j, seg.parent, (param_index(seg.name, 0), param_index(seg.name, 1)), "".join(seg.axes),
                          seg.rest_direction, start, end, seg.limits))
    legs = tuple((SEGMENT_NAMES.index(f"{side} thigh"), SEGMENT_NAMES.index(f"{side} shank"))
                 for side in ("right", "left"))
    return Chain(tuple(links), (0, 1, 2), legs)


@lru_cache(maxsize=8)
def _surface_samples(body: SimpleDummy, dims: tuple, per_segment: int) -> torch.Tensor:
    import numpy as np

    from torchcap.bodies.simple.meshes import even_surface_samples, solid_meshes

    out = []
    for j, mesh in enumerate(solid_meshes(body, sections=32)):
        pts = even_surface_samples(mesh, per_segment * 4, seed=j)
        idx = np.linspace(0, len(pts) - 1, per_segment).round().astype(int)
        out.append(torch.tensor(pts[idx], dtype=torch.float64))
    return torch.stack(out)
