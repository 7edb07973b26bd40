"""Calibrations in EasyMocap's format: a folder with ``intri.yml`` and ``extri.yml``.

Both are OpenCV FileStorage YAML (EasyMocap writes a ``%YAML:1.0`` header, OpenCV 5 ``%YAML 1.2``; both are
read), as ``easymocap/mytools/camera_utils.py`` (``read_camera``, ``write_camera``) reads and writes them::

    intri.yml   names: ["01", "02"]              the cameras, in order (unquoted numbers are names too)
                K_01: !!opencv-matrix            3 x 3 intrinsics
                dist_01: !!opencv-matrix         1 x 5 (k1, k2, p1, p2, k3); D_01 is read too; 1 x 4 or 5 x 1 also
                H_01: 1080                       image height and width in pixels; optional, but then the caller
                W_01: 1920                       gives the size (read_easymocap's ``size``)
    extri.yml   R_01: !!opencv-matrix            3 x 1 Rodrigues vector, world to camera
                Rot_01: !!opencv-matrix          3 x 3, the same rotation (read when R_01 is missing)
                T_01: !!opencv-matrix            3 x 1 translation, world to camera, metres

The conventions are those of :mod:`torchcap.cameras` (EasyMocap's too: OpenCV axes, ``x_cam = R X + T``). The
files are parsed and written by OpenCV (``cv2.FileStorage``), with every digit of a float64 (EasyMocap writes six
decimals), so reading a written folder gives the same values. The checks of a camera's values are the TOML
reader's (:mod:`torchcap.cameras.calibration`), a camera centre more than 100 m from the origin included.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import torch

from torchcap.cameras import Rig
from torchcap.cameras.calibration import (
    check_distortion,
    check_intrinsics,
    check_metres,
    check_name,
    check_rotation,
    check_size,
    check_unique,
    checked_numbers,
)
from torchcap.errors import TorchcapError
from torchcap.rotations import matrix_to_rodrigues, rodrigues_to_matrix

INTRI, EXTRI = "intri.yml", "extri.yml"
#: How far ``R_`` and ``Rot_`` of one camera may differ, per element: EasyMocap writes both to six decimals.
ROTATION_AGREEMENT = 1e-4
_VECTOR = ((3, 1), (1, 3))
_DISTORTION = ((1, 5), (5, 1), (1, 4), (4, 1))
_KEY = re.compile(r"[A-Za-z0-9_ -]+")  # the characters OpenCV allows in a key (K_<name>)


def easymocap_files(path: str | Path) -> tuple[Path, Path]:
    """``(intri.yml, extri.yml)`` of an EasyMocap folder, or of the folder of one of them (``*intri*.yml`` pairs
    with ``*extri*.yml`` beside it)."""
    path = Path(path)
    if path.is_dir():
        intri, extri = path / INTRI, path / EXTRI
    elif "intri" in path.name:
        intri, extri = path, path.with_name(path.name.replace("intri", "extri"))
    elif "extri" in path.name:
        intri, extri = path.with_name(path.name.replace("extri", "intri")), path
    else:
        raise TorchcapError(f"{path} is not an EasyMocap calibration: give its folder or its {INTRI} / {EXTRI}")
    for f in (intri, extri):
        if not f.is_file():
            raise TorchcapError(f"EasyMocap calibration file {f} not found (a calibration is {INTRI} and {EXTRI} in "
                                "one folder)")
    return intri, extri


def _cv_message(err: Exception) -> str:
    """OpenCV's own words of a parse error, with the line: ``"line 2: Missing , between the elements"``."""
    text = str(err.__cause__ if isinstance(err, SystemError) and err.__cause__ is not None else err).strip()
    where = re.search(r"in function '.*?\((\d+)\): (.*)'$", text, re.S)  # the python binding wraps cv2.error
    if where:
        return f"line {where.group(1)}: {where.group(2)}"
    plain = re.search(r"error: \(-?\d+:[^)]*\) (.*)", text, re.S)
    return plain.group(1) if plain else text


