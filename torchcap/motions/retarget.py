"""Retargeting: a recorded clip's joints to a body's postures, through the body's chain
(:class:`torchcap.bodies.chain.Chain`).

1. The clip's joints give landmarks (:mod:`torchcap.motions.names`), turned so that the skeleton's up (ankles
   to head at rest) is +z, and scaled by our leg length over the source's (thigh plus shank at rest), so a
   clip in centimetres, inches or metres comes out the same.
2. Down the chain, each segment's joint angles put its axis along its landmarks' direction *in world space*, in
   the frame its parent actually reached (clamped to the joint limits), so differences of bone lengths do not
   bend the pose. Where a joint can turn about the segment's own axis, the twist follows the left-minus-right
   lines (pelvis, trunk: the hip and shoulder lines) or the plane the limb bends in (upper arm, thigh); a
   straight limb blends into the least rotation from the parent. Each joint's angles have two solutions (one
   rotation's two angle sets for three axes; for two, the same axis direction half a turn apart about it, which
   folds the child one way or the other): the one that keeps it and its children within their joint limits
   (else nearer to them) is kept; what still falls outside is clamped, and counted. A foot's angle is measured
   from the source's rest pose (every skeleton draws its ankle-to-toe line at its own pitch).
3. The root goes where the scaled hip centre is; ``place`` then moves the clip as a whole: ``"centre"`` (its
   path centred over the origin and its lowest point over the clip 2 mm above the floor), or ``"keep"``.

A BVH that :func:`torchcap.motions.bvh.write_bvh` wrote for this body is read straight from its channels
(exact; no retargeting), unless it is resampled.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from torchcap.errors import TorchcapError
from torchcap.motions import names as naming
from torchcap.motions.bvh import own_poses
from torchcap.motions.source import SourceClip

FLOOR_CLEARANCE_M = 0.002
#: a limb bent less than this (sine of the angle) blends its twist into the least rotation from its parent
STRAIGHT_SINE = 0.1
#: the landmarks the retargeting error compares (joint centres; the head top is not a joint of the simple dummy)
ERROR_LANDMARKS = ("neck",) + tuple(f"{p}_{s}" for p in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle")
                                    for s in "lr")
_AXES = {"x": np.array([1.0, 0.0, 0.0]), "y": np.array([0.0, 1.0, 0.0]), "z": np.array([0.0, 0.0, 1.0])}


@dataclass
class Retargeted:
    """A clip as a body's postures and what retargeting did.

    Attributes:
        poses: ``(T, P)`` float64 postures at ``fps`` (frames per second).
        scheme: the naming scheme that mapped the joints (:data:`torchcap.motions.names.SCHEMES`, or "custom").
        mapped: ``{landmark: joint name}``; unmapped: landmarks the clip lacks.
        error_mm: ``(T,)`` mean distance between the source's scaled joints and the body's (:data:`ERROR_LANDMARKS`).
        clamped: ``{parameter name: (frames clamped, largest excess in degrees)}``.
        clamped_frames: frames with any parameter clamped.
        exact: read straight from our own BVH (no retargeting).
        scale: our leg length over the source's; place: how the clip was placed (``"centre"``, ``"keep"``).
    """

    poses: torch.Tensor
    fps: float
    scheme: str
    mapped: dict[str, str]
    unmapped: list[str]
    error_mm: torch.Tensor
    clamped: dict[str, tuple[int, float]] = field(default_factory=dict)
    clamped_frames: int = 0
    exact: bool = False
    scale: float = 1.0
    place: str = "centre"


def retarget(body, clip: SourceClip, joints: dict[str, str] | None = None, place: str | None = None,
             frames: slice | None = None, bounds=None) -> Retargeted:
    """The clip (already at its final rate) as ``body``'s postures (module docstring); ``frames`` selects frames
    first; ``place`` None is ``"centre"``, or ``"keep"`` for our own BVH; ``bounds`` ``(x0, y0, z0, x1, y1, z1)``:
    ``place = "keep"`` must stay within them."""
    own = own_poses(body, clip)
    if own is not None and not joints:
        poses = torch.from_numpy(own)[frames or slice(None)]
        if poses.shape[0] == 0:
            raise TorchcapError(f"{clip.path}: the frames selected are none of its {clip.n_frames}")
        result = Retargeted(poses, clip.fps, f"torchcap-{body.name}", {}, [], torch.zeros(poses.shape[0]),
                            exact=True)
    else:
        result = _retarget(body, clip, joints, frames)
    result.place = place or ("keep" if result.exact else "centre")
    _place(body, result, result.place, bounds, clip.path)
    return result


def _retarget(body, clip: SourceClip, joints, frames) -> Retargeted:
    chain = body.chain
    scheme, found = naming.mapping(clip.skeleton.names, joints)
    if not found:
        shown = ", ".join(clip.skeleton.names[:8]) + (", ..." if len(clip.skeleton.names) > 8 else "")
        raise TorchcapError(f"{clip.skeleton.path}, line {clip.skeleton.lines[0]}: none of the skeleton's joints maps "
                            f"to a landmark ({shown}); give a joints table {{landmark = \"joint\"}} (docs/motions.md)")
    missing = naming.required_missing(found)
    if missing:
        raise TorchcapError(f"{clip.skeleton.path}, line {clip.skeleton.lines[0]}: the skeleton has no joint for "
                            f"{', '.join(missing)} (mapped by the {scheme} names: {', '.join(sorted(found))}); "
                            "give a joints table {landmark = \"joint\"}")
    positions = clip.positions()[frames or slice(None)]
    if positions.shape[0] == 0:
        raise TorchcapError(f"{clip.path}: the frames selected are none of its {clip.n_frames}")
    rest = clip.skeleton.rest_positions()
    up = _up_rotation(rest, found, clip.skeleton)
    scale = _leg_length(body, chain) / _source_leg(rest, found)
    marks = {name: (positions[:, k] @ up.T) * scale for name, k in found.items()}
    _derive(marks)
    trunk = chain.links[0]
    lacking = [m for m in (trunk.start, trunk.end) if m is not None and m not in marks]
    if lacking:  # the root segment carries the heading: without it the whole body would face the wrong way
        raise TorchcapError(f"{clip.skeleton.path}, line {clip.skeleton.lines[0]}: the skeleton has no joint for "
                            f"{', '.join(lacking)}, which the {body.name} body's {body.segment_names[trunk.segment]} "
                            "follows; give a joints table {landmark = \"joint\"}")
    angles, clamped, frames_clamped = _solve(body, chain, marks, _rest_marks(rest, found, up))
    poses = torch.from_numpy(angles)
    heading = chain.links[0].params[0]
    poses[:, heading] = torch.from_numpy(np.unwrap(angles[:, heading]))
    sk = body(poses)
    hips = torch.stack([sk.starts[:, leg[0]] for leg in chain.legs], 1).mean(1)
    poses[:, list(chain.position_params)] = torch.from_numpy(marks["root"]) - hips
    error = _error(body, chain, poses, marks)
    names = body.parameter_names()
    mapped = {landmark: clip.skeleton.names[k] for landmark, k in sorted(found.items())}
    return Retargeted(poses, clip.fps, scheme, mapped, naming.unmapped(found), error,
                      {names[p]: v for p, v in clamped.items()}, frames_clamped, scale=scale)


def _up_rotation(rest: np.ndarray, found: dict[str, int], skeleton) -> np.ndarray:
    """``(3, 3)`` a proper rotation taking the skeleton's up (ankles to head or neck at rest) to +z."""
    top = found.get("head", found.get("neck", found.get("shoulder_l")))
    if top is None:
        raise TorchcapError(f"{skeleton.path}, line {skeleton.lines[0]}: the skeleton has no head, neck or shoulder "
                            "joint to tell its up direction")
    up = rest[top] - (rest[found["ankle_l"]] + rest[found["ankle_r"]]) / 2
    axis = int(np.argmax(np.abs(up)))
    flip = np.diag([1.0, -1.0, -1.0]) if up[axis] < 0 else np.eye(3)
    cyclic = {2: np.eye(3), 1: np.array([[0.0, 0, 1], [1, 0, 0], [0, 1, 0]]),
              0: np.array([[0.0, 1, 0], [0, 0, 1], [1, 0, 0]])}[axis]
    return flip @ cyclic


