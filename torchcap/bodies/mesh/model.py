"""The realistic dummy of the paper's section 4.4: 15 segments on spherical joints, one closed triangle mesh.

World frame as in :mod:`torchcap.bodies.simple.model` (metres, z up; the rest pose faces +x, its left is +y).
The tree is rooted in the pelvis; trunk and thighs hang from the pelvis, head and upper arms
from the trunk. Degrees of freedom, in parameter order (32 with the root's position)::

    index  parameters                       segment          axes (in the parent's frame)   limits (rad)
    0-2    root x, y, z (m)                 pelvis position
    3-5    pelvis heading, tilt, roll       pelvis           z, y, x                        +-8 pi, +-0.6, +-0.5
    6-8    trunk flexion, side bend, twist  trunk            y, x, z                        -0.5..1.6, +-0.6, +-0.8
    9-11   head flexion, side, turn         head (and neck)  y, x, z                        -0.6..0.8, +-0.5, +-1.2
    12-14  right upper arm y, x, z          right upper arm  y (swing), x (abduction), z    -3..1, -2.8..0.1, +-1.5
    15-17  left upper arm y, x, z           left upper arm   y, x, z                        -3..1, -0.1..2.8, +-1.5
    18-19  right elbow, forearm twist       right forearm    y (negative flexes), z         -2.6..0, +-1.5
    20-21  left elbow, forearm twist        left forearm     y, z                           -2.6..0, +-1.5
    (hands are rigid with the forearms)     right/left hand
    22-24  right thigh y, x, z              right thigh      y (negative: forward), x, z    -2.2..0.6, -0.8..0.3, +-0.8
    25-27  left thigh y, x, z               left thigh       y, x, z                        -2.2..0.6, -0.3..0.8, +-0.8
    28     right knee                       right shank      y (positive flexes)            0..2.5
    29     left knee                        left shank       y                              0..2.5
    30     right ankle                      right foot       y                              -0.6..0.6
    31     left ankle                       left foot        y                              -0.6..0.6

The surface is the union of one solid per segment (capsules, ellipsoids, a box per foot)
in the rest pose, computed with manifold3d (through trimesh): one closed, manifold triangle
mesh. The union depends on manifold3d's version (3.5.5 and 4.0.0 triangulate it differently:
3328 against 3126 triangles, and every fit moves), so it is computed once and shipped with the
package (``torchcap/data/mesh_dummy_surface.npz``, :func:`write_surface`): the dummy is the same
body on every machine, whatever is installed. Skinning is *rigid*: every vertex is bound to the
segment whose solid's mesh is nearest to it in the rest pose (seam vertices, on two solids, to
the parent) and moves with that segment. The mesh therefore stays closed
in every posture (its topology never changes); near bent joints triangles stretch and may
overlap, which the true volume (:meth:`MeshDummy.volume`) counts once only where they do not.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from functools import cached_property, lru_cache
from pathlib import Path

import numpy as np
import torch
from torch.autograd.function import once_differentiable

from torchcap.bodies.base import Body
from torchcap.bodies.shape import ShapeLayout
from torchcap.rotations import axis_rotation

N_PARAMS = 32
DTYPE = torch.float64
HEIGHT = 1.80
#: Spacing and reach (m) of the per-segment distance lattices (:mod:`torchcap.bodies.mesh.distances`).
FIELD_SPACING, FIELD_MARGIN = 0.015, 0.12
#: The rest surface shipped with the package (:func:`write_surface` made it; :func:`load_surface` reads it).
SURFACE_FILE = Path(__file__).parent / "data" / "mesh_dummy_surface.npz"


@dataclass(frozen=True)
class MeshSegment:
    """One segment: its parent, the rest position of its joint, the end of its axis, and its joint's axes."""

    name: str
    parent: int
    joint: tuple[float, float, float]
    end: tuple[float, float, float]
    axes: str
    limits: tuple[tuple[float, float], ...]


_H = 8 * math.pi
SEGMENTS: tuple[MeshSegment, ...] = (
    MeshSegment("pelvis", -1, (0.0, 0.0, 0.95), (0.0, 0.0, 1.02), "zyx", ((-_H, _H), (-0.6, 0.6), (-0.5, 0.5))),
    MeshSegment("trunk", 0, (0.0, 0.0, 1.02), (0.0, 0.0, 1.46), "yxz", ((-0.5, 1.6), (-0.6, 0.6), (-0.8, 0.8))),
    MeshSegment("head", 1, (0.0, 0.0, 1.46), (0.0, 0.0, 1.80), "yxz", ((-0.6, 0.8), (-0.5, 0.5), (-1.2, 1.2))),
    MeshSegment("right upper arm", 1, (0.0, -0.20, 1.42), (0.0, -0.21, 1.12), "yxz",
                ((-3.0, 1.0), (-2.8, 0.1), (-1.5, 1.5))),
    MeshSegment("left upper arm", 1, (0.0, 0.20, 1.42), (0.0, 0.21, 1.12), "yxz",
                ((-3.0, 1.0), (-0.1, 2.8), (-1.5, 1.5))),
    MeshSegment("right forearm", 3, (0.0, -0.21, 1.12), (0.0, -0.21, 0.87), "yz", ((-2.6, 0.0), (-1.5, 1.5))),
    MeshSegment("left forearm", 4, (0.0, 0.21, 1.12), (0.0, 0.21, 0.87), "yz", ((-2.6, 0.0), (-1.5, 1.5))),
    MeshSegment("right hand", 5, (0.0, -0.21, 0.87), (0.0, -0.21, 0.70), "", ()),
    MeshSegment("left hand", 6, (0.0, 0.21, 0.87), (0.0, 0.21, 0.70), "", ()),
    MeshSegment("right thigh", 0, (0.0, -0.095, 0.92), (0.0, -0.095, 0.50), "yxz",
                ((-2.2, 0.6), (-0.8, 0.3), (-0.8, 0.8))),
    MeshSegment("left thigh", 0, (0.0, 0.095, 0.92), (0.0, 0.095, 0.50), "yxz",
                ((-2.2, 0.6), (-0.3, 0.8), (-0.8, 0.8))),
    MeshSegment("right shank", 9, (0.0, -0.095, 0.50), (0.0, -0.095, 0.085), "y", ((0.0, 2.5),)),
    MeshSegment("left shank", 10, (0.0, 0.095, 0.50), (0.0, 0.095, 0.085), "y", ((0.0, 2.5),)),
    MeshSegment("right foot", 11, (0.0, -0.095, 0.085), (0.20, -0.095, 0.02), "y", ((-0.6, 0.6),)),
    MeshSegment("left foot", 12, (0.0, 0.095, 0.085), (0.20, 0.095, 0.02), "y", ((-0.6, 0.6),)),
)
SEGMENT_NAMES = tuple(s.name for s in SEGMENTS)
N_SEGMENTS = len(SEGMENTS)


