"""Named joint centres of a body: the points a marker file (CSV, TRC, C3D) carries.

A body's points are its skeleton's segment starts and ends (:class:`torchcap.bodies.base.Body`), with the ones
that coincide in the standing posture (within :data:`MERGE_DISTANCE_M`) merged into one: a child hanging at its
parent's end gives one point, the elbow, not two. Candidates are taken in segment order, each segment's start
before its end; a merged point keeps the first candidate's position in every frame (the others coincide with it
by construction of the kinematic tree).

Names
-----
Marker names carry no spaces (TRC columns and C3D labels). Known bodies use Pose2Sim's CamelCase keypoint
names where a point is one of them (``Hip`` the mid-hip centre, ``Neck``, ``Head`` the top of the head,
``RShoulder``, ``RElbow``, ``RWrist``, ``RHip``, ``RKnee``, ``RAnkle``, ``L...`` on the left), and the same
scheme for the rest (``Spine``, ``RHand``, ``RToe``): :data:`POINT_NAMES`, keyed by the body's name. A body not
in that table still exports, each point named after its first candidate, ``<segment>_start`` or
``<segment>_end`` with the segment name's spaces as underscores (:func:`candidate_key`).
"""

from __future__ import annotations

import torch

from torchcap.errors import TorchcapError

#: Segment ends closer than this (m) in the standing posture are one point.
MERGE_DISTANCE_M = 1e-3

#: Per body name: a name for each merged point, keyed by any of its candidates (:func:`candidate_key`).
POINT_NAMES: dict[str, dict[str, str]] = {
    # simple dummy (torchcap.bodies.simple.model): no head, hand or foot segments; the neck's top stands in
    # for the head, the forearm's end for the wrist, the shank's end for the ankle
    "simple": {
        "breast_start": "Hip",  # the root: bottom centre of the breast, where both pelvis segments hang
        "breast_end": "Neck",  # top of the breast: neck and both shoulder segments hang there
        "neck_end": "Head",
        "right_shoulder_end": "RShoulder",
        "left_shoulder_end": "LShoulder",
        "right_upper_arm_end": "RElbow",
        "left_upper_arm_end": "LElbow",
        "right_forearm_end": "RWrist",
        "left_forearm_end": "LWrist",
        "right_pelvis_end": "RHip",
        "left_pelvis_end": "LHip",
        "right_thigh_end": "RKnee",
        "left_thigh_end": "LKnee",
        "right_shank_end": "RAnkle",
        "left_shank_end": "LAnkle",
    },
    # mesh dummy (torchcap.bodies.mesh.model): rooted in the pelvis; the arms hang below the trunk's top
    "mesh": {
        "pelvis_start": "Hip",  # the root
        "pelvis_end": "Spine",  # the trunk's joint, low on the back
        "trunk_end": "Neck",  # the head's joint
        "head_end": "Head",
        "right_upper_arm_start": "RShoulder",
        "left_upper_arm_start": "LShoulder",
        "right_upper_arm_end": "RElbow",
        "left_upper_arm_end": "LElbow",
        "right_forearm_end": "RWrist",
        "left_forearm_end": "LWrist",
        "right_hand_end": "RHand",  # fingertips
        "left_hand_end": "LHand",
        "right_thigh_start": "RHip",
        "left_thigh_start": "LHip",
        "right_thigh_end": "RKnee",
        "left_thigh_end": "LKnee",
        "right_shank_end": "RAnkle",
        "left_shank_end": "LAnkle",
        "right_foot_end": "RToe",
        "left_foot_end": "LToe",
    },
}


def candidate_key(segment_name: str, end: bool) -> str:
    """The generic name of a segment's start or end: ``candidate_key("right thigh", True) == "right_thigh_end"``."""
    return f"{segment_name.replace(' ', '_')}_{'end' if end else 'start'}"


def point_layout(body) -> tuple[list[str], list[int]]:
    """The body's ``K`` merged points: their names, and each one's candidate index ``2 j + end`` (segment ``j``'s
    start, or end if ``end`` is 1), the candidate whose position it takes."""
    with torch.no_grad():
        sk = body(body.standing_pose()[None].to(torch.float64))
    candidates = torch.stack([sk.starts[0], sk.ends[0]], 1).reshape(-1, 3)  # (2J, 3), start then end per segment
    groups: list[list[int]] = []
    for i, point in enumerate(candidates):
        near = [g for g in groups if float((candidates[g[0]] - point).norm()) <= MERGE_DISTANCE_M]
        if near:
            near[0].append(i)
        else:
            groups.append([i])
    keys = [candidate_key(body.segment_names[i // 2], bool(i % 2)) for i in range(len(candidates))]
    table = POINT_NAMES.get(body.name, {})
    names = [_group_name(body.name, [keys[i] for i in group], table) for group in groups]
    return names, [group[0] for group in groups]


def _group_name(body_name: str, keys: list[str], table: dict[str, str]) -> str:
    named = {table[k] for k in keys if k in table}
    if len(named) > 1:
        raise ValueError(f"POINT_NAMES[{body_name!r}] names one point of {keys} {sorted(named)}")
    return named.pop() if named else keys[0]


def joint_centres(body, poses: torch.Tensor) -> tuple[list[str], torch.Tensor]:
    """Named joint centres of ``(T, P)`` postures (module docstring): ``K`` names and ``(T, K, 3)`` world points (m).

    >>> from torchcap.bodies.simple.model import SimpleDummy
    >>> body = SimpleDummy()
    >>> names, points = joint_centres(body, body.standing_pose()[None])
    >>> names[:3], points.shape
    (['Hip', 'Neck', 'Head'], torch.Size([1, 15, 3]))
    """
    check_poses(body, poses)
    names, index = point_layout(body)
    with torch.no_grad():
        sk = body(poses)
    candidates = torch.stack([sk.starts, sk.ends], 2).flatten(1, 2)  # (T, 2J, 3)
    return names, candidates[:, index]


def check_poses(body, poses: torch.Tensor) -> None:
    """Raise :class:`TorchcapError` unless ``poses`` is ``(T, P)`` for ``body`` with ``T >= 1``."""
    if poses.ndim != 2 or poses.shape[1] != body.n_params or poses.shape[0] == 0:
        raise TorchcapError(f"postures for the {body.name} body must be (T, {body.n_params}) with T >= 1, "
                            f"got {tuple(poses.shape)}")