def _rest_marks(rest: np.ndarray, found: dict[str, int], up: np.ndarray) -> dict[str, np.ndarray]:
    """``(1, 3)`` each landmark at the source's rest pose in its own body frame (forward, left, up), the frame
    the body's rest directions are written in."""
    turned = rest @ up.T
    left = turned[found["hip_l"]] - turned[found["hip_r"]]
    left = _unit(left - left[2] * np.array([0.0, 0.0, 1.0]))
    basis = np.stack([np.cross(left, [0.0, 0.0, 1.0]), left, [0.0, 0.0, 1.0]])  # rows: forward, left, up
    return {name: (turned[k] @ basis.T)[None] for name, k in found.items()}


def _leg_length(body, chain) -> float:
    return float(np.mean([sum(float(body.lengths[s]) for s in leg) for leg in chain.legs]))


def _source_leg(rest: np.ndarray, found: dict[str, int]) -> float:
    sides = [np.linalg.norm(rest[found[f"hip_{s}"]] - rest[found[f"knee_{s}"]])
             + np.linalg.norm(rest[found[f"knee_{s}"]] - rest[found[f"ankle_{s}"]]) for s in "lr"]
    length = float(np.mean(sides))
    if not length > 0:
        raise TorchcapError("the skeleton's legs have no length at rest (hip, knee and ankle coincide)")
    return length


