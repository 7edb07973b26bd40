"""BVH files: read any clip into a :class:`~torchcap.motions.source.SourceClip`, and write a body's postures as a
BVH of its own segments.

Reading: our own parser (numpy), not bvhio: bvhio is several times slower on long clips, hangs on some truncated
files and numbers lines from each section's start, and every malformed file must be refused with its line
(``docs/motions.md``). bvhio's writer is what the tests use to make "a file from another tool". Braces may stand
anywhere (``JOINT Knee {``); a UTF-8 byte-order mark is skipped.

Rotations: a joint's ``CHANNELS`` are applied in listed order, ``R = R_c1 @ R_c2 @ R_c3`` (degrees); the root's
position channels place it (its ``OFFSET`` is then ignored, as Blender does); position channels of other joints
are ignored (their ``OFFSET`` holds).

Writing: one joint per segment, named after it (spaces as ``_``), at the segment's start; its channels are the
segment's joint angles in the body's own axes and order (:class:`torchcap.bodies.chain.Chain`), so a file read
back gives the postures exactly (to the printed digits). The file is y up as BVH expects (Blender, MotionBuilder):
our ``(x, y, z)`` is written as BVH ``(Z, X, Y)``, a rotation of the axes, so our axes ``x, y, z`` are BVH's
``Z, X, Y``. Lengths in metres.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from torchcap.errors import TorchcapError
from torchcap.motions.source import SourceClip, SourceSkeleton, axis_matrices

_CHANNELS = {f"{a}{kind}": (a.lower(), kind) for a in "XYZ" for kind in ("position", "rotation")}
#: our axis -> the BVH axis it is written as (a cyclic permutation: a proper rotation, y up)
OUR_TO_BVH = {"x": "Z", "y": "X", "z": "Y"}
_NUMBER = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


class _Lines:
    """The hierarchy as logical lines (braces their own, wherever they stand) with the numbers of the lines they
    are on, for a recursive descent; then the physical lines after ``MOTION``."""

    def __init__(self, path: str, lines: list[str]):
        self.path, self.lines = path, lines
        self.items: list[tuple[int, list[str]]] = []
        self.after_motion = len(lines)  # index of the first line after MOTION
        for n, line in enumerate(lines, 1):
            tokens = line.replace("{", " { ").replace("}", " } ").split()
            if tokens and tokens[0].upper() == "MOTION":
                self.items.append((n, tokens))
                self.after_motion = n
                break
            group: list[str] = []
            for token in tokens:
                if token in "{}":
                    self.items += [(n, group)] if group else []
                    self.items.append((n, [token]))
                    group = []
                else:
                    group.append(token)
            self.items += [(n, group)] if group else []
        self.i, self.line = 0, 1

    def fail(self, message: str, line: int | None = None) -> TorchcapError:
        return TorchcapError(f"{self.path}, line {self.line if line is None else line}: {message}")

    def next(self) -> list[str]:
        """The next logical line's tokens (not consumed)."""
        if self.i >= len(self.items):
            raise self.fail("the file ends inside the HIERARCHY section (no MOTION section)", max(1, len(self.lines)))
        self.line = self.items[self.i][0]
        return self.items[self.i][1]

    def take(self) -> list[str]:
        """The next logical line's tokens; :attr:`line` is then its number."""
        tokens = self.next()
        self.i += 1
        return tokens

    def numbers(self, tokens: list[str], count: int, what: str) -> list[float]:
        if len(tokens) != count or not all(_NUMBER.match(t) for t in tokens):
            raise self.fail(f"{what} needs {count} numbers, got {' '.join(tokens) or 'none'!r}")
        return [float(t) for t in tokens]

    def rows(self) -> list[tuple[int, str]]:
        """``(line number, text)`` of the non-blank lines after MOTION."""
        return [(n, line) for n, line in enumerate(self.lines[self.after_motion:], self.after_motion + 1)
                if line.strip()]


