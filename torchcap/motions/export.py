"""Writing a motion out for other tools: joint centres as CSV, TRC and C3D, the dummy's animated surface as GLB.

Every writer takes a body, ``(T, P)`` postures, the frame rate ``fps`` (frames per second) and a path; frame ``k``
is at time ``k / fps`` s. :func:`write` picks the writer by the path's suffix (``.bvh`` goes to
:func:`torchcap.motions.bvh.write_bvh`). The points are the body's named joint centres
(:func:`torchcap.motions.points.joint_centres`).

Frames of reference
-------------------
* CSV and C3D: torchcap's world (:mod:`torchcap.bodies.simple.model`: z up, the dummy faces +x at heading 0),
  which is also the usual C3D lab frame (z vertical).
* TRC (OpenSim, Pose2Sim) and GLB (glTF 2.0): y up, as OpenSim and the glTF specification expect: every point,
  and every frame in the GLB, is first turned by :data:`Z_UP_TO_Y_UP`, the proper rotation of -90 degrees about
  x, ``(x, y, z) -> (x, z, -y)``. The dummy then faces +X with its right side to +Z, OpenSim's axes.

Units: metres in CSV and GLB, millimetres in TRC and C3D.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from torchcap.errors import TorchcapError
from torchcap.motions.points import check_poses, joint_centres

#: The proper rotation taking torchcap's z-up world to a y-up one (module docstring): ``y_up = Z_UP_TO_Y_UP @ z_up``.
Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def _check(body, poses: torch.Tensor, fps: float) -> torch.Tensor:
    """``poses`` as float64 on the CPU, after checking them and ``fps`` (user input: :class:`TorchcapError`)."""
    check_poses(body, poses)
    if not (math.isfinite(fps) and fps > 0):
        raise TorchcapError(f"the frame rate must be a positive number of frames per second, got {fps}")
    return poses.detach().to("cpu", torch.float64)


def _points(body, poses: torch.Tensor, fps: float) -> tuple[list[str], np.ndarray]:
    """Names and ``(T, K, 3)`` joint centres (m, z up) of checked postures."""
    names, points = joint_centres(body, _check(body, poses, fps))
    return names, points.numpy()


# --- joint centres ------------------------------------------------------------------------------------------
def write_points_csv(body, poses: torch.Tensor, fps: float, path: str | Path) -> None:
    """Joint centres as CSV: ``frame`` (from 0), ``time`` (s), then ``<name>_x, <name>_y, <name>_z`` per point (m,
    torchcap's z-up world) for ``(T, P)`` postures."""
    import pandas as pd

    names, points = _points(body, poses, fps)
    n = points.shape[0]
    columns = [f"{name}_{axis}" for name in names for axis in "xyz"]
    table = pd.DataFrame(points.reshape(n, -1), columns=columns)
    table.insert(0, "time", np.arange(n) / fps)
    table.insert(0, "frame", np.arange(n))
    table.to_csv(path, index=False, float_format="%.9g")


def write_trc(body, poses: torch.Tensor, fps: float, path: str | Path) -> None:
    """Joint centres as an OpenSim / Pose2Sim TRC marker file: tab-separated, in mm, y up (:data:`Z_UP_TO_Y_UP`).

    The five header lines OpenSim's reader checks (``PathFileType 4 (X/Y/Z) <file name>``; the keys ``DataRate
    CameraRate NumFrames NumMarkers Units OrigDataRate OrigDataStartFrame OrigNumFrames`` and their values; ``Frame#
    Time`` and the marker names, each followed by three tabs; ``X1 Y1 Z1 X2 ...``), then one row per frame: the
    frame number (from 1, as OpenSim counts), the time (s) and three coordinates per marker (mm, to 1e-6 mm).
    """
    names, points = _points(body, poses, fps)
    n, k = points.shape[:2]
    mm = 1000.0 * points @ Z_UP_TO_Y_UP.T  # (T, K, 3)
    rate = f"{fps:.10g}"
    header = [
        f"PathFileType\t4\t(X/Y/Z)\t{Path(path).name}",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
        "\t".join([rate, rate, str(n), str(k), "mm", rate, "1", str(n)]),
        "Frame#\tTime\t" + "".join(f"{name}\t\t\t" for name in names),
        "\t\t" + "\t".join(f"{axis}{i}" for i in range(1, k + 1) for axis in "XYZ"),
    ]
    rows = np.concatenate([np.arange(1, n + 1)[:, None], (np.arange(n) / fps)[:, None], mm.reshape(n, -1)], 1)
    with open(path, "w", newline="\n") as out:
        out.write("\n".join(header) + "\n")
        np.savetxt(out, rows, fmt=["%d", "%.9g"] + ["%.6f"] * (3 * k), delimiter="\t")


def write_c3d(body, poses: torch.Tensor, fps: float, path: str | Path) -> None:
    """Joint centres as a C3D file: point labels the joint-centre names, ``POINT:RATE`` ``fps``, ``POINT:UNITS``
    ``mm``, float storage (``POINT:SCALE`` -1), torchcap's z-up world."""
    # ezc3d (pyomeca; C++ core, regular releases, the library OpenSim's C3D reader uses) rather than the pure-python
    # c3d package: it fills in and checks the whole parameter section from the labels, rate and units given
    import ezc3d

    names, points = _points(body, poses, fps)
    n, k = points.shape[:2]
    c3d = ezc3d.c3d()
    point = c3d["parameters"]["POINT"]
    point["RATE"]["value"] = [float(fps)]
    point["UNITS"]["value"] = ["mm"]
    point["LABELS"]["value"] = list(names)
    data = np.ones((4, k, n))  # homogeneous coordinates, (4, K, T) as ezc3d lays them out
    data[:3] = (1000.0 * points).transpose(2, 1, 0)
    c3d["data"]["points"] = data
    c3d.write(str(path))


# --- the animated surface -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class SkinnedSurface:
    """A body's triangle surface bound rigidly to its segments, each vertex in its segment's local frame.

    The posed vertex ``v`` of segment ``j = vertex_segments[v]`` is ``frames[j] @ local_vertices[v] + starts[j]``
    with the skeleton's ``frames`` and ``starts`` (:class:`torchcap.bodies.base.Body`).

    Attributes:
        local_vertices: ``(V, 3)`` float64, m.
        faces: ``(F, 3)`` vertex indices (outward orientation).
        vertex_segments: ``(V,)`` the segment each vertex moves with.
    """

    local_vertices: np.ndarray
    faces: np.ndarray
    vertex_segments: np.ndarray


def _concatenate(parts: list[tuple[int, np.ndarray, np.ndarray]]) -> SkinnedSurface:
    """One surface from ``(segment, local vertices (V_i, 3), faces (F_i, 3))`` parts."""
    offsets = np.cumsum([0] + [len(v) for _, v, _ in parts])
    return SkinnedSurface(np.concatenate([v for _, v, _ in parts]).astype(np.float64),
                          np.concatenate([f + o for (_, _, f), o in zip(parts, offsets)]).astype(np.int64),
                          np.concatenate([np.full(len(v), j) for j, v, _ in parts]).astype(np.int64))


def _simple_surface(body) -> SkinnedSurface:
    """The simple dummy's 14 closed solids, already in their segments' frames."""
    from torchcap.bodies.simple.meshes import solid_meshes

    return _concatenate([(j, np.asarray(m.vertices), np.asarray(m.faces)) for j, m in enumerate(solid_meshes(body))])


def _mesh_surface(body) -> SkinnedSurface:
    """The mesh dummy's one closed surface: its frames are the rotations from rest, about the joints."""
    segments = body.vertex_segments
    local = body.rest_vertices - body.rest_joints[segments]
    return SkinnedSurface(local.numpy().astype(np.float64), body.faces.numpy().astype(np.int64),
                          segments.numpy().astype(np.int64))


def _stick_surface(body) -> SkinnedSurface:
    """Any body: a 12-sided cylinder about each segment's axis, of its axis radius (at least 1 cm)."""
    import trimesh

    with torch.no_grad():
        rest = body(body.standing_pose()[None].to(torch.float64))
    axes = torch.einsum("jik,ji->jk", rest.frames[0], rest.ends[0] - rest.starts[0]).numpy()  # (J, 3) local
    radii = body.axis_radii.detach().to(torch.float64).clamp_min(0.01).numpy()
    parts = []
    for j, axis in enumerate(axes):
        if np.linalg.norm(axis) > 1e-6:
            tube = trimesh.creation.cylinder(radius=float(radii[j]), segment=[np.zeros(3), axis], sections=12)
            parts.append((j, np.asarray(tube.vertices), np.asarray(tube.faces)))
    return _concatenate(parts)


#: The bodies whose own surface the GLB carries, by body name; any other body gets :func:`_stick_surface`.
SURFACES: dict[str, Callable[..., SkinnedSurface]] = {"simple": _simple_surface, "mesh": _mesh_surface}


def skinned_surface(body) -> SkinnedSurface:
    """The surface :func:`write_glb` animates: the body's own (:data:`SURFACES`) or a stick figure."""
    return SURFACES.get(body.name, _stick_surface)(body)


def _quaternions(rotations: np.ndarray) -> np.ndarray:
    """``(T, J, 3, 3)`` rotations to ``(T, J, 4)`` glTF quaternions ``(x, y, z, w)``, signs kept continuous over
    ``T`` (interpolation between samples then takes the short way round)."""
    from scipy.spatial.transform import Rotation

    t, j = rotations.shape[:2]
    quats = Rotation.from_matrix(rotations.reshape(-1, 3, 3)).as_quat().reshape(t, j, 4)
    flips = np.where((quats[1:] * quats[:-1]).sum(-1) < 0, -1.0, 1.0)  # against the uncorrected predecessor
    quats[1:] *= np.cumprod(flips, axis=0)[..., None]
    return quats


class _GlbBuffer:
    """The binary chunk of a GLB, one buffer view and accessor per array, each view aligned to 4 bytes."""

    _COMPONENTS = {np.dtype(np.float32): 5126, np.dtype(np.uint32): 5125, np.dtype(np.uint16): 5123,
                   np.dtype(np.uint8): 5121}
    _TYPES = {1: "SCALAR", 3: "VEC3", 4: "VEC4", 16: "MAT4"}

    def __init__(self) -> None:
        self.blob = bytearray()
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def add(self, array: np.ndarray, target: int | None = None, bounds: bool = False) -> int:
        """Append ``(count, width)`` or ``(count,)`` elements (a MAT4 already flattened column by column); returns
        the accessor's index. ``bounds``: record min and max (positions and animation times need them)."""
        array = np.ascontiguousarray(array)
        count = array.shape[0]
        width = 1 if array.ndim == 1 else array.shape[1]
        view = {"buffer": 0, "byteOffset": len(self.blob), "byteLength": array.nbytes}
        if target is not None:
            view["target"] = target
        self.blob += array.tobytes()
        self.blob += bytes(-len(self.blob) % 4)
        accessor = {"bufferView": len(self.views), "componentType": self._COMPONENTS[array.dtype], "count": count,
                    "type": self._TYPES[width]}
        if bounds:
            flat = array.reshape(count, width)
            accessor["min"], accessor["max"] = flat.min(0).tolist(), flat.max(0).tolist()
        self.views.append(view)
        self.accessors.append(accessor)
        return len(self.accessors) - 1


def _glb_bytes(document: dict, blob: bytes) -> bytes:
    """The GLB container: 12-byte header, the JSON chunk (padded with spaces), the BIN chunk (padded with zeros)."""
    text = json.dumps(document, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    blob = blob + bytes(-len(blob) % 4)
    total = 12 + 8 + len(text) + 8 + len(blob)
    return (struct.pack("<III", 0x46546C67, 2, total) + struct.pack("<II", len(text), 0x4E4F534A) + text
            + struct.pack("<II", len(blob), 0x004E4942) + blob)


def write_glb(body, poses: torch.Tensor, fps: float, path: str | Path) -> None:
    """The body's surface animated through ``(T, P)`` postures, as a glTF 2.0 binary (GLB), y up, metres.

    One node per segment (children of a ``skeleton`` node), each with a translation and a rotation channel
    sampled at every frame (``LINEAR``, times ``k / fps``): the segment's ``starts`` and ``frames`` turned y up
    (:data:`Z_UP_TO_Y_UP`). The surface (:func:`skinned_surface`) is skinned with the segments as joints, each
    vertex weighted 1 to its segment, so triangles spanning two segments stretch and stay connected. The nodes'
    own transforms, the vertex positions and the inverse bind matrices are those of the standing posture: a
    viewer that does not play the animation shows the dummy standing.
    """
    poses = _check(body, poses, fps)
    surface = skinned_surface(body)
    n, n_segments = poses.shape[0], body.n_segments
    with torch.no_grad():
        rest, skeleton = body(body.standing_pose()[None].to(torch.float64)), body(poses)
    up = Z_UP_TO_Y_UP
    rest_rot, rest_pos = up @ rest.frames[0].numpy(), rest.starts[0].numpy() @ up.T  # (J, 3, 3), (J, 3)
    rot, pos = up @ skeleton.frames.numpy(), skeleton.starts.numpy() @ up.T  # (T, J, 3, 3), (T, J, 3)
    seg = surface.vertex_segments
    bind_vertices = np.einsum("vij,vj->vi", rest_rot[seg], surface.local_vertices) + rest_pos[seg]
    inverse_bind = np.zeros((n_segments, 4, 4))
    inverse_bind[:, :3, :3] = rest_rot.transpose(0, 2, 1)
    inverse_bind[:, :3, 3] = -np.einsum("jki,jk->ji", rest_rot, rest_pos)  # -R^T t
    inverse_bind[:, 3, 3] = 1.0
    rest_quats, quats = _quaternions(rest_rot[None])[0], _quaternions(rot)

    buffer = _GlbBuffer()
    joint_type = np.uint8 if n_segments < 256 else np.uint16
    joints = np.zeros((len(seg), 4), dtype=joint_type)
    joints[:, 0] = seg
    weights = np.zeros((len(seg), 4), dtype=np.float32)
    weights[:, 0] = 1.0
    attributes = {"POSITION": buffer.add(bind_vertices.astype(np.float32), 34962, bounds=True),
                  "JOINTS_0": buffer.add(joints, 34962), "WEIGHTS_0": buffer.add(weights, 34962)}
    indices = buffer.add(surface.faces.reshape(-1).astype(np.uint32), 34963)
    matrices = buffer.add(inverse_bind.transpose(0, 2, 1).reshape(n_segments, 16).astype(np.float32))  # by column
    times = buffer.add((np.arange(n) / fps).astype(np.float32), bounds=True)
    samplers: list[dict] = []
    channels: list[dict] = []
    for j in range(n_segments):
        for path_name, values in (("translation", pos[:, j]), ("rotation", quats[:, j])):
            output = buffer.add(values.astype(np.float32))
            channels.append({"sampler": len(samplers), "target": {"node": 1 + j, "path": path_name}})
            samplers.append({"input": times, "output": output, "interpolation": "LINEAR"})

    segment_nodes = [{"name": name, "translation": rest_pos[j].tolist(), "rotation": rest_quats[j].tolist()}
                     for j, name in enumerate(body.segment_names)]
    document = {
        "asset": {"version": "2.0", "generator": "torchcap"},
        "scene": 0,
        "scenes": [{"name": body.name, "nodes": [0, 1 + n_segments]}],
        "nodes": [{"name": "skeleton", "children": list(range(1, 1 + n_segments))}, *segment_nodes,
                  {"name": "surface", "mesh": 0, "skin": 0}],
        "meshes": [{"name": f"{body.name} dummy", "primitives": [
            {"attributes": attributes, "indices": indices, "material": 0, "mode": 4}]}],
        "materials": [{"name": "dummy", "pbrMetallicRoughness": {
            "baseColorFactor": [0.8, 0.8, 0.8, 1.0], "metallicFactor": 0.0, "roughnessFactor": 0.8}}],
        "skins": [{"name": "segments", "joints": list(range(1, 1 + n_segments)), "inverseBindMatrices": matrices,
                   "skeleton": 0}],
        "animations": [{"name": "motion", "channels": channels, "samplers": samplers}],
        "buffers": [{"byteLength": len(buffer.blob)}],
        "bufferViews": buffer.views,
        "accessors": buffer.accessors,
    }
    Path(path).write_bytes(_glb_bytes(document, bytes(buffer.blob)))


# --- by suffix ----------------------------------------------------------------------------------------------
def _write_bvh(body, poses: torch.Tensor, fps: float, path: str | Path) -> None:
    from torchcap.motions.bvh import write_bvh

    write_bvh(body, poses, fps, path)


#: The writer of each suffix (:func:`write`).
WRITERS: dict[str, Callable[..., None]] = {".csv": write_points_csv, ".trc": write_trc, ".c3d": write_c3d,
                                           ".glb": write_glb, ".bvh": _write_bvh}


def write(body, poses: torch.Tensor, fps: float, path: str | Path) -> None:
    """Write ``(T, P)`` postures at ``fps`` frames per second to ``path`` in the format its suffix names
    (:data:`WRITERS`; the suffix's case is ignored); another suffix is a :class:`TorchcapError` listing them."""
    suffix = Path(path).suffix.lower()
    if suffix not in WRITERS:
        raise TorchcapError(f"cannot export to {path}: its suffix must be one of {', '.join(WRITERS)}")
    WRITERS[suffix](body, poses, fps, path)