def _derive(marks: dict[str, np.ndarray]) -> None:
    """The hip centre, and a lower back on the root-to-neck line where the clip has none (in place)."""
    marks["root"] = (marks["hip_l"] + marks["hip_r"]) / 2
    if "spine" in marks and np.linalg.norm(marks["spine"] - marks["root"], axis=-1).mean() < 0.03:
        del marks["spine"]  # a joint at the hips (some skeletons' lower back) gives no direction
    if "spine" not in marks and "neck" in marks:
        marks["spine"] = marks["root"] + 0.16 * (marks["neck"] - marks["root"])


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _solve(body, chain, marks: dict[str, np.ndarray], rest_marks: dict[str, np.ndarray]):
    """``(T, P)`` joint angles down the chain, ``{parameter: (frames, excess deg)}`` clamped, frames clamped."""
    t = next(iter(marks.values())).shape[0]
    angles = np.zeros((t, body.n_params))
    world: dict[int, np.ndarray] = {}
    any_clamped = np.zeros(t, dtype=bool)
    clamped: dict[int, tuple[int, float]] = {}
    for link in chain.links:
        parent = world[link.parent] if link.parent >= 0 else np.broadcast_to(np.eye(3), (t, 3, 3))
        theta = _link_angles(chain, link, parent, marks)
        if theta is not None and link.from_rest:
            theta = theta - _link_angles(chain, link, np.eye(3)[None], rest_marks)  # zero at the source's rest
        if theta is not None:
            lo, hi = np.array(link.limits).T
            excess = np.maximum(lo - theta, 0) + np.maximum(theta - hi, 0)
            theta = np.clip(theta, lo, hi)
            for k, p in enumerate(link.params):
                over = excess[:, k] > 1e-4  # (rad) straight knees are a hair beyond zero from rounding
                if over.any():
                    clamped[p] = (int(over.sum()), float(np.degrees(excess[:, k].max())))
                any_clamped |= over
            angles[:, list(link.params)] = theta
        world[link.segment] = parent @ _local(link.axes, angles[:, list(link.params)])
    return angles, clamped, int(any_clamped.sum())


def _local(axes: str, theta: np.ndarray) -> np.ndarray:
    """``(T, 3, 3)`` the product of rotations about ``axes`` by ``(T, len(axes))`` angles, in order."""
    out = np.broadcast_to(np.eye(3), (theta.shape[0], 3, 3))
    for k, axis in enumerate(axes):
        out = out @ Rotation.from_rotvec(theta[:, k:k + 1] * _AXES[axis]).as_matrix()
    return out