def read_bvh(path: str | Path) -> SourceClip:
    """A BVH file as a :class:`SourceClip` (module docstring); a malformed file is refused with its line."""
    src = _Lines(str(path), _read_lines(path))
    tokens = src.take()
    if tokens[0].upper() != "HIERARCHY":
        raise src.fail(f"a BVH file starts with HIERARCHY, not {tokens[0]!r}")
    joints: list[dict] = []
    tokens = src.take()
    if tokens[0].upper() != "ROOT" or len(tokens) < 2:
        raise src.fail("expected 'ROOT <name>' after HIERARCHY")
    _joint(src, " ".join(tokens[1:]), -1, joints)
    tokens = src.take()
    if tokens[0].upper() != "MOTION":
        raise src.fail(f"expected MOTION after the hierarchy, got {' '.join(tokens)!r}" if tokens[0].upper() != "ROOT"
                       else "a second ROOT: only one skeleton per file is read")
    rows = src.rows()
    frames, frame_time = _motion_header(src, rows[:2])
    values = _motion_values(src, rows[2:], frames, sum(len(j["channels"]) for j in joints))
    return _clip(str(path), joints, values, 1.0 / frame_time)


def _read_lines(path: str | Path) -> list[str]:
    try:
        return Path(path).read_text(encoding="utf-8-sig", errors="strict").splitlines()
    except UnicodeDecodeError:
        return Path(path).read_text(encoding="latin-1").splitlines()
    except OSError as err:
        raise TorchcapError(f"cannot read {path}: {err.strerror or err}") from None


def _joint(src: _Lines, name: str, parent: int, joints: list[dict]) -> None:
    """One ROOT/JOINT block (its name already read) and its children, appended in file order."""
    line = src.line  # the ROOT/JOINT line
    if src.take() != ["{"]:
        raise src.fail(f"expected '{{' after joint {name!r}")
    tokens = src.take()
    if tokens[0].upper() != "OFFSET":
        raise src.fail(f"joint {name!r}: expected OFFSET, got {tokens[0]!r}")
    offset = src.numbers(tokens[1:], 3, "OFFSET")
    tokens = src.take()
    if tokens[0].upper() != "CHANNELS" or len(tokens) < 2 or not tokens[1].isdigit():
        raise src.fail(f"joint {name!r}: expected 'CHANNELS <count> <names>'")
    channels = tokens[2:]
    if len(channels) != int(tokens[1]):
        raise src.fail(f"joint {name!r}: CHANNELS says {tokens[1]} but names {len(channels)}")
    bad = [c for c in channels if c.capitalize() not in _CHANNELS]
    if bad:
        raise src.fail(f"joint {name!r}: unknown channel {bad[0]!r} (known: {', '.join(_CHANNELS)})")
    me = len(joints)
    joints.append({"name": name, "parent": parent, "offset": offset, "line": line,
                   "channels": tuple(c.capitalize() for c in channels)})
    while True:
        tokens = src.take()
        head = tokens[0].upper()
        if tokens == ["}"]:
            return
        if head == "JOINT" and len(tokens) >= 2:
            _joint(src, " ".join(tokens[1:]), me, joints)
        elif head == "END" and len(tokens) == 2 and tokens[1].upper() == "SITE":
            _end_site(src, name, me, joints)
        else:
            raise src.fail(f"joint {name!r}: expected JOINT, End Site or '}}', got {' '.join(tokens)!r}")


def _end_site(src: _Lines, name: str, parent: int, joints: list[dict]) -> None:
    line = src.line
    if src.take() != ["{"]:
        raise src.fail("expected '{' after End Site")
    tokens = src.take()
    if tokens[0].upper() != "OFFSET":
        raise src.fail(f"End Site of {name!r}: expected OFFSET")
    offset = src.numbers(tokens[1:], 3, "OFFSET")
    if src.take() != ["}"]:
        raise src.fail(f"End Site of {name!r}: expected '}}'")
    joints.append({"name": f"{name}_end", "parent": parent, "offset": offset, "line": line, "channels": ()})