def _parse(text: str, path: Path):
    """The ``cv2.FileStorage`` of ``text`` (the file at ``path``), its root a map of keys."""
    import cv2  # imported on use: only EasyMocap calibrations need it

    if not text.strip():
        raise TorchcapError(f"{path} is empty")
    try:
        fs = cv2.FileStorage(text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY | cv2.FILE_STORAGE_FORMAT_YAML)
    except (cv2.error, SystemError) as err:
        raise TorchcapError(f"{path} is not OpenCV YAML: {_cv_message(err)}") from None
    if not fs.isOpened() or not fs.root().isMap():
        raise TorchcapError(f"{path} is not OpenCV YAML of keys (like names: and K_01: !!opencv-matrix)")
    return fs


def _open(path: Path):
    """The ``cv2.FileStorage`` of the file ``path`` (read as text first: errors name the file, not OpenCV)."""
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise TorchcapError(f"{path} is not OpenCV YAML: not UTF-8 text") from None
    except OSError as err:
        raise TorchcapError(f"cannot read {path}: {err.strerror}") from None
    return _parse(text, path)


def _kind(node) -> str:
    """What an OpenCV YAML node holds, for messages."""
    if node.isSeq():
        return "list"
    if node.isMap():
        return "map"
    return "string" if node.isString() else "number" if node.isInt() or node.isReal() else "value"


def _names(fs, path: Path) -> list[str]:
    """The camera names of the ``names`` list, as EasyMocap reads them (``none`` entries left out)."""
    node = fs.getNode("names")
    if node.isNone():
        raise TorchcapError(f"{path} has no names list (names: the camera names, each with its K_<name> and "
                            "dist_<name>)")
    if not node.isSeq():
        raise TorchcapError(f"{path}: names must be a list of camera names, got a {_kind(node)}")
    names = []
    for i in range(node.size()):
        item = node.at(i)
        if item.isString():
            name = item.string()
        elif item.isInt():  # an unquoted number: EasyMocap takes it as the name
            name = str(int(item.real()))
        else:
            raise TorchcapError(f"{path}: names entry {i + 1} must be a camera name, got a {_kind(item)}")
        if name != "none":  # EasyMocap's placeholder of a camera left out
            names.append(check_name(name, f"{path}: names entry {i + 1}:"))
    if not names:
        raise TorchcapError(f"{path}: the names list has no camera")
    check_unique(names, path)
    return names


def _matrix(fs, key: str, shapes: tuple[tuple[int, int], ...], where: str) -> torch.Tensor | None:
    """The ``!!opencv-matrix`` at ``key`` (one of ``shapes``) as float64, None when the file has no ``key``."""
    import cv2

    node = fs.getNode(key)
    if node.isNone():
        return None
    if not node.isMap():
        raise TorchcapError(f"{where}: {key} must be an !!opencv-matrix (rows, cols, dt, data), got a {_kind(node)}")
    try:
        value = node.mat()
    except cv2.error as err:
        raise TorchcapError(f"{where}: {key} is not a readable !!opencv-matrix (rows, cols, dt, data): "
                            f"{_cv_message(err)}") from None
    if value is None:
        raise TorchcapError(f"{where}: {key} is an empty matrix")
    array = np.asarray(value, dtype=np.float64)
    if array.shape not in shapes:
        wanted = " or ".join(f"{r}x{c}" for r, c in shapes)
        raise TorchcapError(f"{where}: {key} must be {wanted}, got {'x'.join(str(n) for n in array.shape)}")
    return checked_numbers(array.tolist(), array.shape, f"{where}: {key}")


def _pixels(fs, key: str, where: str) -> int | None:
    """The whole positive number at ``key``, None when the file has no ``key``."""
    node = fs.getNode(key)
    if node.isNone():
        return None
    value = node.real() if node.isInt() or node.isReal() else math.nan
    if not (math.isfinite(value) and value > 0 and value == round(value)):
        got = node.string() if node.isString() else value if math.isfinite(value) else f"a {_kind(node)}"
        raise TorchcapError(f"{where}: {key} must be a positive whole number of pixels, got {got!r}")
    return int(value)


