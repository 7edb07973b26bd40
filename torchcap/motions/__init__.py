"""Motions from files: BVH (:mod:`~torchcap.motions.bvh`) and ASF/AMC (:mod:`~torchcap.motions.asf`) clips
retargeted to a body (:mod:`~torchcap.motions.retarget`), wherever a built-in motion's name is taken.

A motion is a built-in name (``"walk"``) or a :class:`MotionSpec`: a file and how to bring it in, written in a
sweep config as a path (``"clips/dance.bvh"``, relative to the config) or a table
``{ file = "...", skeleton = "...", fps = 25, frames = "0:120", place = "centre", joints = {...}, label = "..." }``.
Results name a file's motion by its ``label`` (the file's name unless given). Retargeted clips are kept per
process (:func:`load`), so a sweep reads each once.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import torch

from torchcap.errors import TorchcapError

SUFFIXES = (".bvh", ".amc")
DEFAULT_FPS = 25.0
PLACES = ("centre", "keep", "rig")
_KEYS = ("file", "skeleton", "fps", "frames", "place", "joints", "label")


@dataclass(frozen=True)
class MotionSpec:
    """A clip from a file and how it is brought in (module docstring).

    Attributes:
        file: absolute path of the ``.bvh`` or ``.amc``; skeleton: the ``.asf`` of an AMC (absolute), else None.
        label: the motion's name in results and reports.
        fps: the rate the clip is resampled to (frames per second).
        frames: frames kept after resampling (``"a:b"``), or None for all.
        place: ``"centre"`` or ``"keep"`` (:mod:`torchcap.motions.retarget`); None: ``"centre"``, but ``"keep"``
            for a BVH torchcap wrote for the body (its postures are already in the studio); ``"rig"``: centred, then
            moved under the point each rig's optical axes pass nearest (:func:`at_rig`, by the sweep).
        joints: ``(landmark, joint name)`` pairs overriding the naming scheme.
        bounds: the carving bounds ``place = "keep"`` must stay in, or None.
        digest: the file contents' hash (a changed file is another motion: sweeps do not resume into it); empty
            for a file that is not there (:func:`parse` with ``missing_ok``).
    """

    file: str
    label: str
    skeleton: str | None = None
    fps: float = DEFAULT_FPS
    frames: str | None = None
    place: str | None = None
    joints: tuple[tuple[str, str], ...] = ()
    bounds: tuple[float, ...] | None = None
    digest: str = ""

    def settings(self) -> dict:
        """What identifies the motion in a sweep's settings (no absolute paths: a moved folder still resumes)."""
        return {"label": self.label, "fps": self.fps, "frames": self.frames, "place": self.place,
                "joints": dict(self.joints), "digest": self.digest}


Motion = str | MotionSpec


def is_file(value: object) -> bool:
    """Whether a motion given as a string names a file (by its suffix)."""
    return isinstance(value, str) and value.lower().endswith(SUFFIXES)


def label(motion: Motion) -> str:
    return motion.label if isinstance(motion, MotionSpec) else motion


def parse(value, base: str | Path = ".", where: str = "motion", bounds=None, missing_ok: bool = False) -> Motion:
    """A motion as a config or the command line gives it: a built-in name, a file path (relative to ``base``) or
    a table (module docstring). A file that does not exist or a bad key is refused, naming ``where``; with
    ``missing_ok`` a missing file gives a spec without a digest (a report of a sweep whose clip is elsewhere)."""
    if isinstance(value, str) and not is_file(value):
        return value
    table = {"file": value} if isinstance(value, str) else value
    if not isinstance(table, dict):
        raise TorchcapError(f"{where}: a motion is a name, a .bvh/.amc path or a table, got {value!r}")
    if "name" in table:
        return _builtin_table(table, where)
    unknown = sorted(set(table) - set(_KEYS))
    if unknown:
        raise TorchcapError(f"{where}: unknown key {unknown[0]!r} in a motion table (known: {', '.join(_KEYS)})")
    file = table.get("file")
    if not isinstance(file, str) or not is_file(file):
        raise TorchcapError(f"{where}: a motion table needs file = \"....bvh\" or \"....amc\", got {file!r}")
    given = table.get("skeleton")
    if "skeleton" in table and not file.lower().endswith(".amc"):
        raise TorchcapError(f"{where}: skeleton is for an .amc clip (a BVH holds its own), in {file}")
    try:
        path = _existing(Path(base) / file, where)
        skeleton = None
        if path.suffix.lower() == ".amc":
            from torchcap.motions.asf import skeleton_for

            skeleton = str(_existing(skeleton_for(path, Path(base) / given if given else None), where))
        digest = _digest(path, skeleton)
    except TorchcapError:
        if not missing_ok:
            raise
        path, skeleton, digest = (Path(base) / file).resolve(), given and str((Path(base) / given).resolve()), ""
    return MotionSpec(file=str(path), label=_label(table, path, where), skeleton=skeleton,
                      fps=_fps(table, where), frames=_frames(table, where), place=_place(table, where),
                      joints=_joints(table, where), bounds=None if bounds is None else tuple(bounds), digest=digest)


def _builtin_table(table: dict, where: str) -> str:
    """A built-in motion's table: its name (its place is the sweep's business: :func:`place_of`)."""
    extra = sorted(set(table) - {"name", "place"})
    if extra:
        raise TorchcapError(f"{where}: a built-in motion's table takes name and place, not {extra[0]!r}")
    if table.get("place", "origin") not in ("origin", "rig"):
        raise TorchcapError(f"{where}: a built-in motion's place is \"origin\" (where it was made) or \"rig\", got "
                            f"{table['place']!r}")
    if not isinstance(table["name"], str):
        raise TorchcapError(f"{where}: name must be a built-in motion's name, got {table['name']!r}")
    return table["name"]


