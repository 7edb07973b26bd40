"""Calibration files in the anipose / Pose2Sim TOML format.

One ``[cam_N]`` table per camera::

    [cam_0]
    name = "cam0"
    size = [1920.0, 1080.0]          # width, height in pixels
    matrix = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
    distortions = [k1, k2, p1, p2, k3]
    rotation = [rx, ry, rz]          # Rodrigues vector, world to camera
    translation = [tx, ty, tz]       # world to camera, metres
    fisheye = false

Tables not named ``cam_*`` (``[metadata]`` and the like) are ignored. The
conventions are those of :mod:`torchcap.cameras`. Reading a file and writing
the rig back gives the same values.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import tomli_w
import torch

from torchcap.cameras import DTYPE, Rig
from torchcap.errors import TorchcapError
from torchcap.rotations import is_rotation, rodrigues_to_matrix

REQUIRED = ("name", "size", "matrix", "distortions", "rotation", "translation")


def _numbers(value, shape: tuple[int, ...], where: str) -> torch.Tensor:
    try:
        tensor = torch.tensor(value, dtype=DTYPE)
    except (TypeError, ValueError):
        raise TorchcapError(f"{where} must be numbers of shape {list(shape)}, got {value!r}") from None
    if tuple(tensor.shape) != shape:
        raise TorchcapError(f"{where} must have shape {list(shape)}, got {list(tensor.shape)}")
    if not bool(torch.isfinite(tensor).all()):
        raise TorchcapError(f"{where} has a non-finite number: {value!r}")
    return tensor


def _camera(table: dict, key: str, path: Path) -> tuple[str, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor,
                                                       torch.Tensor, torch.Tensor]:
    where = f"{path}: [{key}]"
    if not isinstance(table, dict):
        raise TorchcapError(f"{where} is not a table")
    missing = [k for k in REQUIRED if k not in table]
    if missing:
        raise TorchcapError(f"{where} is missing {', '.join(missing)}")
    if table.get("fisheye", False):
        raise TorchcapError(f"{where} is a fisheye camera; only the pinhole model with OpenCV distortion is supported")
    name = table["name"]
    if not isinstance(name, str) or not name or "/" in name:
        raise TorchcapError(f"{where} name must be a non-empty string usable as a folder name, got {name!r}")
    size = _numbers(table["size"], (2,), f"{where} size")
    if bool((size <= 0).any()) or bool((size != size.round()).any()):
        raise TorchcapError(f"{where} size must be two positive whole numbers [width, height], got {table['size']!r}")
    K = _numbers(table["matrix"], (3, 3), f"{where} matrix")
    if K[0, 0] <= 0 or K[1, 1] <= 0 or K[1, 0] != 0 or (K[2] != torch.tensor([0.0, 0.0, 1.0], dtype=DTYPE)).any():
        raise TorchcapError(f"{where} matrix must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0")
    dist = torch.tensor(table["distortions"], dtype=DTYPE) if isinstance(table["distortions"], list) else None
    if dist is None or dist.ndim != 1 or len(dist) not in (4, 5):
        raise TorchcapError(f"{where} distortions must be 4 or 5 numbers (k1, k2, p1, p2[, k3])")
    dist = _numbers(table["distortions"], (len(dist),), f"{where} distortions")
    dist = torch.cat([dist, torch.zeros(5 - len(dist), dtype=DTYPE)])
    rot_value = table["rotation"]
    if isinstance(rot_value, list) and rot_value and isinstance(rot_value[0], list):
        R = _numbers(rot_value, (3, 3), f"{where} rotation")
        if not bool(is_rotation(R, atol=1e-5)):
            raise TorchcapError(f"{where} rotation is not a rotation matrix (orthonormal with determinant +1)")
        from torchcap.rotations import matrix_to_rodrigues

        rvec = matrix_to_rodrigues(R)
    else:
        rvec = _numbers(rot_value, (3,), f"{where} rotation")
        R = rodrigues_to_matrix(rvec)
    t = _numbers(table["translation"], (3,), f"{where} translation")
    return name, K, R, t, dist, size.to(torch.long), rvec


def read_calibration(path: str | Path) -> Rig:
    """Read a calibration TOML file into a :class:`Rig` (cameras in ``cam_N`` order).

    Raises:
        TorchcapError: naming the file, table and key of any problem.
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
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise TorchcapError(f"{path}: camera names must be unique, repeated: {', '.join(sorted(dup))}")
    _, K, R, t, dist, sizes, rvec = zip(*cams, strict=True)
    return Rig(names, torch.stack(K), torch.stack(R), torch.stack(t), torch.stack(dist), torch.stack(sizes),
               torch.stack(rvec))


def _camera_order(key: str):
    suffix = key[4:]
    return (0, int(suffix), "") if suffix.isdigit() else (1, 0, suffix)


def calibration_dict(rig: Rig) -> dict:
    """The TOML tables of ``rig`` (plain Python numbers)."""
    out = {}
    rvec = rig.rotation_vectors()
    for i, name in enumerate(rig.names):
        out[f"cam_{i}"] = {
            "name": name,
            "size": [float(s) for s in rig.sizes[i].tolist()],
            "matrix": rig.K[i].tolist(),
            "distortions": rig.dist[i].tolist(),
            "rotation": rvec[i].tolist(),
            "translation": rig.t[i].tolist(),
            "fisheye": False,
        }
    out["metadata"] = {"written_by": "torchcap", "convention": "OpenCV, world to camera, metres"}
    return out


def write_calibration(rig: Rig, path: str | Path) -> None:
    """Write ``rig`` as a calibration TOML file."""
    for value in (rig.K, rig.t, rig.dist):
        if not all(math.isfinite(x) for x in value.flatten().tolist()):
            raise TorchcapError("cannot write a rig with non-finite numbers")
    Path(path).write_text(tomli_w.dumps(calibration_dict(rig)))