def _motion_header(src: _Lines, rows: list[tuple[int, str]]) -> tuple[int, float]:
    """``Frames: N`` and ``Frame Time: dt`` from the first two lines after MOTION."""
    if not rows:
        raise src.fail("expected 'Frames: <count>' after MOTION, the file ends", max(1, len(src.lines)))
    n, line = rows[0]
    tokens = line.split()
    if len(tokens) != 2 or tokens[0].lower() != "frames:" or not tokens[1].isdigit():
        raise src.fail(f"expected 'Frames: <count>' after MOTION, got {line.strip()!r}", n)
    if len(rows) < 2:
        raise src.fail("expected 'Frame Time: <seconds>', the file ends", n)
    frames = int(tokens[1])
    n, line = rows[1]
    tokens = line.split()
    if (len(tokens) != 3 or [t.lower() for t in tokens[:2]] != ["frame", "time:"] or not _NUMBER.match(tokens[2])
            or float(tokens[2]) <= 0):
        raise src.fail(f"expected 'Frame Time: <seconds>' (positive), got {line.strip()!r}", n)
    return frames, float(tokens[2])


def _motion_values(src: _Lines, rows: list[tuple[int, str]], frames: int, n_channels: int) -> np.ndarray:
    """``(frames, n_channels)`` the frame lines; a line of the wrong length or a non-number is refused by line."""
    if len(rows) != frames:
        where = rows[frames][0] if len(rows) > frames else len(src.lines)
        raise src.fail(f"'Frames: {frames}' but {len(rows)} frame lines", where)
    if frames == 0:
        raise src.fail("the clip has no frames ('Frames: 0')", len(src.lines))
    try:
        values = np.array(" ".join(line for _, line in rows).split(), dtype=np.float64)
    except ValueError:
        values = np.empty(0)
    if values.size == frames * n_channels and np.isfinite(values).all():
        return values.reshape(frames, n_channels)
    for n, line in rows:  # the slow path only finds the offending line
        tokens = line.split()
        if len(tokens) != n_channels:
            raise src.fail(f"a frame line has {len(tokens)} values, the hierarchy's channels are {n_channels}", n)
        for token in tokens:
            if not _NUMBER.match(token) or not math.isfinite(float(token)):
                raise src.fail(f"{token!r} is not a number", n)
    raise src.fail("unreadable frame values", rows[0][0])  # pragma: no cover - every bad case is found above


def _clip(path: str, joints: list[dict], values: np.ndarray, fps: float) -> SourceClip:
    """The parsed hierarchy and frame values as a clip: each joint's rotation product and the root's path."""
    t = values.shape[0]
    rotations = np.empty((t, len(joints), 3, 3))
    column = 0
    root = np.tile(np.asarray(joints[0]["offset"], dtype=np.float64), (t, 1))
    for k, joint in enumerate(joints):
        rot = np.broadcast_to(np.eye(3), (t, 3, 3))
        for name in joint["channels"]:
            axis, kind = _CHANNELS[name]
            if kind == "rotation":
                rot = rot @ axis_matrices(axis, values[:, column])
            elif k == 0:
                root[:, "xyz".index(axis)] = values[:, column]
            column += 1
        rotations[:, k] = rot
    skeleton = SourceSkeleton(tuple(j["name"] for j in joints), tuple(j["parent"] for j in joints),
                              np.array([j["offset"] for j in joints], dtype=np.float64),
                              tuple(j["line"] for j in joints), path)
    return SourceClip(skeleton, rotations, root, fps, path, "bvh", tuple(j["channels"] for j in joints), values)


# --- writing ---------------------------------------------------------------------------------------------------


def bvh_name(segment: str) -> str:
    """A segment's joint name in our BVH files (a BVH name is one token)."""
    return segment.replace(" ", "_")


def _to_bvh(v) -> tuple[float, float, float]:
    """Our ``(x, y, z)`` as BVH's ``(X, Y, Z)`` (module docstring)."""
    return float(v[1]), float(v[2]), float(v[0])