def place_of(value) -> str | None:
    """The ``place`` a motion's entry in a config asks for (``"rig"``, ``"origin"``, ...), or None."""
    return value.get("place") if isinstance(value, dict) else None


def at_rig(poses: torch.Tensor, point_xy: tuple[float, float], position_params: tuple[int, int, int]) -> torch.Tensor:
    """``(T, P)`` postures moved as a whole so that their path (the root's, its bounding box's centre) is under
    ``point_xy`` (m), heights unchanged."""
    x, y, _ = position_params
    out = poses.clone()
    xy = out[:, [x, y]]
    out[:, [x, y]] = xy - (xy.amax(0) + xy.amin(0)) / 2 + torch.tensor(point_xy, dtype=out.dtype)
    return out


def _existing(path: Path, where: str) -> Path:
    if not path.is_file():
        raise TorchcapError(f"{where}: no such file {path.resolve()}")
    return path.resolve()


def _label(table: dict, path: Path, where: str) -> str:
    name = table.get("label", path.name)
    if not isinstance(name, str) or not name or any(c in name for c in "/\\,"):
        raise TorchcapError(f"{where}: label must be a name without '/', '\\' or ',', got {name!r}")
    return name


def _fps(table: dict, where: str) -> float:
    fps = table.get("fps", DEFAULT_FPS)
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not 1 <= fps <= 1000:
        raise TorchcapError(f"{where}: fps must be a rate in frames per second (1 to 1000), got {fps!r}")
    return float(fps)


def _frames(table: dict, where: str) -> str | None:
    frames = table.get("frames")
    if frames is None:
        return None
    from torchcap.io import parse_frames

    if not isinstance(frames, str):
        raise TorchcapError(f"{where}: frames must be a range string like \"0:120\", got {frames!r}")
    try:
        parse_frames(frames)
    except TorchcapError as err:
        raise TorchcapError(f"{where}: frames: {err}") from None
    return frames


def _place(table: dict, where: str) -> str | None:
    place = table.get("place")
    if place is None:
        return None
    if place not in PLACES:
        raise TorchcapError(f"{where}: place must be one of {', '.join(PLACES)}, got {place!r}")
    return place


def _joints(table: dict, where: str) -> tuple[tuple[str, str], ...]:
    joints = table.get("joints", {})
    if not isinstance(joints, dict) or not all(isinstance(v, str) for v in joints.values()):
        raise TorchcapError(f"{where}: joints must be a table {{landmark = \"joint name\"}}, got {joints!r}")
    from torchcap.bodies.chain import LANDMARKS

    unknown = sorted(set(joints) - set(LANDMARKS))
    if unknown:
        raise TorchcapError(f"{where}: joints: unknown landmark {unknown[0]!r} (known: {', '.join(LANDMARKS)})")
    return tuple(sorted(joints.items()))


def _digest(path: Path, skeleton: str | None) -> str:
    h = hashlib.sha1(path.read_bytes())
    if skeleton:
        h.update(Path(skeleton).read_bytes())
    return h.hexdigest()[:16]


def read_clip(spec: MotionSpec):
    """The file of ``spec`` as a :class:`~torchcap.motions.source.SourceClip` at the file's own rate."""
    if spec.file.lower().endswith(".amc"):
        from torchcap.motions.asf import amc_clip

        assert spec.skeleton is not None
        return amc_clip(spec.file, spec.skeleton)
    from torchcap.motions.bvh import read_bvh

    return read_bvh(spec.file)


_KEPT: dict[tuple, object] = {}
_KEEP = 16


def load(body, spec: MotionSpec):
    """``spec`` retargeted to ``body`` (:class:`~torchcap.motions.retarget.Retargeted`), once per process and kind
    of body (bodies of one class and name retarget alike); the last :data:`_KEEP` are kept."""
    key = (type(body), body.name, spec)
    if key not in _KEPT:
        if len(_KEPT) >= _KEEP:
            _KEPT.pop(next(iter(_KEPT)))
        _KEPT[key] = retargeted(body, spec)
    return _KEPT[key]


def retargeted(body, spec: MotionSpec):
    """:func:`load` without keeping the result: the file read and retargeted again."""
    from torchcap.io import parse_frames
    from torchcap.motions.retarget import retarget

    clip = read_clip(spec).resampled(spec.fps)
    place = "centre" if spec.place == "rig" else spec.place  # a rig's placement moves the centred clip (at_rig)
    result = retarget(body, clip, dict(spec.joints) or None, place, parse_frames(spec.frames), spec.bounds)
    result.poses.requires_grad_(False)
    return result



def poses(body, motion: Motion) -> torch.Tensor:
    """``(T, P)`` the true postures of a built-in motion or a file's (a copy: callers may change it)."""
    if isinstance(motion, MotionSpec):
        return load(body, motion).poses.clone()
    return body.motion(motion)


def describe(clip, result, spec, body=None) -> list[str]:
    """Lines saying what a clip holds and what retargeting did (:func:`torchcap.motions.info.describe`)."""
    from torchcap.motions.info import describe as lines

    return lines(clip, result, spec, body)


__all__ = ["describe", "at_rig", "place_of", "MotionSpec", "Motion", "SUFFIXES", "DEFAULT_FPS", "is_file", "label",
           "parse", "read_clip", "load", "retargeted", "poses"]