def _param_slices() -> list[slice]:
    out, k = [], 3
    for seg in SEGMENTS:
        out.append(slice(k, k + len(seg.axes)))
        k += len(seg.axes)
    assert k == N_PARAMS
    return out


PARAM_SLICES = _param_slices()


def _kinematic_tables():
    """Constant tables of the vectorised forward kinematics: the cross-product matrix ``K`` of each joint
    parameter's axis (and ``K^2``), which parameter is each segment's first/second/third axis (-1: none),
    each segment's parent, and the segments grouped by depth in the tree."""
    unit = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}
    ks = []
    slots = torch.full((3, N_SEGMENTS), -1, dtype=torch.long)
    for j, seg in enumerate(SEGMENTS):
        for k, axis in enumerate(seg.axes):
            x, y, z = unit[axis]
            ks.append([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
            slots[k, j] = PARAM_SLICES[j].start + k - 3
    k_mat = torch.tensor(ks, dtype=DTYPE)
    parents = torch.tensor([s.parent for s in SEGMENTS])
    depth = []
    for seg in SEGMENTS:
        depth.append(0 if seg.parent < 0 else depth[seg.parent] + 1)
    levels = [torch.tensor([j for j, d in enumerate(depth) if d == level]) for level in range(max(depth) + 1)]
    # the forward kinematics' own layout: one extra, zero axis (its rotation is the identity) for missing slots,
    # and each segment's parent as a position in the segments listed level by level
    k_mat = torch.cat([k_mat, torch.zeros(1, 3, 3, dtype=DTYPE)])
    slots = torch.where(slots >= 0, slots, len(ks))
    order = torch.cat(levels)
    place = torch.empty_like(order)
    place[order] = torch.arange(len(order))
    level_parents = [place[parents[level]] for level in levels]
    return k_mat, k_mat @ k_mat, slots, parents, levels, level_parents, place


_AXIS_K, _AXIS_K2, _AXIS_SLOT, _PARENTS, _LEVELS, _LEVEL_PARENTS, _PLACE = _kinematic_tables()
_LEVEL_SIZES = [len(level) for level in _LEVELS]
#: each level's segments' parents as positions in the level above (all of a segment's children are one level down)
_LEVEL_UP = [None] + [parents - sum(_LEVEL_SIZES[:n - 1]) for n, parents in enumerate(_LEVEL_PARENTS) if n]
_LEVEL_ORDER = torch.cat(_LEVELS)  # the segments level by level


def parameter_names() -> list[str]:
    """Column names of the mesh dummy's 32 posture parameters, in layout order (``<segment>_<axis>``)."""
    names = ["root_x", "root_y", "root_z"]
    for seg in SEGMENTS:
        names += [f"{seg.name.replace(' ', '_')}_{axis}" for axis in seg.axes]
    return names


@dataclass
class MeshSkeleton:
    """Forward kinematics of ``B`` postures: joint positions, segment rotations and axis end points."""

    joints: torch.Tensor  # (B, 15, 3) world position of each segment's joint (its axis start)
    rotations: torch.Tensor  # (B, 15, 3, 3) world rotation of each segment (identity at rest)
    ends: torch.Tensor  # (B, 15, 3) world end of each segment's axis

    @property
    def starts(self) -> torch.Tensor:
        """``(B, 15, 3)`` axis starts (the joints), as :class:`torchcap.bodies.simple.model.Skeleton` names them."""
        return self.joints

    @property
    def frames(self) -> torch.Tensor:
        """``(B, 15, 3, 3)`` segment frames: local coordinates ``R^T (x - joint)`` are rest position minus rest
        joint."""
        return self.rotations


def _kinematics(poses: torch.Tensor, offsets: torch.Tensor, arms: torch.Tensor):
    """Forward kinematics of ``(B, 32)`` postures (:meth:`MeshDummy.forward`): joints ``(B, 15, 3)``, rotations
    ``(B, 15, 3, 3)`` and axis ends ``(B, 15, 3)`` in segment order, and the intermediate values the gradient
    needs. ``offsets`` ``(15, 3)``: each joint's rest position from its parent's; ``arms`` ``(15, 3)``: each
    axis end's from its joint."""
    dtype = poses.dtype
    b = poses.shape[0]
    k, k2 = _AXIS_K.to(dtype), _AXIS_K2.to(dtype)  # (30, 3, 3), the last zero
    angles = torch.cat([poses[:, 3:], poses.new_zeros(b, 1)], 1)  # (B, 30)
    sin, cos = torch.sin(angles), torch.cos(angles)
    joint_rot = torch.eye(3, dtype=dtype) + sin[..., None, None] * k + (1 - cos)[..., None, None] * k2
    axes = [joint_rot.index_select(1, _AXIS_SLOT[slot]) for slot in range(3)]  # each segment's 1st, 2nd, 3rd
    first_two = axes[0] @ axes[1]
    local = first_two @ axes[2]  # (B, 15, 3, 3)
    rot, pos, parent_rots, locals_ = [local[:, :1]], [poses[:, None, 0:3]], [], []  # level by level
    for level, parents in zip(_LEVELS[1:], _LEVEL_PARENTS[1:]):
        parent_rot = torch.cat(rot, 1).index_select(1, parents)  # (B, L, 3, 3)
        parent_pos = torch.cat(pos, 1).index_select(1, parents)
        own = local.index_select(1, level)
        rot.append(parent_rot @ own)
        pos.append(parent_pos + (parent_rot @ offsets[level][None, :, :, None])[..., 0])
        parent_rots.append(parent_rot)
        locals_.append(own)
    rotations = torch.cat(rot, 1).index_select(1, _PLACE)  # (B, 15, 3, 3) in segment order
    joints = torch.cat(pos, 1).index_select(1, _PLACE)  # (B, 15, 3)
    ends = joints + (rotations @ arms[None, :, :, None])[..., 0]
    return joints, rotations, ends, (sin, cos, axes, first_two, parent_rots, locals_)


def _bmm_grads(a: torch.Tensor, b: torch.Tensor, grad: torch.Tensor):
    """The gradients of ``a @ b`` (``(..., 3, 3)`` each, equal shapes) as autograd computes them: through
    ``bmm`` of the flattened batches, ``grad b^T`` and ``a^T grad``."""
    shape = a.shape
    a, b, grad = a.reshape(-1, 3, 3), b.reshape(-1, 3, 3), grad.reshape(-1, 3, 3)
    return grad.bmm(b.transpose(1, 2)).view(shape), a.transpose(1, 2).bmm(grad).view(shape)


class _Kinematics(torch.autograd.Function):
    """:func:`_kinematics` with its gradient written out, operation by operation as autograd would run it on
    :func:`_kinematics` (the test compares the two bit for bit); only ``poses`` gets a gradient."""

    @staticmethod
    def forward(ctx, poses, offsets, arms):
        joints, rotations, ends, saved = _kinematics(poses, offsets, arms)
        sin, cos, axes, first_two, parent_rots, locals_ = saved
        level_offsets = [offsets[level] for level in _LEVELS[1:]]
        ctx.save_for_backward(sin, cos, *axes, first_two, arms, *parent_rots, *locals_, *level_offsets)
        return joints, rotations, ends

    @staticmethod
    @once_differentiable  # (its operations run on saved values: a second derivative would be wrong)
    def backward(ctx, g_joints, g_rotations, g_ends):
        sin, cos, a0, a1, a2, first_two, arms, *rest = ctx.saved_tensors
        depth = len(_LEVELS) - 1
        parent_rots, locals_, level_offsets = rest[:depth], rest[depth:2 * depth], rest[2 * depth:]
        b, dtype = sin.shape[0], sin.dtype
        if g_joints is None:
            g_joints = torch.zeros(b, N_SEGMENTS, 3, dtype=dtype)
        if g_rotations is None:
            g_rotations = torch.zeros(b, N_SEGMENTS, 3, 3, dtype=dtype)
        if g_ends is not None:  # ends = joints + R arms
            g_joints = g_joints + g_ends
            g_rotations = g_rotations + g_ends[..., :, None] * arms[None, :, None, :]
        # back to level order (the outputs were a permutation of the levels' concatenation)
        g_rot = list(g_rotations.index_select(1, _LEVEL_ORDER).split(_LEVEL_SIZES, 1))
        g_pos = list(g_joints.index_select(1, _LEVEL_ORDER).split(_LEVEL_SIZES, 1))
        g_local = [None] * (depth + 1)  # level by level
        for n in range(depth, 0, -1):  # deepest level first: a level's gradients are complete before use
            from_rot, g_local[n] = _bmm_grads(parent_rots[n - 1], locals_[n - 1], g_rot[n])
            from_pos = g_pos[n][..., :, None] * level_offsets[n - 1][None, :, None, :]
            # (autograd also adds the zero gradients of the concatenation's other levels: adding 0 changes nothing)
            up, size = _LEVEL_UP[n], _LEVEL_SIZES[n - 1]
            g_rot[n - 1] = g_rot[n - 1] + torch.zeros(b, size, 3, 3, dtype=dtype).index_add_(1, up, from_rot + from_pos)
            g_pos[n - 1] = g_pos[n - 1] + torch.zeros(b, size, 3, dtype=dtype).index_add_(1, up, g_pos[n])
        g_local[0] = g_rot[0]
        g_local = torch.cat(g_local, 1).index_select(1, _PLACE)  # (B, 15, 3, 3) in segment order
        g_first_two, g_a2 = _bmm_grads(first_two, a2, g_local)
        g_a0, g_a1 = _bmm_grads(a0, a1, g_first_two)
        g_joint_rot = torch.zeros(b, _AXIS_K.shape[0], 3, 3, dtype=dtype)  # every real axis is used once
        for slot, g_axis in enumerate((g_a0, g_a1, g_a2)):
            g_joint_rot.index_add_(1, _AXIS_SLOT[slot], g_axis)
        k, k2 = _AXIS_K.to(dtype), _AXIS_K2.to(dtype)
        g_sin = (g_joint_rot * k).sum_to_size(b, k.shape[0], 1, 1)[..., 0, 0]
        g_cos = -(g_joint_rot * k2).sum_to_size(b, k.shape[0], 1, 1)[..., 0, 0]
        g_angles = g_sin * cos + g_cos * -sin
        g_poses = torch.cat([g_pos[0][:, 0], g_angles[:, :-1]], 1)
        return g_poses, None, None


#: A capture's first frame is also fitted from the standing posture with both elbows (parameters 18 and 20)
#: flexed by this angle: from straight arms the forearms can fold two ways (the upper arm's twist turns the
#: elbow's plane).
FIRST_ELBOWS, FIRST_ELBOW_FLEX = (18, 20), -1.2


class MeshDummy(Body):
    """The 15-segment mesh dummy, 1.80 m tall; ``dummy(poses (B, 32))`` gives :class:`MeshSkeleton`."""

    name = "mesh"
    segment_names = SEGMENT_NAMES
    error_columns = ("posture_error_mm", "vertex_error_mm")
    error_column = "vertex_error_mm"
    error_description = ("Errors are the paper's vertex error for this body (section 4.4: the mean distance between "
                         "corresponding vertices of the true and recovered meshes), in mm; the posture error over its "
                         "segment axes (section 4.2) is given beside it. ")

    def __init__(self, shape: torch.Tensor | None = None) -> None:
        """``shape``: ``(S,)`` dimensions (m) in :data:`SHAPE`'s order (None: the nominal dummy): each segment's
        surface and the joints it carries are scaled about its joint, along its axis by its length's ratio and
        across it by its width's (:func:`segment_scales`)."""
        self.rest_joints = torch.tensor([s.joint for s in SEGMENTS], dtype=DTYPE)  # (15, 3)
        self.rest_ends = torch.tensor([s.end for s in SEGMENTS], dtype=DTYPE)
        self._shape = SHAPE.nominal_tensor() if shape is None else torch.as_tensor(shape, dtype=DTYPE).clone()
        self._scales = None
        self._skeleton_of: torch.Tensor | None = None  # the shape whose skeleton a dressed dummy keeps
        if shape is not None and not torch.equal(self._shape, SHAPE.nominal_tensor()):
            if self._shape.shape != (SHAPE.size,):
                raise ValueError(f"a mesh dummy's shape has {SHAPE.size} dimensions, got {tuple(self._shape.shape)}")
            self._scales = segment_scales(self._shape)
            self.rest_joints, self.rest_ends = _scaled_skeleton(self._scales)
        lower, upper = [-10.0, -10.0, 0.0], [10.0, 10.0, 3.0]
        for seg in SEGMENTS:
            lower += [lo for lo, _ in seg.limits]
            upper += [hi for _, hi in seg.limits]
        self.lower_limits = torch.tensor(lower, dtype=DTYPE)
        self.upper_limits = torch.tensor(upper, dtype=DTYPE)
        self.lengths = (self.rest_ends - self.rest_joints).norm(dim=-1)  # (15,)

    # --- shape ----------------------------------------------------------------------------
    @property
    def shape(self) -> torch.Tensor:
        """``(S,)`` this dummy's dimensions (m), in :data:`SHAPE`'s order."""
        return self._shape

    def with_shape(self, shape: torch.Tensor) -> MeshDummy:
        return MeshDummy(shape)

    def dressed(self, shape: torch.Tensor) -> MeshDummy:
        """The surface of ``shape`` (this dummy's lengths, other widths) on this dummy's skeleton: the trunk's
        width scales the shoulders and neck it carries apart, which clothes do not."""
        if not torch.equal(torch.as_tensor(shape, dtype=DTYPE)[_LENGTHS], self._shape[_LENGTHS]):
            raise ValueError("a dressed dummy keeps its lengths: only widths may differ")
        out = MeshDummy(shape)
        out.rest_joints, out.rest_ends, out.lengths = self.rest_joints, self.rest_ends, self.lengths
        out._skeleton_of = self._shape
        return out

    # --- postures -------------------------------------------------------------------------
    def parameter_names(self) -> list[str]:
        return parameter_names()

    def standing_pose(self, position_xy=(0.0, 0.0), heading: float = 0.0) -> torch.Tensor:
        """The rest posture ``(32,)``: upright, arms hanging, feet flat on the floor."""
        pose = torch.zeros(N_PARAMS, dtype=DTYPE)
        pose[0], pose[1], pose[2] = float(position_xy[0]), float(position_xy[1]), float(self.rest_joints[0, 2])
        pose[3] = heading
        return pose

    # --- kinematics ------------------------------------------------------------------------
    def forward(self, poses: torch.Tensor) -> MeshSkeleton:
        """Batched forward kinematics of ``(B, 32)`` postures.

        All 29 joint rotations are built at once (``I + sin(a) K + (1 - cos(a)) K^2`` about fixed axes, and an
        identity for a segment's missing axes), multiplied into each segment's local rotation, then composed
        down the tree one depth level at a time (see :func:`forward_reference` for the segment-by-segment
        version). Its gradient is written out (:class:`_Kinematics`): the same operations autograd would run
        on :meth:`forward_autograd`, with the same values, without building its graph at every step.
        """
        joints, rotations, ends = _Kinematics.apply(poses, *self._rest_offsets(poses.dtype))
        return MeshSkeleton(joints, rotations, ends)

    def forward_autograd(self, poses: torch.Tensor) -> MeshSkeleton:
        """:meth:`forward` differentiated by autograd (the reference for its written-out gradient)."""
        joints, rotations, ends, _ = _kinematics(poses, *self._rest_offsets(poses.dtype))
        return MeshSkeleton(joints, rotations, ends)

    def _rest_offsets(self, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
        """``(15, 3)`` each joint's rest position from its parent's (unused for the root), and ``(15, 3)`` each
        axis end's from its joint."""
        joints_rest = self.rest_joints.to(dtype)
        return joints_rest - joints_rest[_PARENTS.clamp_min(0)], self.rest_ends.to(dtype) - joints_rest

    def forward_reference(self, poses: torch.Tensor) -> MeshSkeleton:
        """Forward kinematics segment by segment, one axis rotation at a time (the slow, obvious version)."""
        dtype = poses.dtype
        b = poses.shape[0]
        eye = torch.eye(3, dtype=dtype).expand(b, 3, 3)
        joints_rest = self.rest_joints.to(dtype)
        ends_rest = self.rest_ends.to(dtype)
        rot, pos = [], []
        for j, seg in enumerate(SEGMENTS):
            local = eye
            for k, axis in enumerate(seg.axes):
                local = local @ axis_rotation(axis, poses[:, PARAM_SLICES[j].start + k])
            if seg.parent < 0:
                rot.append(local)
                pos.append(poses[:, 0:3])
            else:
                parent_rot, parent_pos = rot[seg.parent], pos[seg.parent]
                offset = joints_rest[j] - joints_rest[seg.parent]
                rot.append(parent_rot @ local)
                pos.append(parent_pos + parent_rot @ offset)
        rotations = torch.stack(rot, 1)
        joints = torch.stack(pos, 1)
        ends = joints + (rotations @ (ends_rest - joints_rest)[None, :, :, None])[..., 0]
        return MeshSkeleton(joints, rotations, ends)

    # --- surface ---------------------------------------------------------------------------
    @cached_property
    def geometry(self) -> dict:
        """The rest surface, its skinning and its patch lattices (:mod:`torchcap.bodies.mesh.distances`), as tensors.

        The surface is the shipped one (:func:`load_surface`); the lattices are built from it once per machine
        and kept in the cache folder (:mod:`torchcap.cache`), keyed by the surface file and by the source of this
        module and of the distance lattices.
        """
        import inspect

        from torchcap import cache
        from torchcap.bodies.mesh import distances as mesh_distances

        # getmodule cannot be None here: MeshDummy's module is this one, loaded
        key = "".join([inspect.getsource(inspect.getmodule(MeshDummy)),  # type: ignore[arg-type]
                       inspect.getsource(mesh_distances),
                       hashlib.sha256(SURFACE_FILE.read_bytes()).hexdigest(), repr(FIELD_SPACING),
                       "" if self._scales is None else repr(self._shape.tolist()),
                       "" if self._skeleton_of is None else f"on {self._skeleton_of.tolist()!r}"])
        return cache.tensors("mesh-dummy", key, self._build_geometry)

    @cached_property
    def _surface(self) -> dict:
        """The rest surface: the shipped one (:func:`load_surface`), each vertex scaled about its segment's joint for
        another shape; ``vertices`` ``(V, 3)``, ``faces`` ``(F, 3)``, ``vertex_segments`` ``(V,)``."""
        surface = load_surface()
        vertices, faces, segments = surface["vertices"], surface["faces"], surface["vertex_segments"]
        if self._scales is not None:
            vertices = self._scale_local(vertices - _NOMINAL_JOINTS[segments], segments) + self.rest_joints[segments]
        return {"vertices": vertices, "faces": faces, "vertex_segments": segments}

    def _build_geometry(self) -> dict:
        from torchcap.bodies.mesh.distances import build_fields

        vertices, faces, segments = (self._surface[k] for k in ("vertices", "faces", "vertex_segments"))
        fields = build_fields(vertices, faces, segments, self.rest_joints, spacing=FIELD_SPACING, margin=FIELD_MARGIN)
        return {"vertices": vertices, "faces": faces, "vertex_segments": segments,
                **{f"fields.{k}": v for k, v in fields.tensors().items()}}

    def build_surface(self) -> dict:
        """The rest surface computed afresh with the installed manifold3d and trimesh: ``vertices`` ``(V, 3)``
        (float64), ``faces`` ``(F, 3)`` and ``vertex_segments`` ``(V,)`` (long). The dummy itself uses the shipped
        surface (:func:`load_surface`), which this made with the versions recorded in it."""
        mesh = self._union()
        vertices, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
        return {"vertices": torch.tensor(vertices, dtype=DTYPE), "faces": torch.tensor(faces, dtype=torch.long),
                "vertex_segments": _bind_vertices(vertices, self.solids)}

    def _union(self):
        import trimesh

        return trimesh.boolean.union([m for meshes in self.solids for m in meshes], engine="manifold")

    @cached_property
    def rest_mesh(self):
        """The closed rest-pose surface (``trimesh.Trimesh``), the union of the segments' solids."""
        import trimesh

        return trimesh.Trimesh(self.rest_vertices.numpy(), self.faces.numpy(), process=False)

    @cached_property
    def solids(self) -> list:
        """Per segment, the rest-pose solid meshes its surface is made of."""
        return [_solids(j) for j in range(N_SEGMENTS)]

    @property
    def faces(self) -> torch.Tensor:
        """``(F, 3)`` vertex indices of the surface's triangles (outward orientation)."""
        return self._surface["faces"]

    @property
    def rest_vertices(self) -> torch.Tensor:
        """``(V, 3)`` rest-pose vertex positions."""
        return self._surface["vertices"]

    @property
    def vertex_segments(self) -> torch.Tensor:
        """``(V,)`` the segment each vertex is bound to: the one whose solid's mesh is nearest in the rest pose.

        Vertices where two solids meet lie on both meshes; they are bound to the one nearer the root
        (the parent), so a limb's seam ring moves with the segment it hangs from.
        """
        return self._surface["vertex_segments"]

    @cached_property
    def fields(self):
        """The per-segment patch lattices (:class:`torchcap.bodies.mesh.distances.PatchFields`)."""
        from torchcap.bodies.mesh.distances import PatchFields

        return PatchFields.from_tensors({k[len("fields."):]: v for k, v in self.geometry.items()
                                         if k.startswith("fields.")})

    @cached_property
    def patch_triangles(self) -> torch.Tensor:
        """``(F, 3, 3)`` every face in the rest frame of its patch's segment (:mod:`torchcap.bodies.mesh.distances`)."""
        from torchcap.bodies.mesh.distances import patch_triangles

        return patch_triangles(self.rest_vertices, self.faces, self.fields.face_segments, self.rest_joints)

    @cached_property
    def patch_table(self) -> torch.Tensor:
        """``(15, F)`` :func:`torchcap.bodies.mesh.distances.face_table` of :attr:`patch_triangles` (for the
        distance kernels)."""
        from torchcap.bodies.mesh.distances import face_table

        return face_table(self.patch_triangles)

    def posed_patches(self, poses: torch.Tensor) -> torch.Tensor:
        """``(B, F, 3, 3)`` every face moved rigidly with its patch's segment: the surface the fit measures
        distances to (the skinned surface except at seam triangles, whose vertices follow two segments)."""
        sk = self.forward(poses)
        seg = self.fields.face_segments
        tri = self.patch_triangles.to(poses.dtype)
        return torch.einsum("bfij,fkj->bfki", sk.rotations[:, seg], tri) + sk.joints[:, seg, None]

    def surface_samples(self, per_segment: int) -> torch.Tensor:
        """``(15, M, 3)`` points spread evenly by area over each segment's patch, in its local frame (deterministic;
        for another shape, the nominal's scaled with their segments: on its surface, a little less even)."""
        samples = _patch_samples(MeshDummy() if self._scales is not None else self, per_segment).clone()
        if self._scales is None:
            return samples
        segments = torch.arange(N_SEGMENTS)[:, None].expand(samples.shape[:2])
        return self._scale_local(samples.reshape(-1, 3), segments.reshape(-1)).reshape(samples.shape)

    def _scale_local(self, local: torch.Tensor, segments: torch.Tensor) -> torch.Tensor:
        """Rest-frame offsets ``(N, 3)`` from their segments' joints ``(N,)`` scaled as this shape scales them."""
        assert self._scales is not None
        return (self._scales[segments] @ local[..., None])[..., 0]

    @cached_property
    def axis_radii(self) -> torch.Tensor:
        """``(15,)`` mean distance (m) of each segment's vertices from its axis in the rest pose."""
        v, seg = self.rest_vertices, self.vertex_segments
        a, b = self.rest_joints[seg], self.rest_ends[seg]
        e = b - a
        t = (((v - a) * e).sum(-1) / (e * e).sum(-1)).clamp(0, 1)
        d = (v - a - t[:, None] * e).norm(dim=-1)
        return torch.zeros(N_SEGMENTS, dtype=DTYPE).index_add(0, seg, d) / torch.bincount(seg, minlength=N_SEGMENTS)

    def vertices(self, poses: torch.Tensor) -> torch.Tensor:
        """Posed surface vertices ``(B, V, 3)`` of ``(B, 32)`` postures (rigid skinning)."""
        return self.skin(self.forward(poses))

    def skin(self, sk: MeshSkeleton) -> torch.Tensor:
        """Posed vertices ``(B, V, 3)`` of a skeleton."""
        dtype = sk.joints.dtype
        seg = self.vertex_segments
        local = (self.rest_vertices.to(dtype) - self.rest_joints.to(dtype)[seg])  # (V, 3)
        return (sk.rotations[:, seg] @ local[None, :, :, None])[..., 0] + sk.joints[:, seg]

    # --- the Body interface's rest --------------------------------------------------------------
    def render(self, poses: torch.Tensor, rigs) -> torch.Tensor:
        from torchcap.bodies.mesh.render import render_dummy

        return render_dummy(self, poses, rigs)

    def true_volume(self, poses: torch.Tensor) -> torch.Tensor:
        return self.volume(poses)

    def posed_mesh(self, pose: torch.Tensor):
        import trimesh

        return trimesh.Trimesh(self.vertices(pose[None])[0].numpy(), self.faces.numpy(), process=False)

    def motion_names(self) -> tuple[str, ...]:
        from torchcap.bodies.mesh.motions import MOTIONS

        return tuple(MOTIONS)

    def motion(self, name: str) -> torch.Tensor:
        from torchcap.bodies.mesh.motions import motion

        return motion(name, self)

    def hull_distance(self, points, rows, homog, slots):
        from torchcap.bodies.mesh.hull_distance import MeshHullDistance

        return MeshHullDistance(self, points, rows, homog, slots)

    def lowest_point(self, poses: torch.Tensor) -> torch.Tensor:
        return self.vertices(poses)[..., 2].amin(-1)

    @property
    def chain(self):
        return _chain()

    @property
    def limbs(self):
        from torchcap.bodies.limbs import humanoid_limbs

        return humanoid_limbs(self.parameter_names(), self.segment_names)

    def first_frame_starts(self, start: torch.Tensor) -> list[torch.Tensor]:
        bent = start.clone()
        bent[:, list(FIRST_ELBOWS)] = FIRST_ELBOW_FLEX
        return [self.clamp(bent)]

    def errors(self, true_poses: torch.Tensor, fitted_poses: torch.Tensor, fitted_body=None) -> dict[str, torch.Tensor]:
        return {"posture_error_mm": self.posture_error(true_poses, fitted_poses, fitted_body),
                "vertex_error_mm": vertex_error(self, true_poses, fitted_poses, fitted_body)}

    def volume(self, poses: torch.Tensor) -> torch.Tensor:
        """``(B,)`` volume (m^3) enclosed by the posed surface (divergence theorem over the closed mesh)."""
        v = self.vertices(poses.to(DTYPE))
        f = self.faces
        a, b, c = v[:, f[:, 0]], v[:, f[:, 1]], v[:, f[:, 2]]
        return (a * torch.cross(b, c, dim=-1)).sum((-1, -2)) / 6.0


#: the landmarks each segment's axis follows in a recorded clip, and how its twist is set (torchcap.bodies.chain)
_LANDMARKS = {"pelvis": ("root", "spine", "left"), "trunk": ("spine", "neck", "left"), "head": ("neck", "head", None)}
for _side, _s in (("right", "r"), ("left", "l")):
    _LANDMARKS.update({f"{_side} upper arm": (f"shoulder_{_s}", f"elbow_{_s}", "bend"),
                       f"{_side} forearm": (f"elbow_{_s}", f"wrist_{_s}", None),
                       f"{_side} thigh": (f"hip_{_s}", f"knee_{_s}", "bend"),
                       f"{_side} shank": (f"knee_{_s}", f"ankle_{_s}", None),
                       f"{_side} foot": (f"ankle_{_s}", f"toe_{_s}", None)})
_PAIRS = {"pelvis": (("hip_l", "hip_r"),), "trunk": (("shoulder_l", "shoulder_r"),)}


@lru_cache(maxsize=1)
def _chain():
    from torchcap.bodies.chain import Chain, Link

    links = []
    for j, seg in enumerate(SEGMENTS):
        start, end, twist = _LANDMARKS.get(seg.name, (None, None, None))
        rest = np.subtract(seg.end, seg.joint)
        rest = tuple(float(c) for c in rest / np.linalg.norm(rest))
        params = tuple(range(PARAM_SLICES[j].start, PARAM_SLICES[j].stop))
        links.append(Link(j, seg.parent, params, seg.axes, rest, start, end, seg.limits, twist,
                          _PAIRS.get(seg.name, ()), from_rest=seg.name.endswith("foot")))
    legs = tuple((SEGMENT_NAMES.index(f"{side} thigh"), SEGMENT_NAMES.index(f"{side} shank"))
                 for side in ("right", "left"))
    return Chain(tuple(links), (0, 1, 2), legs)


def load_surface(path: str | Path = SURFACE_FILE) -> dict:
    """The shipped rest surface (:meth:`MeshDummy.build_surface`'s keys, as tensors), the patch samples
    ``samples_<count>`` ``(15, count, 3)`` of the counts in ``SHIPPED_SAMPLES``, and the ``manifold3d`` and
    ``trimesh`` versions that computed them (strings)."""
    if not Path(path).is_file():
        from torchcap.errors import TorchcapError

        raise TorchcapError(f"the mesh dummy's surface file {path} is missing (it ships with torchcap: reinstall it, "
                            "or remake the file with torchcap.bodies.mesh.model.write_surface)")
    with np.load(path, allow_pickle=False) as data:
        out = {"vertices": torch.from_numpy(data["vertices"].astype(np.float64)),
               "faces": torch.from_numpy(data["faces"].astype(np.int64)),
               "vertex_segments": torch.from_numpy(data["vertex_segments"].astype(np.int64)),
               "manifold3d": str(data["manifold3d"]), "trimesh": str(data["trimesh"])}
        out.update({k: torch.from_numpy(data[k].astype(np.float64)) for k in data.files if k.startswith("samples_")})
    return out


def write_surface(path: str | Path = SURFACE_FILE) -> dict:
    """Compute the rest surface with the installed manifold3d and trimesh (:meth:`MeshDummy.build_surface`) and
    its patch samples (:func:`_sample_patches`, the counts in ``SHIPPED_SAMPLES``), and write them to ``path`` with
    those versions; returns what was written. Changing the shipped file changes the dummy, and so every mesh
    result: ``python -c "from torchcap.bodies.mesh.model import write_surface; write_surface()"`` with
    ``manifold3d==3.5.5`` and ``trimesh==5.2.5`` remakes the shipped arrays bit for bit."""
    import importlib.metadata

    dummy = MeshDummy()
    surface = dummy.build_surface()
    samples = {f"samples_{n}": _sample_patches(surface, dummy.rest_joints, n) for n in SHIPPED_SAMPLES}
    versions = {name: importlib.metadata.version(name) for name in ("manifold3d", "trimesh")}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as out:
        arrays = {"vertices": surface["vertices"].numpy(), "faces": surface["faces"].numpy().astype(np.int32),
                  "vertex_segments": surface["vertex_segments"].numpy().astype(np.int8),
                  **{k: v.numpy() for k, v in samples.items()}, **{k: np.array(v) for k, v in versions.items()}}
        np.savez_compressed(out, **arrays)
    return {**surface, **samples, **versions}


def _bind_vertices(v: np.ndarray, solids: list) -> torch.Tensor:
    """``(V,)`` the segment of each vertex: the one whose solid's mesh is nearest (ties to the parent)."""
    import trimesh

    dist = np.full((N_SEGMENTS, len(v)), np.inf)
    for j, meshes in enumerate(solids):
        for solid in meshes:
            tri = np.asarray(solid.triangles)  # (F, 3, 3)
            for start in range(0, len(v), 256):
                pts = v[start:start + 256]
                pairs_p = np.repeat(pts, len(tri), axis=0)
                pairs_t = np.tile(tri, (len(pts), 1, 1))
                closest = trimesh.triangles.closest_point(pairs_t, pairs_p)
                d = np.linalg.norm(closest - pairs_p, axis=1).reshape(len(pts), len(tri)).min(1)
                dist[j, start:start + 256] = np.minimum(dist[j, start:start + 256], d)
    near = dist <= dist.min(0, keepdims=True) + 1e-7  # segments are numbered parents first
    return torch.from_numpy(near.argmax(0).astype(np.int64))


_SAMPLES: dict = {}
#: Sample counts per segment whose :func:`_patch_samples` are shipped in the surface file (the fit's default).
SHIPPED_SAMPLES = (48,)


def _patch_samples(dummy: MeshDummy, per_segment: int) -> torch.Tensor:
    """Area-even samples of every patch (cached per count): ``(15, M, 3)`` local; the shipped ones for the counts
    in ``SHIPPED_SAMPLES`` (trimesh's sampler may change between its versions), else trimesh's."""
    if per_segment not in _SAMPLES:
        shipped = load_surface().get(f"samples_{per_segment}")
        if shipped is None:
            shipped = _sample_patches(dummy.geometry, dummy.rest_joints, per_segment)
        _SAMPLES[per_segment] = shipped
    return _SAMPLES[per_segment]


def _sample_patches(surface: dict, rest_joints: torch.Tensor, per_segment: int) -> torch.Tensor:
    """:func:`_patch_samples` of a rest surface (``vertices``, ``faces`` and ``vertex_segments``, as
    :meth:`MeshDummy.build_surface` returns them), computed with trimesh's even sampler (seeded per segment)."""
    import trimesh

    from torchcap.bodies.mesh.distances import face_segments
    from torchcap.bodies.simple.meshes import even_surface_samples

    vertices, all_faces = surface["vertices"], surface["faces"]
    fseg = face_segments(all_faces, surface["vertex_segments"])
    out = []
    for j in range(N_SEGMENTS):
        faces = all_faces[fseg == j].numpy()
        patch = trimesh.Trimesh(vertices.numpy() - rest_joints[j].numpy(), faces, process=False)
        pts = even_surface_samples(patch, per_segment * 4, seed=j)
        if len(pts) < per_segment:
            pts, _ = trimesh.sample.sample_surface(patch, per_segment * 4, seed=j)
        idx = np.linspace(0, len(pts) - 1, per_segment).round().astype(int)
        out.append(torch.tensor(pts[idx], dtype=DTYPE))
    return torch.stack(out)


def _capsule(a, b, radius):
    """A capsule mesh from ``a`` to ``b``."""
    import trimesh

    a, b = np.asarray(a, float), np.asarray(b, float)
    axis = b - a
    length = float(np.linalg.norm(axis))
    mesh = trimesh.creation.capsule(height=length, radius=radius, count=[16, 10])
    # trimesh's capsule is centred on the origin, along z, with its sphere centres at +-height / 2
    rot = trimesh.geometry.align_vectors([0, 0, 1], axis / length)
    mesh.apply_transform(rot)
    mesh.apply_translation(0.5 * (a + b))
    return mesh


def _ellipsoid(centre, semi):
    """An ellipsoid mesh."""
    import trimesh

    centre, semi = np.asarray(centre, float), np.asarray(semi, float)
    mesh = trimesh.creation.icosphere(subdivisions=2)
    mesh.apply_scale(semi)
    mesh.apply_translation(centre)
    return mesh


def _box(lo, hi):
    """A box mesh."""
    import trimesh

    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    mesh = trimesh.creation.box(extents=hi - lo)
    mesh.apply_translation(0.5 * (lo + hi))
    return mesh


def _solids(j: int) -> list:
    """The rest-pose solid meshes of segment ``j``."""
    seg = SEGMENTS[j]
    name, (jx, jy, jz), (ex, ey, ez) = seg.name, seg.joint, seg.end
    if name == "pelvis":
        return [_ellipsoid((0.0, 0.0, 0.97), (0.11, 0.17, 0.10))]
    if name == "trunk":
        return [_ellipsoid((0.0, 0.0, 1.25), (0.115, 0.175, 0.25))]
    if name == "head":
        return [_capsule((0.0, 0.0, 1.44), (0.0, 0.0, 1.60), 0.05), _ellipsoid((0.01, 0.0, 1.68), (0.10, 0.085, 0.12))]
    if "upper arm" in name:
        return [_capsule((jx, jy, jz), (ex, ey, ez), 0.045)]
    if "forearm" in name:
        return [_capsule((jx, jy, jz), (ex, ey, ez), 0.037)]
    if "hand" in name:
        return [_ellipsoid((0.0, jy, 0.80), (0.03, 0.045, 0.085))]
    if "thigh" in name:
        return [_capsule((jx, jy, jz), (ex, ey, ez), 0.07)]
    if "shank" in name:
        return [_capsule((jx, jy, jz), (ex, ey, ez), 0.05)]
    return [_box((-0.05, jy - 0.045, 0.0), (0.21, jy + 0.045, 0.085))]  # foot, sole on the floor


_PARTS_OF = tuple(s.name.removeprefix("right ").removeprefix("left ").replace(" ", "_") for s in SEGMENTS)
_PARTS = tuple(dict.fromkeys(_PARTS_OF))
#: The nominal widths across (m) of each part's solids (torchcap.bodies.mesh.model._solids): the trunk's and pelvis'
#: ellipsoids, the head's, the limbs' capsules, the hands' ellipsoids, the feet's boxes.
_NOMINAL_WIDTHS = {"pelvis": 0.34, "trunk": 0.35, "head": 0.17, "upper_arm": 0.09, "forearm": 0.074, "hand": 0.09,
                   "thigh": 0.14, "shank": 0.10, "foot": 0.09}
_NOMINAL_JOINTS = torch.tensor([s.joint for s in SEGMENTS], dtype=DTYPE)
_AXES = torch.tensor([s.end for s in SEGMENTS], dtype=DTYPE) - _NOMINAL_JOINTS
#: The mesh dummy's shape: every part's length along its axis and width across it, left and right alike; the
#: stature stacks shank (with the ankle's height), thigh (with the hip's drop below the pelvis), pelvis, trunk, head.
SHAPE = ShapeLayout(
    names=tuple(f"{p}_length" for p in _PARTS) + tuple(f"{p}_width" for p in _PARTS),
    nominal=tuple(float(_AXES[_PARTS_OF.index(p)].norm()) for p in _PARTS) + tuple(_NOMINAL_WIDTHS[p] for p in _PARTS),
    vertical=(("shank_length", 0.5 / 0.415), ("thigh_length", 0.45 / 0.42), ("pelvis_length", 1.0),
              ("trunk_length", 1.0), ("head_length", 1.0)))
MeshDummy.shape_layout = SHAPE


#: the indices of the length dimensions in :data:`SHAPE`
_LENGTHS = torch.tensor([i for i, n in enumerate(SHAPE.names) if n.endswith("_length")])


def segment_scales(shape: torch.Tensor) -> torch.Tensor:
    """``(15, 3, 3)`` each segment's linear map of rest offsets from its joint: its length's ratio to the nominal
    along its axis, its width's across, ``l a a^T + g (I - a a^T)``."""
    index = {n: i for i, n in enumerate(SHAPE.names)}
    nominal = SHAPE.nominal_tensor()
    along = torch.stack([shape[index[f"{p}_length"]] / nominal[index[f"{p}_length"]] for p in _PARTS_OF])
    across = torch.stack([shape[index[f"{p}_width"]] / nominal[index[f"{p}_width"]] for p in _PARTS_OF])
    a = _AXES / _AXES.norm(dim=-1, keepdim=True)
    outer = a[:, :, None] * a[:, None, :]
    return along[:, None, None] * outer + across[:, None, None] * (torch.eye(3, dtype=DTYPE) - outer)


def _scaled_skeleton(scales: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Rest joints and axis ends ``(15, 3)`` of a shape (:func:`segment_scales`): each joint placed from its
    parent's by the parent's map, then the whole body lifted so that its soles stay on the floor."""
    joints = _NOMINAL_JOINTS.clone()
    for j, seg in enumerate(SEGMENTS):
        if seg.parent >= 0:
            joints[j] = joints[seg.parent] + scales[seg.parent] @ (_NOMINAL_JOINTS[j] - _NOMINAL_JOINTS[seg.parent])
    ends = joints + (scales @ _AXES[..., None])[..., 0]
    surface = load_surface()
    segments = surface["vertex_segments"]
    local = surface["vertices"] - _NOMINAL_JOINTS[segments]
    lowest = float(((scales[segments] @ local[..., None])[..., 0] + joints[segments])[:, 2].min())
    lift = torch.tensor([0.0, 0.0, float(surface["vertices"][:, 2].min()) - lowest], dtype=DTYPE)
    return joints + lift, ends + lift


def vertex_error(dummy: MeshDummy, true_poses: torch.Tensor, fitted_poses: torch.Tensor,
                 fitted_dummy: MeshDummy | None = None) -> torch.Tensor:
    """The paper's error for the mesh dummy (section 4.4): mean distance (mm) between corresponding vertices
    of the true and recovered surfaces, ``(T,)`` for postures ``(T, 32)`` (the recovered posed on
    ``fitted_dummy``'s shape, None: ``dummy``'s)."""
    a = dummy.vertices(true_poses.to(DTYPE))
    b = (fitted_dummy or dummy).vertices(fitted_poses.to(DTYPE))
    return 1000.0 * (a - b).norm(dim=-1).mean(-1)
