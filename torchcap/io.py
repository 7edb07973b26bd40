"""The studio's files: silhouette masks, postures, and the render layout.

Layout written by ``torchcap render`` (and what real cameras provide)::

    DIR/calibration.toml                 the rig (anipose / Pose2Sim format)
    DIR/calibration/<frame>.toml         per-frame rigs, only for moving rigs (ORT)
    DIR/masks/<camera name>/<frame>.png  one silhouette per camera and frame
    DIR/poses.csv                        frame, then the 32 posture parameters

``<frame>`` is the frame number in six digits (``000000.png``). A mask pixel is
set where its value is above half its range: 1-bit, 8/16-bit grey, palette,
RGB and RGBA PNGs are all read (colour through its grey level, alpha ignored).
"""

from __future__ import annotations

from collections import Counter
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
            mode = img.mode
            if mode == "1":
                array = np.asarray(img, dtype=bool)
            elif mode in ("I;16", "I;16B", "I;16L", "I"):  # PNG grey is at most 16 bits
                array = np.asarray(img).astype(np.int64) > 32767
            elif mode in ("L", "LA"):
                array = np.asarray(img.getchannel(0)) > 127
            else:  # RGB, RGBA, P and others: through the grey level
                array = np.asarray(img.convert("L")) > 127
    except (OSError, ValueError) as err:
        raise TorchcapError(f"cannot read mask {path}: {err}") from None
    return np.array(array, dtype=bool), _MODE_NAMES.get(mode, mode)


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


def mask_frames(masks_dir: Path, rig: Rig) -> list[int]:
    """Frame numbers present for every camera, after checking folders and frames agree.

    Raises:
        TorchcapError: a folder missing for a calibrated camera, a folder without
            calibration, bad file names, or frames present for some cameras only.
    """
    if not masks_dir.is_dir():
        raise TorchcapError(f"mask folder {masks_dir} not found")
    folders = {p.name for p in masks_dir.iterdir() if p.is_dir()}
    missing = [n for n in rig.names if n not in folders]
    if missing:
        raise TorchcapError(f"no mask folder for calibrated camera(s) {', '.join(missing)} in {masks_dir}")
    extra = sorted(folders - set(rig.names))
    if extra:
        raise TorchcapError(f"mask folder(s) {', '.join(extra)} in {masks_dir} have no camera in the calibration")
    per_camera = {}
    for name in rig.names:
        frames = []
        for f in sorted((masks_dir / name).glob("*.png")):
            if not f.stem.isdigit():
                raise TorchcapError(f"mask {f} is not named by its frame number (like 000000.png)")
            frames.append(int(f.stem))
        if not frames:
            raise TorchcapError(f"mask folder {masks_dir / name} holds no PNG masks")
        per_camera[name] = set(frames)
    every = set.intersection(*per_camera.values())
    some = set.union(*per_camera.values())
    if every != some:
        lacking = {n: sorted(some - s)[:5] for n, s in per_camera.items() if some - s}
        detail = "; ".join(f"{n} lacks frame(s) {', '.join(map(str, fr))}" for n, fr in lacking.items())
        raise TorchcapError(f"frames are present for some cameras and not others: {detail}")
    return sorted(every)


def read_masks(masks_dir: str | Path, rig: Rig, frames: list[int]) -> tuple[torch.Tensor, Counter]:
    """Masks of the given frames for every camera of ``rig``.

    Returns:
        ``(T, C, H, W)`` booleans padded to the largest image (False beyond a camera's
        own size) and a count of the formats read.
    """
    masks_dir = Path(masks_dir)
    w_max, h_max = int(rig.sizes[:, 0].max()), int(rig.sizes[:, 1].max())
    out = torch.zeros(len(frames), len(rig), h_max, w_max, dtype=torch.bool)
    formats: Counter = Counter()
    for c, name in enumerate(rig.names):
        w, h = (int(s) for s in rig.sizes[c])
        for t, frame in enumerate(frames):
            path = masks_dir / name / f"{frame_name(frame)}.png"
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
    table = pd.read_csv(path)
    for name in bodies.names() if body is None else (body,):
        expected = ["frame"] + parameter_names(name)
        if list(table.columns) == expected:
            return (table["frame"].astype(int).tolist(),
                    torch.tensor(table[expected[1:]].to_numpy(), dtype=torch.float64))
    raise TorchcapError(f"{path} must have the columns frame + the posture parameters of the "
                        f"{body or ' or '.join(bodies.names())} body")


def read_rigs(calib: str | Path, frames: list[int]) -> list[Rig]:
    """The rig at each frame: one calibration file for all, or a folder of ``<frame>.toml`` files (moving rigs)."""
    from torchcap.cameras.calibration import read_calibration

    calib = Path(calib)
    if not calib.is_dir():
        rig = read_calibration(calib)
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
    """The rig of a calibration file, or of the first file in a per-frame calibration folder."""
    from torchcap.cameras.calibration import read_calibration

    calib = Path(calib)
    if calib.is_dir():
        files = sorted(p for p in calib.glob("*.toml") if p.stem.isdigit())
        if not files:
            raise TorchcapError(f"calibration folder {calib} holds no <frame>.toml files")
        return read_calibration(files[0])
    return read_calibration(calib)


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
