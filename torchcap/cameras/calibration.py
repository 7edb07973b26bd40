"""Calibration files in the anipose / Pose2Sim TOML format.

One ``[cam_N]`` table per camera::

    [cam_0]
    name = "cam0"
    size = [1920.0, 1080.0]          # width, height in pixels
    matrix = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
    distortions = [k1, k2, p1, p2, k3]
    rotation = [rx, ry, rz]          # Rodrigues vector, world to camera
    translation = [tx, ty, tz]       # world to camera, metres
    fisheye = false                  # true: OpenCV's fisheye model, distortions = [k1, k2, k3, k4]

Tables not named ``cam_*`` (``[metadata]`` and the like) are ignored. The
conventions are those of :mod:`torchcap.cameras`. Reading a file and writing
the rig back gives the same values. A camera centre more than
:data:`MAX_CENTRE_M` from the origin is refused: the file is taken to be in
millimetres. The checks of one camera's values are shared with the EasyMocap
reader (:mod:`torchcap.cameras.easymocap`); :func:`torchcap.cameras.formats.read_rig_file`
reads either format.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import tomli_w
import torch

from torchcap.cameras import DTYPE, Rig
from torchcap.errors import TorchcapError
from torchcap.rotations import is_rotation, matrix_to_rodrigues, rodrigues_to_matrix

REQUIRED = ("name", "size", "matrix", "distortions", "rotation", "translation")
#: Cameras further from the world origin than this (metres) mean a calibration in millimetres: studios are smaller.
MAX_CENTRE_M = 100.0


def checked_numbers(value, shape: tuple[int, ...], where: str) -> torch.Tensor:
    """``value`` as a float64 tensor of ``shape``, all finite, or a TorchcapError naming ``where``."""
    try:
        tensor = torch.tensor(value, dtype=DTYPE)
    except (TypeError, ValueError):
        raise TorchcapError(f"{where} must be numbers of shape {list(shape)}, got {value!r}") from None
    if tuple(tensor.shape) != shape:
        raise TorchcapError(f"{where} must have shape {list(shape)}, got {list(tensor.shape)}")
    if not bool(torch.isfinite(tensor).all()):
        raise TorchcapError(f"{where} has a non-finite number: {value!r}")
    return tensor


def check_name(name, where: str) -> str:
    """A camera name: a non-empty string without ``/`` (it names the camera's mask folder)."""
    if not isinstance(name, str) or not name or "/" in name:
        raise TorchcapError(f"{where} name must be a non-empty string usable as a folder name, got {name!r}")
    return name


def check_size(size: torch.Tensor, where: str) -> torch.Tensor:
    """``(2,)`` image size ``(width, height)``: positive whole numbers, returned as long."""
    if bool((size <= 0).any()) or bool((size != size.round()).any()):
        raise TorchcapError(f"{where} must be two positive whole numbers [width, height], got {size.tolist()}")
    return size.to(torch.long)


def check_intrinsics(K: torch.Tensor, where: str) -> torch.Tensor:
    """``(3, 3)`` pinhole matrix ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` with ``fx, fy > 0``."""
    if K[0, 0] <= 0 or K[1, 1] <= 0 or K[1, 0] != 0 or (K[2] != torch.tensor([0.0, 0.0, 1.0], dtype=DTYPE)).any():
        raise TorchcapError(f"{where} must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0")
    return K


def check_distortion(dist: torch.Tensor, where: str) -> torch.Tensor:
    """4 or 5 OpenCV coefficients ``(k1, k2, p1, p2[, k3])`` to ``(5,)``."""
    if dist.ndim != 1 or len(dist) not in (4, 5):
        raise TorchcapError(f"{where} must be 4 or 5 numbers (k1, k2, p1, p2[, k3])")
    return torch.cat([dist, torch.zeros(5 - len(dist), dtype=DTYPE)])


def check_rotation(R: torch.Tensor, where: str) -> torch.Tensor:
    """``(3, 3)`` proper rotation, to the precision files are written with."""
    if not bool(is_rotation(R, atol=1e-5)):
        raise TorchcapError(f"{where} is not a rotation matrix (orthonormal with determinant +1)")
    return R


def check_metres(rig: Rig, path: Path) -> Rig:
    """``rig`` unless a camera centre is more than :data:`MAX_CENTRE_M` from the origin (translations in mm)."""
    for name, distance in zip(rig.names, rig.centres.norm(dim=-1).tolist()):
        if distance > MAX_CENTRE_M:
            raise TorchcapError(f"{path}: camera {name}'s centre is {distance:.4g} m from the origin (more than "
                                f"{MAX_CENTRE_M:g} m): translations must be in metres; if they are in millimetres, "
                                "divide them by 1000")
    return rig


def check_unique(names: list[str], path: Path) -> None:
    """Refuse two cameras of one name (they would share a mask folder)."""
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise TorchcapError(f"{path}: camera names must be unique, repeated: {', '.join(sorted(dup))}")


def _camera(table: dict, key: str, path: Path) -> tuple[str, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor,
                                                       torch.Tensor, torch.Tensor, bool]:
    where = f"{path}: [{key}]"
    if not isinstance(table, dict):
        raise TorchcapError(f"{where} is not a table")
    missing = [k for k in REQUIRED if k not in table]
    if missing:
        raise TorchcapError(f"{where} is missing {', '.join(missing)}")
    fisheye = table.get("fisheye", False)
    if not isinstance(fisheye, bool):
        raise TorchcapError(f"{where} fisheye must be true or false, got {fisheye!r}")
    name = check_name(table["name"], where)
    size = check_size(checked_numbers(table["size"], (2,), f"{where} size"), f"{where} size")
    K = check_intrinsics(checked_numbers(table["matrix"], (3, 3), f"{where} matrix"), f"{where} matrix")
    value = table["distortions"]
    if fisheye:  # anipose's fisheye cameras: OpenCV's fisheye model, (k1, k2, k3, k4)
        if not isinstance(value, list) or len(value) != 4:
            raise TorchcapError(f"{where} distortions of a fisheye camera must be 4 numbers (k1, k2, k3, k4)")
        dist = torch.cat([checked_numbers(value, (4,), f"{where} distortions"), torch.zeros(1, dtype=DTYPE)])
    else:
        if not isinstance(value, list) or len(value) not in (4, 5):  # before the tensor: ragged lists make none
            raise TorchcapError(f"{where} distortions must be 4 or 5 numbers (k1, k2, p1, p2[, k3])")
        dist = check_distortion(checked_numbers(value, (len(value),), f"{where} distortions"),
                                f"{where} distortions")
    rot_value = table["rotation"]
    if isinstance(rot_value, list) and rot_value and isinstance(rot_value[0], list):
        R = check_rotation(checked_numbers(rot_value, (3, 3), f"{where} rotation"), f"{where} rotation")
        rvec = matrix_to_rodrigues(R)
    else:
        rvec = checked_numbers(rot_value, (3,), f"{where} rotation")
        R = rodrigues_to_matrix(rvec)
    t = checked_numbers(table["translation"], (3,), f"{where} translation")
    return name, K, R, t, dist, size, rvec, fisheye


def read_calibration(path: str | Path) -> Rig:
    """Read a calibration TOML file into a :class:`Rig` (cameras in ``cam_N`` order).

    Raises:
        TorchcapError: naming the file, table and key of any problem, or the camera of a translation that looks
            like millimetres (:func:`check_metres`).
    """
    path = Path(path)
    if not path.is_file():
        raise TorchcapError(f"calibration file {path} not found")
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise TorchcapError(f"{path} is not valid TOML: {err}") from None
    keys = sorted((k for k in data if k.startswith("cam_")), key=_camera_order)
    if not keys:
        raise TorchcapError(f"{path} has no [cam_N] tables")
    cams = [_camera(data[k], k, path) for k in keys]
    names = [c[0] for c in cams]
    check_unique(names, path)
    _, K, R, t, dist, sizes, rvec, fisheye = zip(*cams, strict=True)
    wide = torch.tensor(fisheye, dtype=torch.bool)
    return check_metres(Rig(names, torch.stack(K), torch.stack(R), torch.stack(t), torch.stack(dist),
                            torch.stack(sizes), torch.stack(rvec), wide if bool(wide.any()) else None), path)


def _camera_order(key: str):
    suffix = key[4:]
    return (0, int(suffix), "") if suffix.isdigit() else (1, 0, suffix)


def calibration_dict(rig: Rig) -> dict:
    """The TOML tables of ``rig`` (plain Python numbers)."""
    out = {}
    rvec = rig.rotation_vectors()
    wide = rig.fisheye_mask.tolist()
    for i, name in enumerate(rig.names):
        out[f"cam_{i}"] = {
            "name": name,
            "size": [float(s) for s in rig.sizes[i].tolist()],
            "matrix": rig.K[i].tolist(),
            "distortions": rig.dist[i, :4].tolist() if wide[i] else rig.dist[i].tolist(),
            "rotation": rvec[i].tolist(),
            "translation": rig.t[i].tolist(),
            "fisheye": bool(wide[i]),
        }
    out["metadata"] = {"written_by": "torchcap", "convention": "OpenCV, world to camera, metres"}
    return out


def write_calibration(rig: Rig, path: str | Path) -> None:
    """Write ``rig`` as a calibration TOML file."""
    for value in (rig.K, rig.t, rig.dist):
        if not all(math.isfinite(x) for x in value.flatten().tolist()):
            raise TorchcapError("cannot write a rig with non-finite numbers")
    Path(path).write_text(tomli_w.dumps(calibration_dict(rig)))
