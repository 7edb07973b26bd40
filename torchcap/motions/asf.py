"""Acclaim ASF skeletons and AMC motions (the CMU database's format), read into a
:class:`~torchcap.motions.source.SourceClip`.

No well-kept Python reader exists (the ones on PyPI and GitHub are unmaintained scripts), so this is a small one
of our own, tested on hand-written files (``tests/test_clips.py``).

Conventions (the Acclaim spec, as the CMU files use it): a bone's ``direction`` and ``axis`` are in world
coordinates at rest; ``axis a b c XYZ`` gives its frame ``C`` as rotations applied in the listed order
(``C = R_Z(c) @ R_Y(b) @ R_X(a)`` for ``XYZ``); an AMC line gives the bone's ``dof`` values in listed order, applied
in that order, ``M``; the bone turns by ``W = W_parent @ C @ M @ C^-1`` and ends at
``start + length * W @ direction``. The root's ``order`` lists its channels, its ``axis`` the order of its
``orientation``. Lengths and root positions are in units of ``1 / length`` inch (``:units length 0.45``:
metres = value / 0.45 * 0.0254); angles in degrees unless ``angle rad``. The CMU clips are 120 frames per second
(AMC files do not say).

Each bone becomes a joint at its start (its parent bone's end); a bone without children gets an end site
``<bone>_end``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from torchcap.errors import TorchcapError
from torchcap.motions.source import SourceClip, SourceSkeleton, axis_matrices

AMC_FPS = 120.0
INCH_M = 0.0254


def _fail(path, line: int, message: str) -> TorchcapError:
    return TorchcapError(f"{path}, line {line}: {message}")


def _lines(path: str | Path) -> list[str]:
    try:
        return Path(path).read_text(encoding="latin-1").splitlines()
    except OSError as err:
        raise TorchcapError(f"cannot read {path}: {err.strerror or err}") from None


def _floats(path, line: int, tokens: list[str], count: int, what: str) -> list[float]:
    try:
        values = [float(t) for t in tokens]
    except ValueError:
        raise _fail(path, line, f"{what}: {' '.join(tokens)!r} are not numbers") from None
    if len(values) != count:
        raise _fail(path, line, f"{what} needs {count} numbers, got {len(values)}")
    return values


def _rotation(path, line: int, angles: list[float], order: str, degrees: bool = True) -> np.ndarray:
    """``(3, 3)`` the rotations by ``angles`` (degrees, or radians) about the axes of ``order`` (e.g. ``XYZ``),
    applied in order."""
    if sorted(order.upper()) != ["X", "Y", "Z"] or len(order) != 3:
        raise _fail(path, line, f"an axis order is three of X, Y, Z, got {order!r}")
    out = np.eye(3)
    for angle, axis in zip(angles, order.lower()):
        out = axis_matrices(axis, np.array([angle if degrees else np.degrees(angle)]))[0] @ out
    return out


def read_asf(path: str | Path) -> dict:
    """An ASF skeleton: ``{"bones": {name: {...}}, "children": {name: [names]}, "root": {...}, "scale": m per unit,
    "degrees": bool, "lines": {name: line}}``."""
    lines = _lines(path)
    section, bone = None, None
    out: dict[str, Any] = {"bones": {}, "children": {}, "root": {}, "scale": INCH_M, "degrees": True, "lines": {},
                           "hierarchy_lines": {}, "path": str(path)}
    for n, raw in enumerate(lines, 1):
        tokens = raw.split()
        if not tokens or tokens[0].startswith("#"):
            continue
        if tokens[0].startswith(":"):
            section = tokens[0][1:].lower()
            out.setdefault(f"{section}_line", n)
            continue
        if section == "units":
            _unit(path, n, tokens, out)
        elif section == "root":
            _root_key(path, n, tokens, out["root"])
        elif section == "bonedata":
            bone = _bone_line(path, n, tokens, bone, out)
        elif section == "hierarchy" and tokens[0] not in ("begin", "end"):
            parent = tokens[0]
            if parent != "root" and parent not in out["bones"]:
                raise _fail(path, n, f"hierarchy names {parent!r}, which :bonedata does not define")
            for child in tokens[1:]:
                if child not in out["bones"]:
                    raise _fail(path, n, f"hierarchy names {child!r}, which :bonedata does not define")
                out["children"].setdefault(parent, []).append(child)
                out["hierarchy_lines"].setdefault(child, n)
    if not out["bones"]:
        raise _fail(path, len(lines), "no :bonedata bones: not an ASF skeleton")
    if "root" not in out["children"]:
        raise _fail(path, len(lines), "no :hierarchy line starting with root")
    return out


def _unit(path, n: int, tokens: list[str], out: dict) -> None:
    if tokens[0] == "length":
        unit = _floats(path, n, tokens[1:], 1, "length")[0]
        if not unit > 0:
            raise _fail(path, n, f"length must be positive, got {unit}")
        out["scale"] = INCH_M / unit
    elif tokens[0] == "angle":
        if len(tokens) != 2 or not tokens[1].lower().startswith(("deg", "rad")):
            raise _fail(path, n, f"angle must be deg or rad, got {' '.join(tokens[1:]) or 'nothing'!r}")
        out["degrees"] = tokens[1].lower().startswith("deg")


def _root_key(path, n: int, tokens: list[str], root: dict) -> None:
    key, rest = tokens[0].lower(), tokens[1:]
    if key == "order":
        known = {f"{k}{a}" for k in "TR" for a in "XYZ"}
        bad = [t for t in rest if t.upper() not in known]
        if bad:
            raise _fail(path, n, f"root order: unknown channel {bad[0]!r} (known: TX TY TZ RX RY RZ)")
        root["order"] = [t.upper() for t in rest]
    elif key == "axis":
        if len(rest) != 1:
            raise _fail(path, n, "root axis needs an order such as XYZ")
        root["axis"] = rest[0].upper()
    elif key in ("position", "orientation"):
        root[key] = _floats(path, n, rest, 3, f"root {key}")


def _bone_line(path, n: int, tokens: list[str], bone: dict | None, out: dict) -> dict | None:
    key = tokens[0].lower()
    if key == "begin":
        return {"line": n, "dof": [], "axis": [0.0, 0.0, 0.0], "order": "XYZ", "direction": [0.0, 0.0, 0.0],
                "length": 0.0}
    if bone is None:
        if key == "limits" or tokens[0].startswith("("):
            return None
        raise _fail(path, n, f"{tokens[0]!r} outside a bone's begin ... end")
    if key == "end":
        if "name" not in bone:
            raise _fail(path, n, "a bone without a name")
        out["bones"][bone["name"]] = bone
        out["lines"][bone["name"]] = bone["line"]
        return None
    if key == "name":
        if len(tokens) != 2:
            raise _fail(path, n, "a bone's name is one word")
        bone["name"] = tokens[1]
    elif key == "direction":
        bone["direction"] = _floats(path, n, tokens[1:], 3, "direction")
    elif key == "length":
        bone["length"] = _floats(path, n, tokens[1:], 1, "length")[0]
    elif key == "axis":
        bone["axis"] = _floats(path, n, tokens[1:4], 3, "axis")
        bone["order"] = tokens[4].upper() if len(tokens) > 4 else "XYZ"
        _rotation(path, n, bone["axis"], bone["order"])
    elif key == "dof":
        bad = [t for t in tokens[1:] if t.lower() not in ("rx", "ry", "rz", "tx", "ty", "tz", "l")]
        if bad:
            raise _fail(path, n, f"dof: unknown channel {bad[0]!r} (known: rx ry rz, tx ty tz, l)")
        bone["dof"] = [t.lower() for t in tokens[1:]]
    return bone


def read_amc(path: str | Path, skeleton: dict) -> dict[str, np.ndarray]:
    """An AMC motion: ``{bone: (T, dof) values}`` (``"root"`` by its order), frames in file order."""
    lines = _lines(path)
    dofs = {name: len(b["dof"]) for name, b in skeleton["bones"].items()}
    dofs["root"] = len(skeleton["root"].get("order", ["TX", "TY", "TZ", "RX", "RY", "RZ"]))
    frames: list[dict[str, list[float]]] = []
    for n, raw in enumerate(lines, 1):
        tokens = raw.split()
        if not tokens or tokens[0].startswith(("#", ":")):
            continue
        if len(tokens) == 1 and tokens[0].isdigit():
            frames.append({})
            continue
        if not frames:
            raise _fail(path, n, f"{tokens[0]!r} before the first frame number")
        name = tokens[0]
        if name not in dofs:
            raise _fail(path, n, f"joint {name!r} is not in the skeleton {skeleton['path']}")
        frames[-1][name] = _floats(path, n, tokens[1:], dofs[name], f"joint {name!r}")
    if not frames:
        raise _fail(path, len(lines), "no frames: not an AMC motion")
    return {name: np.array([f.get(name, [0.0] * count) for f in frames], dtype=np.float64).reshape(len(frames), count)
            for name, count in dofs.items()}


def amc_clip(amc_path: str | Path, asf_path: str | Path, fps: float = AMC_FPS) -> SourceClip:
    """An AMC motion on its ASF skeleton as a clip (module docstring), lengths in metres."""
    skeleton = read_asf(asf_path)
    values = read_amc(amc_path, skeleton)
    order = _tree_order(skeleton)
    bones, scale, deg = skeleton["bones"], skeleton["scale"], skeleton["degrees"]
    t = values["root"].shape[0]
    names, parents, offsets, lines = ["root"], [-1], [np.zeros(3)], [skeleton.get("root_line", 1)]
    rotations = [_root_rotation(skeleton, values["root"], deg)]
    root = _root_position(skeleton, values["root"]) * scale
    place = {"root": 0}
    for name, parent in order:
        bone = bones[name]
        place[name] = len(names)
        names.append(name)
        parents.append(place[parent])
        offsets.append(np.zeros(3) if parent == "root" else _vector(bones[parent]) * scale)
        lines.append(skeleton["lines"][name])
        c = _rotation(asf_path, bone["line"], bone["axis"], bone["order"], deg)
        rotations.append(c @ _dof_rotation(bone["dof"], values[name], deg) @ c.T)
        if not skeleton["children"].get(name):
            names.append(f"{name}_end")
            parents.append(place[name])
            offsets.append(_vector(bone) * scale)
            lines.append(skeleton["lines"][name])
            rotations.append(np.broadcast_to(np.eye(3), (t, 3, 3)))
    sk = SourceSkeleton(tuple(names), tuple(parents), np.array(offsets), tuple(lines), str(asf_path))
    return SourceClip(sk, np.stack(rotations, 1), root, fps, str(amc_path), "amc")


def _tree_order(skeleton: dict) -> list[tuple[str, str]]:
    """``(bone, parent)`` pairs depth first from the root, every parent before its children; a bone reached twice
    (a cycle, or two parents) is refused."""
    out, stack = [], [(child, "root") for child in reversed(skeleton["children"]["root"])]
    seen: set[str] = set()
    while stack:
        name, parent = stack.pop()
        if name in seen:
            raise _fail(skeleton["path"], skeleton["hierarchy_lines"].get(name, 1),
                        f"the hierarchy reaches bone {name!r} twice (under {parent!r}): not a tree")
        seen.add(name)
        out.append((name, parent))
        stack += [(child, name) for child in reversed(skeleton["children"].get(name, []))]
    return out


def _vector(bone: dict) -> np.ndarray:
    d = np.asarray(bone["direction"], dtype=np.float64)
    norm = np.linalg.norm(d)
    return d / norm * bone["length"] if norm > 0 else np.zeros(3)


def _dof_rotation(dof: list[str], values: np.ndarray, degrees: bool) -> np.ndarray:
    """``(T, 3, 3)`` the rotation channels of a bone's ``dof`` values ``(T, D)``, applied in listed order."""
    out = np.broadcast_to(np.eye(3), (values.shape[0], 3, 3))
    for k, channel in enumerate(dof):
        if channel.startswith("r"):
            angle = values[:, k] if degrees else np.degrees(values[:, k])
            out = axis_matrices(channel[1], angle) @ out
    return out