def write_bvh(body, poses, fps: float, path: str | Path) -> None:
    """Write ``(T, P)`` postures of ``body`` as a BVH of its segments at ``fps`` (module docstring)."""
    import torch

    from torchcap.motions.points import check_poses

    chain = body.chain
    poses = torch.as_tensor(poses, dtype=torch.float64)
    check_poses(body, poses)
    if not (math.isfinite(fps) and fps > 0):
        raise TorchcapError(f"the frame rate must be a positive number of frames per second, got {fps}")
    rest = body(torch.zeros(1, body.n_params, dtype=torch.float64))  # zero angles: every rotation the identity
    starts, ends = rest.starts[0].numpy(), rest.ends[0].numpy()
    names = body.segment_names
    out = ["HIERARCHY"]

    def block(link, depth: int) -> None:
        pad = "\t" * depth
        parent = link.parent
        offset = np.zeros(3) if parent < 0 else starts[link.segment] - starts[parent]
        kind = "ROOT" if parent < 0 else "JOINT"
        channels = ["Xposition", "Yposition", "Zposition"] if parent < 0 else []
        channels += [f"{OUR_TO_BVH[a]}rotation" for a in link.axes]
        out.extend([f"{pad}{kind} {bvh_name(names[link.segment])}", f"{pad}{{",
                    f"{pad}\tOFFSET {' '.join(f'{c:.9g}' for c in _to_bvh(offset))}",
                    f"{pad}\tCHANNELS {len(channels)}{''.join(' ' + c for c in channels)}"])
        children = chain.children(link.segment)
        for child in children:
            block(child, depth + 1)
        if not children:
            tip = _to_bvh(ends[link.segment] - starts[link.segment])
            out.extend([f"{pad}\tEnd Site", f"{pad}\t{{", f"{pad}\t\tOFFSET {' '.join(f'{c:.9g}' for c in tip)}",
                        f"{pad}\t}}"])
        out.append(f"{pad}}}")

    roots = [link for link in chain.links if link.parent < 0]
    block(roots[0], 0)
    columns = [list(chain.position_params)]
    order = _file_order(chain, roots[0])
    columns += [list(link.params) for link in order]
    flat = [c for group in columns for c in group]
    data = poses[:, flat].numpy().copy()
    data[:, :3] = data[:, [1, 2, 0]]  # the root's position as BVH (X, Y, Z)
    data[:, 3:] = np.degrees(data[:, 3:])
    out += ["MOTION", f"Frames: {data.shape[0]}", f"Frame Time: {1.0 / fps:.9g}"]
    out += [" ".join(f"{v:.12g}" for v in row) for row in data]
    Path(path).write_text("\n".join(out) + "\n")


def _file_order(chain, root) -> list:
    """The links in the order their blocks appear in the file (depth first, children in chain order)."""
    order = [root]
    for child in chain.children(root.segment):
        order += _file_order(chain, child)
    return order


def own_poses(body, clip: SourceClip) -> np.ndarray | None:
    """``(T, P)`` the postures of a clip :func:`write_bvh` wrote for this body (same joints, channels in the
    body's axes), read straight from its channels; None for any other skeleton."""
    if clip.kind != "bvh" or clip.values is None:
        return None
    chain = body.chain
    roots = [link for link in chain.links if link.parent < 0]
    order = _file_order(chain, roots[0])
    joints = [name for name in clip.skeleton.names if not name.endswith("_end")]
    if joints != [bvh_name(body.segment_names[link.segment]) for link in order]:
        return None
    expected = [("Xposition", "Yposition", "Zposition") + tuple(f"{OUR_TO_BVH[a]}rotation" for a in order[0].axes)]
    expected += [tuple(f"{OUR_TO_BVH[a]}rotation" for a in link.axes) for link in order[1:]]
    if [c for c, n in zip(clip.channels, clip.skeleton.names) if not n.endswith("_end")] != expected:
        return None
    flat = list(chain.position_params) + [p for link in order for p in link.params]
    poses = np.zeros((clip.n_frames, body.n_params))
    values = clip.values.copy()
    values[:, :3] = values[:, [2, 0, 1]]  # BVH (X, Y, Z) back to our (x, y, z)
    values[:, 3:] = np.radians(values[:, 3:])
    poses[:, flat] = values
    return poses
