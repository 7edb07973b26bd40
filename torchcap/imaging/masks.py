"""``torchcap masks``: every camera's pictures cut into the mask layout ``carve`` and ``capture`` read.

Pictures are read, segmented (:mod:`.segment`) and written as ``OUT/<camera>/<frame>.png`` (frame numbers in
six digits, :func:`torchcap.io.frame_name`) on a few threads (OpenCV and numpy release the interpreter while
they work), one progress bar over cameras x frames. Each mask is written when done, so an error part way keeps
what was cut.
"""

from __future__ import annotations

from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from torchcap.errors import TorchcapError
from torchcap.imaging.segment import PlateModel, Segmentation, segment
from torchcap.imaging.sources import CameraImages, background, find_images

THREADS = 2
#: pictures read ahead of the ones being cut (``Executor.map`` would read a whole video first)
AHEAD = 8


def _bounded_map(pool: ThreadPoolExecutor, fn, items):
    """``fn`` over ``items`` on ``pool``, in order, with at most :data:`AHEAD` items in flight."""
    pending: deque = deque()
    for item in items:
        pending.append(pool.submit(fn, item))
        if len(pending) >= AHEAD:
            yield pending.popleft().result()
    while pending:
        yield pending.popleft().result()


@dataclass
class MaskRun:
    """What ``masks`` did: per camera the frames cut and the mean silhouette area (pixels)."""

    frames: dict[str, int] = field(default_factory=dict)
    area: dict[str, float] = field(default_factory=dict)
    seconds: float = 0.0


def write_png(mask: np.ndarray, path: Path) -> None:
    """An ``(H, W)`` bool mask as an 8-bit PNG (0 or 255), fast (OpenCV's encoder at its quickest level)."""
    import cv2

    if not cv2.imwrite(str(path), mask.astype(np.uint8) * 255, [cv2.IMWRITE_PNG_COMPRESSION, 1]):
        raise TorchcapError(f"cannot write {path}")


def check_sizes(cameras: dict[str, CameraImages], plates: dict[str, np.ndarray], calib=None) -> None:
    """Refuse a plate of another size than its camera's pictures, or pictures of another size than the calibration
    says (``calib``: a :class:`~torchcap.cameras.Rig` or None), naming the file; cameras without calibration too."""
    sizes = {} if calib is None else {n: tuple(int(s) for s in calib.sizes[i]) for i, n in enumerate(calib.names)}
    if calib is not None:
        unknown = sorted(set(cameras) - set(sizes))
        if unknown:
            raise TorchcapError(f"camera(s) {', '.join(unknown)} have pictures but no calibration")
    for name, camera in cameras.items():
        w, h = camera.size()
        ph, pw = plates[name].shape[:2]
        if (pw, ph) != (w, h):
            raise TorchcapError(f"camera {name}: its background is {pw}x{ph}, its pictures ({camera.where}) {w}x{h}")
        if name in sizes and sizes[name] != (w, h):
            raise TorchcapError(f"camera {name}: its pictures ({camera.where}) are {w}x{h}, the calibration says "
                                f"{sizes[name][0]}x{sizes[name][1]}")


def run_masks(images: str | Path, background_spec: str, out: str | Path, how: Segmentation, calib=None,
              frames: str | None = None, progress: bool = True) -> MaskRun:
    """Cut every camera's pictures in ``images`` over their backgrounds into masks in ``out``.

    Raises:
        TorchcapError: as :func:`.sources.find_images`, :func:`.sources.background` and :func:`check_sizes`; a
            picture of another size than the camera's first.
    """
    import time

    from torchcap.io import frame_name, select_frames
    from torchcap.progress import bar

    start = time.perf_counter()
    cameras = find_images(images)
    plates = {name: background(camera, background_spec) for name, camera in cameras.items()}
    check_sizes(cameras, plates, calib)
    chosen = {name: select_frames(camera.frames, frames) for name, camera in cameras.items()}
    out = Path(out)
    run = MaskRun()
    total = sum(len(f) for f in chosen.values())
    with bar(total, "masks", progress) as shown, ThreadPoolExecutor(THREADS) as pool:
        for name, camera in cameras.items():
            folder = out / name
            folder.mkdir(parents=True, exist_ok=True)
            plate = PlateModel(plates[name])

            def cut(item, name=name, plate=plate, folder=folder):
                frame, image = item
                if image.shape != plate.shape:
                    raise TorchcapError(f"camera {name} frame {frame}: the picture is {image.shape[1]}x"
                                        f"{image.shape[0]}, the camera's others {plate.shape[1]}x{plate.shape[0]}")
                mask = segment(image, plate, how)
                write_png(mask, folder / f"{frame_name(frame)}.png")
                return int(mask.sum())

            areas = []
            for area in _bounded_map(pool, cut, camera.read(chosen[name])):
                areas.append(area)
                shown.update()
            run.frames[name] = len(areas)
            run.area[name] = float(np.mean(areas)) if areas else 0.0
    run.seconds = time.perf_counter() - start
    return run
