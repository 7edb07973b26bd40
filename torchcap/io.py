"""The studio's files: silhouette masks, postures, and the render layout.

Layout written by ``torchcap render`` (and what real cameras provide)::

    DIR/calibration.toml                 the rig (anipose / Pose2Sim format; ``--calib`` also reads an EasyMocap
                                         folder of intri.yml and extri.yml, torchcap.cameras.formats)
    DIR/calibration/<frame>.toml         per-frame rigs, only for moving rigs (ORT)
    DIR/masks/<camera name>/<frame>.png  one silhouette per camera and frame
    DIR/poses.csv                        frame, then the 32 posture parameters

``render`` names frames in six digits (``000000.png``); a mask's frame number is its file name read as a number,
with or without zeros in front (``7.png``, ``0007.jpg``), and two files of one camera giving the same number
(``1.png`` and ``01.png``, or ``000001.png`` and ``000001.jpg``) are an error. Masks may be in any format pillow
reads (PNG, JPEG, TIFF, BMP, ...: :func:`image_suffixes`); other files are skipped and listed
(:attr:`MaskFiles.skipped`). A mask pixel is set where its value is above half its range: 1-bit, 8/16-bit grey,
palette, RGB and RGBA images are all read (colour through its grey level, alpha ignored); lossy JPEG edges only
move the outline by a pixel.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from torchcap.cameras import Rig
from torchcap.errors import TorchcapError

FRAME_DIGITS = 6

_MODE_NAMES = {"1": "1-bit", "L": "8-bit grey", "I;16": "16-bit grey", "I;16B": "16-bit grey", "I": "16-bit grey",
               "P": "palette", "RGB": "RGB", "RGBA": "RGBA", "LA": "grey+alpha"}


def frame_name(frame: int) -> str:
    return f"{frame:0{FRAME_DIGITS}d}"


def read_mask(path: Path) -> tuple[np.ndarray, str]:
    """One mask as ``(H, W)`` booleans and the name of the format read."""
    try:
        with Image.open(path) as img:
            img.load()
            mode, kind = img.mode, img.format or path.suffix.lstrip(".").upper()
            if mode == "1":
                array = np.asarray(img, dtype=bool)
            elif mode in ("I;16", "I;16B", "I;16L", "I"):  # PNG and TIFF grey masks: at most 16 bits
                array = np.asarray(img).astype(np.int64) > 32767
            elif mode in ("L", "LA"):
                array = np.asarray(img.getchannel(0)) > 127
            else:  # RGB, RGBA, P and others: through the grey level
                array = np.asarray(img.convert("L")) > 127
    except (OSError, ValueError) as err:
        raise TorchcapError(f"cannot read mask {path}: {err}") from None
    return np.array(array, dtype=bool), f"{_MODE_NAMES.get(mode, mode)} {kind}"


def write_mask(mask: torch.Tensor, path: Path) -> None:
    """Write an ``(H, W)`` boolean mask as an 8-bit PNG (0 or 255)."""
    Image.fromarray(mask.numpy().astype(np.uint8) * 255, mode="L").save(path)


def parse_frames(spec: str | None) -> slice | None:
    """``"a:b"`` or ``"a:b:step"`` (frame numbers, ``b`` excluded) or ``"n"`` to a slice."""
    if spec is None:
        return None
    try:
        parts = [int(p) if p.strip() else None for p in spec.split(":")]
    except ValueError:
        raise TorchcapError(f"--frames must look like 0:10, 5 or 0:40:2, got {spec!r}") from None
    if len(parts) == 1:
        if parts[0] is None:  # an empty spec
            raise TorchcapError(f"--frames must look like 0:10, 5 or 0:40:2, got {spec!r}")
        return slice(parts[0], parts[0] + 1)
    if len(parts) > 3:
        raise TorchcapError(f"--frames must look like 0:10, 5 or 0:40:2, got {spec!r}")
    if len(parts) == 3 and parts[2] is not None and parts[2] <= 0:
        raise TorchcapError(f"--frames step must be positive, got {parts[2]}")
    return slice(*parts)


def image_suffixes() -> frozenset[str]:
    """File suffixes (lower case, with the dot) of the image formats pillow opens."""
    return _image_suffixes()


@cache
def _image_suffixes() -> frozenset[str]:
    Image.init()  # every plugin, not only the common ones pillow preloads
    return frozenset(ext.lower() for ext, fmt in Image.registered_extensions().items() if fmt in Image.OPEN)


@dataclass(frozen=True)
class MaskFiles:
    """The mask files of a layout's mask folder, found by :func:`find_masks`.

    Attributes:
        folder: the mask folder.
        files: per camera name, frame number -> its file.
        skipped: files left out, each with the reason.
    """

    folder: Path
    files: dict[str, dict[int, Path]]
    skipped: tuple[tuple[Path, str], ...] = ()

    @property
    def frames(self) -> list[int]:
        """The frame numbers some camera has a mask of, ascending."""
        return sorted(set().union(*self.files.values())) if self.files else []

    def path(self, camera: str, frame: int) -> Path:
        return self.files[camera][frame]

    def missing(self, cameras: list[str], frames: list[int]) -> torch.Tensor:
        """``(T, C)`` True where camera ``cameras[c]`` has no mask of ``frames[t]`` (it is left out of that frame)."""
        return torch.tensor([[f not in self.files[c] for c in cameras] for f in frames], dtype=torch.bool)


def camera_files(folder: Path) -> tuple[dict[int, Path], list[tuple[Path, str]]]:
    """One camera folder's masks by frame number, and the files skipped with the reason."""
    suffixes = image_suffixes()
    files: dict[int, Path] = {}
    skipped = []
    for f in sorted(folder.iterdir()):
        if f.is_dir():
            skipped.append((f, "a folder"))
            continue
        if f.suffix.lower() not in suffixes:
            skipped.append((f, "not an image format pillow reads"))
            continue
        if not (f.stem.isascii() and f.stem.isdigit()):
            raise TorchcapError(f"mask {f} is not named by its frame number (like 000000.png or 7.jpg)")
        frame = int(f.stem)
        if frame in files:
            raise TorchcapError(f"masks {files[frame]} and {f} both give frame {frame} of camera {folder.name}; "
                                "keep one")
        files[frame] = f
    return files, skipped