def _image_size(fs, name: str, where: str, size: torch.Tensor | None) -> torch.Tensor:
    """``(2,)`` ``(width, height)`` of camera ``name``: its ``W_``/``H_``, else ``size``."""
    h, w = _pixels(fs, f"H_{name}", where), _pixels(fs, f"W_{name}", where)
    if h is not None and w is not None:
        return torch.tensor([w, h], dtype=torch.long)
    if h is not None or w is not None:
        raise TorchcapError(f"{where}: has {'H' if h is not None else 'W'}_{name} but no "
                            f"{'W' if h is not None else 'H'}_{name}; give both (image height and width, pixels)")
    if size is None:
        raise TorchcapError(f"{where}: the image size is missing: add H_{name}: <height> and W_{name}: <width> "
                            f"(pixels) to {INTRI}, or give read_easymocap(..., size=(width, height))")
    return size


def _intrinsics(fs, name: str, path: Path, size: torch.Tensor | None) -> tuple[torch.Tensor, ...]:
    """``(3, 3)`` K, ``(5,)`` distortion and ``(2,)`` size of camera ``name`` in ``intri.yml``."""
    where = f"{path}: camera {name}"
    K = _matrix(fs, f"K_{name}", ((3, 3),), where)
    if K is None:
        raise TorchcapError(f"{where}: no K_{name} (its 3x3 intrinsics)")
    check_intrinsics(K, f"{where}: K_{name}")
    dist_key = f"dist_{name}" if not fs.getNode(f"dist_{name}").isNone() else f"D_{name}"
    dist = _matrix(fs, dist_key, _DISTORTION, where)
    if dist is None:
        raise TorchcapError(f"{where}: no dist_{name} (or D_{name}): its 1x5 distortion (k1, k2, p1, p2, k3), "
                            "zeros for none")
    return K, check_distortion(dist.flatten(), f"{where}: {dist_key}"), _image_size(fs, name, where, size)


