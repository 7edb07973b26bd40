"""Joint-name tables: which joint of a recorded skeleton gives each landmark (:mod:`torchcap.bodies.chain`).

A landmark is the position of a joint (its origin, where the bone below it starts) or of an end site
(``<joint>_end``). Built-in schemes: the CMU database's ASF bones, the usual BVH names (Hips/Spine/LeftUpLeg/
LeftArm..., as Mixamo, MotionBuilder and the CMU BVH conversions write them; a namespace such as
``mixamorig:`` is dropped), and the joints of our own BVH files (one table per body). Several candidates per
landmark are tried in order. A scheme that is none of these takes a table of its own: ``{landmark = "joint"}``
(``joints`` in a motion's table, ``--joints FILE.toml`` on the command line).

``root`` is the hip centre, always the midpoint of ``hip_l`` and ``hip_r``: skeletons put their root joint in
different places.
"""

from __future__ import annotations

from torchcap.bodies.chain import LANDMARKS, OPTIONAL
from torchcap.errors import TorchcapError


def _sided(table: dict[str, tuple[str, ...]]) -> dict[str, tuple[str, ...]]:
    """Templates for both sides: ``{0}`` is Left/Right, ``{1}`` left/right, ``{2}`` l/r and ``{3}`` L/R."""
    out = {}
    for key, names in table.items():
        for side, words in (("l", ("Left", "left", "l", "L")), ("r", ("Right", "right", "r", "R"))):
            out[f"{key}_{side}"] = tuple(n.format(*words) for n in names)
    return out


_CMU_ASF = {"neck": ("lowerneck",), "head": ("head_end", "head"), "spine": ("upperback",),
            **_sided({"hip": ("{2}femur",), "knee": ("{2}tibia",), "ankle": ("{2}foot",), "toe": ("{2}toes",),
                      "shoulder": ("{2}humerus",), "elbow": ("{2}radius",), "wrist": ("{2}wrist",)})}
_BVH = {"neck": ("Neck", "neck", "Neck1"), "head": ("Head_end", "head_end", "Head", "head"),
        "spine": ("Spine", "spine", "Chest", "Spine1"),  # where the lower back ends (LowerBack starts at the hips)
        **_sided({"hip": ("{0}UpLeg", "{0}Thigh", "{0}Hip", "{3}Thigh", "{1}_hip", "{0}UpperLeg"),
                  "knee": ("{0}Leg", "{0}LowLeg", "{0}Shin", "{0}Knee", "{3}Shin", "{1}_knee", "{0}LowerLeg"),
                  "ankle": ("{0}Foot", "{0}Ankle", "{3}Foot", "{1}_ankle"),
                  "toe": ("{0}ToeBase", "{0}Toe", "{0}Toes", "{0}Toe_End", "{0}Foot_end", "{1}_toe"),
                  "shoulder": ("{0}Arm", "{0}UpArm", "{0}UpperArm", "{0}Shoulder1", "{3}UpArm", "{1}_shoulder",
                               "{0}Shoulder"),  # 3ds Max's (with Collar): Mixamo's LeftShoulder is the clavicle
                  "elbow": ("{0}ForeArm", "{0}LowArm", "{0}Elbow", "{0}LowerArm", "{3}LowArm", "{1}_elbow"),
                  "wrist": ("{0}Hand", "{0}Wrist", "{3}Hand", "{1}_wrist")})}
_OWN_SIMPLE = {"neck": ("neck",), "head": ("neck_end",),
               **_sided({"hip": ("{1}_thigh",), "knee": ("{1}_shank",), "ankle": ("{1}_shank_end",),
                         "shoulder": ("{1}_upper_arm",), "elbow": ("{1}_forearm",), "wrist": ("{1}_forearm_end",)})}
_OWN_MESH = {"neck": ("head",), "head": ("head_end",), "spine": ("trunk",),
             **_sided({"hip": ("{1}_thigh",), "knee": ("{1}_shank",), "ankle": ("{1}_foot",),
                       "toe": ("{1}_foot_end",), "shoulder": ("{1}_upper_arm",), "elbow": ("{1}_forearm",),
                       "wrist": ("{1}_hand",)})}

SCHEMES: dict[str, dict[str, tuple[str, ...]]] = {"cmu-asf": _CMU_ASF, "bvh": _BVH, "torchcap-simple": _OWN_SIMPLE,
                                                  "torchcap-mesh": _OWN_MESH}
#: landmarks the hip centre and the scale need: without them a clip is refused
REQUIRED = ("hip_l", "hip_r", "knee_l", "knee_r", "ankle_l", "ankle_r")


def _bare(name: str) -> str:
    """A joint name without a namespace (``mixamorig:Hips`` -> ``Hips``)."""
    return name.rsplit(":", 1)[-1]


def match(joint_names: tuple[str, ...], table: dict[str, tuple[str, ...]]) -> dict[str, int]:
    """``{landmark: joint index}`` for the landmarks of ``table`` this skeleton has (first candidate found)."""
    index: dict[str, int] = {}
    for i, name in enumerate(joint_names):
        index.setdefault(_bare(name), i)
    out = {}
    for landmark, candidates in table.items():
        for candidate in candidates:
            if candidate in index:
                out[landmark] = index[candidate]
                break
    return out


def mapping(joint_names: tuple[str, ...], joints: dict[str, str] | None = None) -> tuple[str, dict[str, int]]:
    """The scheme that maps the most landmarks, and its ``{landmark: joint index}``; ``joints`` (a user's table,
    ``{landmark: joint name}``) overrides and extends it."""
    scored = [(len(match(joint_names, table)), name) for name, table in SCHEMES.items()]
    best = max(scored)[1]
    found = match(joint_names, SCHEMES[best])
    if joints:
        unknown = sorted(set(joints) - set(LANDMARKS))
        if unknown:
            raise TorchcapError(f"joints: unknown landmark {unknown[0]!r} (known: {', '.join(LANDMARKS)})")
        missing = [j for j in joints.values() if _bare(j) not in {_bare(n) for n in joint_names}]
        if missing:
            raise TorchcapError(f"joints: the skeleton has no joint {missing[0]!r}")
        found.update(match(joint_names, {k: (_bare(v),) for k, v in joints.items()}))
        best = "custom" if not max(scored)[0] else f"{best} + custom"
    return best, found


def unmapped(found: dict[str, int]) -> list[str]:
    """The landmarks a mapping lacks (optional ones included)."""
    return [name for name in LANDMARKS if name != "root" and name not in found]


def required_missing(found: dict[str, int]) -> list[str]:
    return [name for name in REQUIRED if name not in found]


__all__ = ["SCHEMES", "REQUIRED", "OPTIONAL", "match", "mapping", "unmapped", "required_missing"]