def _link_angles(chain, link, parent: np.ndarray, marks) -> np.ndarray | None:
    """``(T, len(axes))`` the link's angles before clamping, or None where it keeps zero angles."""
    if not link.params or link.start not in marks or link.end not in marks:
        return None
    d = _unit(marks[link.end] - marks[link.start])  # (T, 3) world direction
    v = np.einsum("tji,tj->ti", parent, d)  # in the parent's frame
    r = np.asarray(link.rest)
    if len(link.axes) == 3:
        return _choose(_euler_pair(_frame_target(chain, link, parent, d, v, marks), link.axes), link.limits)
    if len(link.axes) == 2:
        along = [abs(float(_AXES[a] @ r)) > 1 - 1e-9 for a in link.axes]
        if along[1]:  # the second turns about the segment's own axis: nothing sees it
            return np.stack([_hinge(_AXES[link.axes[0]], r, v), np.zeros(len(v))], -1)
        candidates = _two_angles(_AXES[link.axes[0]], _AXES[link.axes[1]], r, v)
        return _choose(candidates, link.limits, _children_excess(chain, link, parent, candidates, marks))
    return _hinge(_AXES[link.axes[0]], r, v)[:, None]


def _children_excess(chain, link, parent: np.ndarray, candidates: np.ndarray, marks) -> np.ndarray:
    """``(2, T)`` the limit excess of the link's children under each candidate ``(2, T, 2)``: the two angle pairs
    point the segment alike but half a turn apart about it, which puts an elbow's or a knee's hinge one way or
    the other."""
    out = np.zeros(candidates.shape[:2])
    for child in chain.children(link.segment):
        for k in range(2):
            world = parent @ _local(link.axes, candidates[k])
            theta = _link_angles(chain, child, world, marks)
            if theta is not None:
                lo, hi = np.array(child.limits).T
                out[k] += (np.maximum(lo - theta, 0) + np.maximum(theta - hi, 0)).sum(-1)
    return out


def _frame_target(chain, link, parent, d, v, marks) -> np.ndarray:
    """``(T, 3, 3)`` the local rotation putting the axis along ``v`` with the link's twist (module docstring)."""
    r = np.asarray(link.rest)
    least = _least_rotation(r, v)  # (T, 3, 3), local
    if link.twist is None:
        return least
    p_rest, u, weight, bent = _twist_reference(chain, link, d, marks)
    fallback = parent @ least @ p_rest  # where the least rotation puts the reference
    u = weight[:, None] * _unit(u - np.sum(u * d, -1, keepdims=True) * d) + (1 - weight[:, None]) * fallback
    u = _unit(u - np.sum(u * d, -1, keepdims=True) * d)
    rest_basis = np.stack([r, p_rest, np.cross(r, p_rest)], -1)  # columns
    world_basis = np.stack([d, u, np.cross(d, u)], -1)
    world = world_basis @ rest_basis.T
    if link.twist == "bend":
        world = _hinge_plane(chain, link, world, d, marks, bent)
    return np.swapaxes(parent, -1, -2) @ world


def _hinge_plane(chain, link, world: np.ndarray, d: np.ndarray, marks, bent: np.ndarray) -> np.ndarray:
    """``world`` ``(T, 3, 3)`` turned about the axis ``d`` so that the child's hinge axis is perpendicular to the
    child's direction (its bend can then reach it exactly, also where the child's rest axis is not the
    segment's), on frames where the limb is ``bent``."""
    child = _hinge_child(chain, link)
    if child is None or child.end not in marks:
        return world
    c = _unit(marks[child.end] - marks[child.start])
    n0 = world @ _AXES[child.axes[0]]  # (T, 3) the hinge axis in the world
    k, dc = np.sum(n0 * d, -1), np.sum(d * c, -1)
    a = np.sum(n0 * c, -1) - k * dc  # n(phi) . c = a cos(phi) + b sin(phi) + k (d . c)
    b = np.sum(np.cross(d, n0) * c, -1)
    norm = np.maximum(np.hypot(a, b), 1e-12)
    base = np.arctan2(b, a)
    spread = np.arccos(np.clip(-k * dc / norm, -1, 1))
    phi = np.where(np.abs(_wrap(base + spread)) < np.abs(_wrap(base - spread)), base + spread, base - spread)
    phi = np.where(bent, _wrap(phi), 0.0)
    return Rotation.from_rotvec(d * phi[:, None]).as_matrix() @ world


def _hinge_child(chain, link):
    """The child hanging at the link's end whose first angle is a hinge (an elbow, a knee), or None."""
    return next((c for c in chain.children(link.segment) if c.start == link.end and c.params), None)