def _extrinsics(fs, name: str, path: Path) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(3, 3)`` R, ``(3,)`` t and ``(3,)`` Rodrigues vector of camera ``name`` in ``extri.yml``."""
    where = f"{path}: camera {name}"
    rvec = _matrix(fs, f"R_{name}", _VECTOR, where)
    rot = _matrix(fs, f"Rot_{name}", ((3, 3),), where)
    if rot is not None:
        check_rotation(rot, f"{where}: Rot_{name}")
    if rvec is None:
        if rot is None:
            raise TorchcapError(f"{where}: no R_{name} (3x1 Rodrigues vector) or Rot_{name} (3x3 rotation)")
        R, rvec = rot, matrix_to_rodrigues(rot)
    else:
        rvec = rvec.flatten()
        R = rodrigues_to_matrix(rvec)
        if rot is not None and float((R - rot).abs().max()) > ROTATION_AGREEMENT:
            raise TorchcapError(f"{where}: R_{name} and Rot_{name} are different rotations (by up to "
                                f"{float((R - rot).abs().max()):.3g}); correct or remove one")
    t = _matrix(fs, f"T_{name}", _VECTOR, where)
    if t is None:
        raise TorchcapError(f"{where}: no T_{name} (3x1 translation, metres)")
    return R, t.flatten(), rvec


def read_easymocap(folder_or_file: str | Path, size: tuple[int, int] | None = None) -> Rig:
    """Read an EasyMocap calibration (its folder, or its ``intri.yml`` or ``extri.yml``) into a :class:`Rig`, the
    cameras in the order of intri.yml's ``names``.

    Args:
        size: ``(width, height)`` in pixels of the cameras whose intri.yml has no ``H_<name>`` / ``W_<name>``.

    Raises:
        TorchcapError: naming the file, camera and key of any problem, or the camera of a translation that looks
            like millimetres.
    """
    intri_path, extri_path = easymocap_files(folder_or_file)
    default = None if size is None else check_size(checked_numbers(list(size), (2,), "size"), "size")
    intri, extri = _open(intri_path), _open(extri_path)
    try:
        names = _names(intri, intri_path)
        inner = [_intrinsics(intri, name, intri_path, default) for name in names]
        outer = [_extrinsics(extri, name, extri_path) for name in names]
    finally:
        intri.release()
        extri.release()
    K, dist, sizes = (torch.stack(x) for x in zip(*inner))
    R, t, rvec = (torch.stack(x) for x in zip(*outer))
    return check_metres(Rig(names, K, R, t, dist, sizes, rvec), extri_path)


def _yaml(names: list[str], entries: list[tuple[str, np.ndarray | int]]) -> str:
    """OpenCV YAML text of a ``names`` list then ``entries`` (matrices as float64 arrays, sizes as ints)."""
    import cv2

    fs = cv2.FileStorage("", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY | cv2.FILE_STORAGE_FORMAT_YAML)
    fs.startWriteStruct("names", cv2.FileNode_SEQ)  # not write(key, list): older OpenCV 4 bindings lack it
    for name in names:
        fs.write("", name)
    fs.endWriteStruct()
    for key, value in entries:
        if isinstance(value, int):  # one call per kind: the stubs overload int and array, not their union
            fs.write(key, value)
        else:
            fs.write(key, value)
    return fs.releaseAndGetString()


def _check_writable(rig: Rig) -> None:
    wide = [n for n, f in zip(rig.names, rig.fisheye_mask.tolist()) if f]
    if wide:  # EasyMocap's files hold OpenCV's pinhole distortion only
        raise TorchcapError(f"camera(s) {', '.join(wide)} have the fisheye model, which an EasyMocap calibration "
                            "cannot hold; write an anipose TOML instead")
    for value in (rig.K, rig.R, rig.t, rig.dist):
        if not bool(torch.isfinite(value).all()):
            raise TorchcapError("cannot write a rig with non-finite numbers")
    for name in rig.names:
        if not _KEY.fullmatch(name):
            raise TorchcapError(f"camera name {name!r} cannot be written in an EasyMocap calibration: OpenCV keys "
                                f"(K_{name}) hold only letters, digits, '_', '-' and spaces")


def write_easymocap(rig: Rig, folder: str | Path) -> None:
    """Write ``rig`` as an EasyMocap calibration: ``folder/intri.yml`` and ``folder/extri.yml`` (``folder`` made
    if missing), read back by :func:`read_easymocap` to the same values."""
    _check_writable(rig)
    folder = Path(folder)
    intri: list[tuple[str, np.ndarray | int]] = []
    extri: list[tuple[str, np.ndarray | int]] = []
    rvec = rig.rotation_vectors()
    for c, name in enumerate(rig.names):
        w, h = (int(s) for s in rig.sizes[c])
        intri += [(f"K_{name}", rig.K[c].numpy()), (f"dist_{name}", rig.dist[c].numpy()[None]),
                  (f"H_{name}", h), (f"W_{name}", w)]
        extri += [(f"R_{name}", rvec[c].numpy()[:, None]), (f"Rot_{name}", rig.R[c].numpy()),
                  (f"T_{name}", rig.t[c].numpy()[:, None])]
    texts = {folder / INTRI: _yaml(rig.names, intri), folder / EXTRI: _yaml(rig.names, extri)}
    try:
        back: list[str] | None = _names(_parse(texts[folder / INTRI], folder / INTRI), folder / INTRI)
    except TorchcapError:  # a name OpenCV writes as another kind of value (null)
        back = None
    if back != list(rig.names):  # OpenCV leaves some names unquoted (true) that read back as others; none is skipped
        raise TorchcapError(f"camera names {rig.names} read back from OpenCV YAML as {back}; rename the cameras")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        for path, text in texts.items():
            path.write_text(text, encoding="utf-8")
    except OSError as err:
        raise TorchcapError(f"cannot write the EasyMocap calibration in {folder}: {err}") from None