def _root_rotation(skeleton: dict, values: np.ndarray, degrees: bool) -> np.ndarray:
    root = skeleton["root"]
    order = root.get("order", ["TX", "TY", "TZ", "RX", "RY", "RZ"])
    c = _rotation(skeleton["path"], 1, root.get("orientation", [0.0, 0.0, 0.0]), root.get("axis", "XYZ"), degrees)
    dof = [f"r{ch[1].lower()}" if ch[0] == "R" else "t" for ch in order]
    return c @ _dof_rotation(dof, values, degrees) @ c.T


def _root_position(skeleton: dict, values: np.ndarray) -> np.ndarray:
    order = skeleton["root"].get("order", ["TX", "TY", "TZ", "RX", "RY", "RZ"])
    out = np.tile(np.asarray(skeleton["root"].get("position", [0.0, 0.0, 0.0]), dtype=np.float64), (len(values), 1))
    for k, channel in enumerate(order):
        if channel[0] == "T":
            out[:, "XYZ".index(channel[1])] = values[:, k]
    return out


def skeleton_for(amc_path: str | Path, skeleton: str | Path | None = None) -> Path:
    """The ASF of an AMC: ``skeleton`` if given, else ``<folder>/<prefix>.asf`` (the name before the first ``_``,
    the CMU convention), else the only ``.asf`` in the folder."""
    amc = Path(amc_path)
    if skeleton is not None:
        return Path(skeleton)
    folder = amc.parent
    prefix = folder / f"{amc.stem.split('_')[0]}.asf"
    if prefix.is_file():
        return prefix
    found = sorted(folder.glob("*.asf"))
    if len(found) == 1:
        return found[0]
    raise TorchcapError(f"{amc}: no skeleton for it: give skeleton = \"FILE.asf\" (neither {prefix.name} nor a single "
                        f".asf is in {folder}{'; found ' + ', '.join(f.name for f in found) if found else ''})")