def _twist_reference(chain, link, d: np.ndarray, marks) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A direction at rest perpendicular to the axis, ``(T, 3)`` the world direction it should take, ``(T,)``
    how well the clip defines that (1: fully; 0: the least rotation from the parent decides), and ``(T,)`` whether
    the child itself bends clearly (its hinge plane is then made exact, :func:`_hinge_plane`).

    ``"left"``: the body's left (+y) follows the left-minus-right lines. ``"bend"``: the child's hinge axis
    follows the normal of the plane the limb bends in: the child's (elbow, knee), or where that limb is straight,
    the grandchild's about the same axis (the ankle's, whose foot also shows the thigh's twist)."""
    if link.twist == "left":
        lines = [_unit(marks[a] - marks[b]) for a, b in link.pairs if a in marks and b in marks]
        none = np.zeros(len(d), dtype=bool)
        if not lines:
            return np.array([0.0, 1.0, 0.0]), np.zeros_like(d), np.zeros(len(d)), none
        return np.array([0.0, 1.0, 0.0]), np.sum(lines, axis=0) / len(lines), np.ones(len(d)), none
    child = _hinge_child(chain, link)
    if child is None:
        return _perpendicular(np.asarray(link.rest)), np.zeros_like(d), np.zeros(len(d)), np.zeros(len(d), bool)
    hinge = _AXES[child.axes[0]]
    r = np.asarray(link.rest)
    p_rest = _unit(hinge - (hinge @ r) * r)
    planes, strengths = [], []  # per hinge down the limb: its axis as the limb shows it, and how clearly
    upper, lower = link, child
    while lower is not None and lower.axes[:1] == child.axes[:1] and lower.end in marks:
        plane = np.cross(_unit(marks[upper.end] - marks[upper.start]), _unit(marks[lower.end] - marks[lower.start]))
        planes.append(_bend_sense(upper, lower) * _unit(plane))
        strengths.append(np.clip(np.linalg.norm(plane, axis=-1) / STRAIGHT_SINE, 0, 1))
        upper, lower = lower, _hinge_child(chain, lower)
    normal, weight = np.zeros_like(d), np.zeros(len(d))
    for plane, strength in zip(planes, strengths):
        if len(planes) > 1:  # a knee a little overstretched shows its axis reversed; the foot, across, does not
            plane = np.where(np.sum(plane * planes[-1], -1, keepdims=True) < 0, -plane, plane)
        found = strength * (1 - weight)
        normal += found[:, None] * plane
        weight += found
    bent = strengths[0] >= 1 if strengths else np.zeros(len(d), dtype=bool)
    return p_rest, normal, weight, bent


def _bend_sense(upper, lower) -> float:
    """+1 or -1: the sign that makes ``upper x lower`` (their directions) the hinge's axis. Where the two are
    nearly parallel at rest (a straight knee, an elbow) the way the joint bends decides (its limits); where they
    are not (the foot across the shank), the rest geometry does."""
    hinge = _AXES[lower.axes[0]]
    at_rest = float(np.cross(np.asarray(upper.rest), np.asarray(lower.rest)) @ hinge)
    if abs(at_rest) > 0.3:
        return float(np.sign(at_rest))
    # a positive angle turns the child towards hinge x rest: then upper x lower points along +hinge
    return float(np.sign(sum(lower.limits[0]))) or 1.0