def find_masks(masks_dir: str | Path, rig: Rig) -> MaskFiles:
    """The mask files of every camera of ``rig``, after checking folders, names and frames agree.

    Raises:
        TorchcapError: a folder missing for a calibrated camera, a folder without calibration, a file not named
            by its frame number, or two files of one frame. A camera may lack some frames (:meth:`MaskFiles.missing`).
    """
    masks_dir = Path(masks_dir)
    if not masks_dir.is_dir():
        raise TorchcapError(f"mask folder {masks_dir} not found")
    folders = {p.name for p in masks_dir.iterdir() if p.is_dir()}
    missing = [n for n in rig.names if n not in folders]
    if missing:
        raise TorchcapError(f"no mask folder for calibrated camera(s) {', '.join(missing)} in {masks_dir}")
    extra = sorted(folders - set(rig.names))
    if extra:
        raise TorchcapError(f"mask folder(s) {', '.join(extra)} in {masks_dir} have no camera in the calibration")
    files, skipped = {}, []
    for name in rig.names:
        files[name], left_out = camera_files(masks_dir / name)
        skipped += left_out
    if not any(files.values()):
        raise TorchcapError(f"the camera folders of {masks_dir} hold no masks (image files named by frame number)")
    return MaskFiles(masks_dir, files, tuple(skipped))


def mask_frames(masks_dir: str | Path, rig: Rig) -> list[int]:
    """Frame numbers present for every camera (:func:`find_masks`)."""
    return find_masks(masks_dir, rig).frames


def frame_runs(frames: list[int]) -> str:
    """Ascending frame numbers as runs: ``[3, 4, 9]`` -> ``"3..4, 9"``."""
    runs: list[list[int]] = []
    for f in frames:
        if runs and f == runs[-1][1] + 1:
            runs[-1][1] = f
        else:
            runs.append([f, f])
    return ", ".join(str(a) if a == b else f"{a}..{b}" for a, b in runs)


def read_masks(masks: str | Path | MaskFiles, rig: Rig, frames: list[int]) -> tuple[torch.Tensor, Counter]:
    """Masks of the given frames for every camera of ``rig``, from a mask folder or its :func:`find_masks`.

    Returns:
        ``(T, C, H, W)`` booleans padded to the largest image (False beyond a camera's
        own size; all False where a camera lacks the frame, :meth:`MaskFiles.missing`) and a count of the formats
        read.
    """
    found = masks if isinstance(masks, MaskFiles) else find_masks(masks, rig)
    w_max, h_max = int(rig.sizes[:, 0].max()), int(rig.sizes[:, 1].max())
    out = torch.zeros(len(frames), len(rig), h_max, w_max, dtype=torch.bool)
    formats: Counter = Counter()
    for c, name in enumerate(rig.names):
        w, h = (int(s) for s in rig.sizes[c])
        for t, frame in enumerate(frames):
            if frame not in found.files[name]:
                if not any(frame in found.files[n] for n in rig.names):
                    raise TorchcapError(f"no camera in {found.folder} has a mask of frame {frame}")
                continue  # a camera without this frame's mask: left out of it (MaskFiles.missing)
            path = found.path(name, frame)
            array, fmt = read_mask(path)
            if array.shape != (h, w):
                raise TorchcapError(f"mask {path} is {array.shape[1]}x{array.shape[0]} but camera {name} is "
                                    f"calibrated as {w}x{h}")
            out[t, c, :h, :w] = torch.from_numpy(array)
            formats[fmt] += 1
    return out, formats


def write_poses(poses: torch.Tensor, path: Path, frames: list[int] | None = None, body: str = "simple") -> None:
    """Write ``(T, P)`` postures as CSV: ``frame`` then the parameters named in ``body``'s layout."""
    import pandas as pd  # here: reading masks and calibrations (carve) does not need it

    from torchcap.bodies import parameter_names

    frame_ids = list(range(poses.shape[0])) if frames is None else frames
    table = pd.DataFrame(poses.detach().to(torch.float64).numpy(), columns=parameter_names(body))
    table.insert(0, "frame", frame_ids)
    table.to_csv(path, index=False, float_format="%.9g")


def read_poses(path: str | Path, body: str | None = None) -> tuple[list[int], torch.Tensor]:
    """Read a poses CSV written by :func:`write_poses`: frame numbers and ``(T, P)``.

    ``body`` None accepts any registered body's layout (told apart by the column names).
    """
    import pandas as pd

    from torchcap import bodies
    from torchcap.bodies import parameter_names

    path = Path(path)
    if not path.is_file():
        raise TorchcapError(f"poses file {path} not found")
    try:
        table = pd.read_csv(path)
    except (ValueError, UnicodeDecodeError) as err:  # pandas' ParserError and EmptyDataError are ValueErrors
        raise TorchcapError(f"{path} is not a poses CSV (frame + posture parameters): {err}") from None
    for name in bodies.names() if body is None else (body,):
        expected = ["frame"] + parameter_names(name)
        if list(table.columns) == expected:
            return (table["frame"].astype(int).tolist(),
                    torch.tensor(table[expected[1:]].to_numpy(), dtype=torch.float64))
    raise TorchcapError(f"{path} must have the columns frame + the posture parameters of the "
                        f"{body or ' or '.join(bodies.names())} body")


def read_rigs(calib: str | Path, frames: list[int]) -> list[Rig]:
    """The rig at each frame: one calibration for all (a TOML file or an EasyMocap folder,
    :func:`~torchcap.cameras.formats.read_rig_file`), or a folder of ``<frame>.toml`` files (moving rigs)."""
    from torchcap.cameras.calibration import read_calibration
    from torchcap.cameras.formats import is_easymocap, read_rig_file

    calib = Path(calib)
    if not calib.is_dir() or is_easymocap(calib):
        rig = read_rig_file(calib)
        return [rig] * len(frames)
    rigs = []
    for f in frames:
        path = calib / f"{frame_name(f)}.toml"
        if not path.is_file():
            raise TorchcapError(f"calibration folder {calib} has no {path.name} for frame {f}")
        rigs.append(read_calibration(path))
        if rigs[-1].names != rigs[0].names:
            raise TorchcapError(f"{path} names cameras {rigs[-1].names}, but frame {frames[0]} has {rigs[0].names}")
    return rigs


def first_rig(calib: str | Path) -> Rig:
    """The rig of a calibration (a TOML file or an EasyMocap folder), or of the first file in a per-frame
    calibration folder."""
    from torchcap.cameras.calibration import read_calibration
    from torchcap.cameras.formats import is_easymocap, read_rig_file

    calib = Path(calib)
    if calib.is_dir() and not is_easymocap(calib):
        files = sorted(p for p in calib.glob("*.toml") if p.stem.isdigit())
        if not files:
            raise TorchcapError(f"calibration folder {calib} holds no <frame>.toml files (nor EasyMocap's intri.yml "
                                "and extri.yml)")
        return read_calibration(files[0])
    return read_rig_file(calib)


def select_frames(frames: list[int], spec: str | None) -> list[int]:
    """Frame numbers of ``frames`` inside the ``--frames`` range ``spec`` (``a:b[:step]``, b excluded)."""
    sel = parse_frames(spec)
    if sel is None:
        return frames
    start = 0 if sel.start is None else sel.start
    step = 1 if sel.step is None else sel.step
    stop = sel.stop
    chosen = [f for f in frames if f >= start and (stop is None or f < stop) and (f - start) % step == 0]
    if not chosen:
        raise TorchcapError(f"--frames {spec} selects none of the frames present ({frames[0]}..{frames[-1]})")
    return chosen