def _least_rotation(r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``(T, 3, 3)`` the smallest rotations taking ``r`` ``(3,)`` to the unit vectors ``v`` ``(T, 3)``."""
    cross = np.cross(r, v)
    sin = np.linalg.norm(cross, axis=-1, keepdims=True)
    angle = np.arctan2(sin, (v @ r)[:, None])
    axis = np.where(sin > 1e-12, cross / np.maximum(sin, 1e-12), _perpendicular(r))
    return Rotation.from_rotvec(axis * angle).as_matrix()


def _perpendicular(r: np.ndarray) -> np.ndarray:
    other = np.array([1.0, 0.0, 0.0]) if abs(r[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    return _unit(np.cross(r, other))


def _euler_pair(local: np.ndarray, axes: str) -> np.ndarray:
    """``(2, T, 3)`` both angle sets of ``local = R_a0 R_a1 R_a2`` (distinct axes; the second set is
    ``(a + pi, pi - b, c + pi)``), in (-pi, pi]."""
    first = Rotation.from_matrix(local).as_euler(axes.upper())
    second = first + np.array([np.pi, 0.0, np.pi])
    second[:, 1] = np.pi - first[:, 1]
    return _wrap(np.stack([first, second]))


def _two_angles(a1: np.ndarray, a2: np.ndarray, r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``(2, T, 2)`` both angle pairs with ``R_a1(t1) R_a2(t2) r = v``, for axes perpendicular to ``r`` and to
    each other: ``t2`` from the component along ``a1``, then ``t1`` in the plane across ``a1``."""
    s = float(a1 @ np.cross(a2, r))  # a2 x r is +-a1
    t2 = np.arcsin(np.clip(s * (v @ a1), -1, 1))
    flat = v - (v @ a1)[:, None] * a1
    t1 = np.arctan2(np.cross(r, flat) @ a1, flat @ r)
    first = np.stack([t1, t2], -1)
    second = np.stack([t1 + np.pi, np.pi - t2], -1)
    return _wrap(np.stack([first, second]))


def _hinge(axis: np.ndarray, r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``(T,)`` the angle about ``axis`` (perpendicular to ``r``) that brings ``r`` nearest to ``v``."""
    flat = v - (v @ axis)[:, None] * axis
    return np.arctan2(np.cross(r, flat) @ axis, flat @ r)


def _wrap(angles: np.ndarray) -> np.ndarray:
    return np.pi - np.mod(np.pi - angles, 2 * np.pi)


def _choose(candidates: np.ndarray, limits, extra: np.ndarray | None = None) -> np.ndarray:
    """``(T, K)`` per frame the candidate ``(2, T, K)`` with the least limit excess, its own plus ``extra``
    ``(2, T)`` (its children's), then the smaller angles."""
    lo, hi = np.array(limits).T
    excess = (np.maximum(lo - candidates, 0) + np.maximum(candidates - hi, 0)).sum(-1)  # (2, T)
    if extra is not None:
        excess = excess + extra
    size = np.abs(candidates).sum(-1)
    second = (excess[1] < excess[0] - 1e-12) | ((np.abs(excess[1] - excess[0]) <= 1e-12) & (size[1] < size[0]))
    return np.where(second[:, None], candidates[1], candidates[0])


def _error(body, chain, poses: torch.Tensor, marks) -> torch.Tensor:
    """``(T,)`` mean distance (mm) between the scaled source joints and the body's at :data:`ERROR_LANDMARKS`."""
    sk = body(poses)
    ours: dict[str, torch.Tensor] = {}
    for link in chain.links:
        if link.start is not None:
            ours.setdefault(link.start, sk.starts[:, link.segment])
            ours.setdefault(link.end, sk.ends[:, link.segment])
    shared = [m for m in ERROR_LANDMARKS if m in ours and m in marks]
    if not shared:
        return torch.zeros(poses.shape[0], dtype=torch.float64)
    gaps = [(ours[m] - torch.from_numpy(marks[m])).norm(dim=-1) for m in shared]
    return torch.stack(gaps, -1).mean(-1) * 1000


def _place(body, result: Retargeted, place: str, bounds, path: str) -> None:
    """Move the clip as a whole (module docstring); ``"keep"`` outside ``bounds`` is refused."""
    poses = result.poses
    x, y, z = body.chain.position_params
    if place == "centre":
        xy = poses[:, [x, y]]
        poses[:, [x, y]] = xy - (xy.amax(0) + xy.amin(0)) / 2
        poses[:, z] += FLOOR_CLEARANCE_M - float(body.lowest_point(poses).min())
        return
    if place != "keep":
        raise TorchcapError(f"{path}: place must be \"centre\" or \"keep\", got {place!r}")
    if bounds is not None:
        sk = body(poses)
        points = torch.cat([sk.starts, sk.ends], 1).reshape(-1, 3)
        lo, hi = torch.tensor(bounds[:3], dtype=points.dtype), torch.tensor(bounds[3:], dtype=points.dtype)
        outside = ((points < lo) | (points > hi)).any(-1)
        if outside.any():
            frame = int(outside.nonzero()[0, 0]) // (2 * sk.starts.shape[1])
            raise TorchcapError(f"{path}: with place = \"keep\" the body leaves the carving bounds {list(bounds)} "
                                f"(first at frame {frame}); use place = \"centre\"")
