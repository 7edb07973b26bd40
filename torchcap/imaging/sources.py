"""Where a shoot's pictures come from: a folder of images per camera or a video per camera, and background plates.

``--images DIR`` holds either ``DIR/<camera>/<frame>.png|jpg|...`` (frames numbered by file name, as masks are:
:mod:`torchcap.io`) or ``DIR/<camera>.mp4|avi|mov|mkv`` (frames numbered from 0, read with OpenCV's video reader);
a camera may not have both. ``--background DIR`` holds ``DIR/<camera>.png`` (any image format), or is
``median:N``: the per-pixel median of N frames spread evenly over the camera's sequence.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from torchcap.errors import TorchcapError

VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv")


def read_image(path: Path) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB of an image file (grey images repeated over the channels, alpha dropped)."""
    import cv2

    image = cv2.imread(str(path), cv2.IMREAD_COLOR)  # BGR, 8 bits
    if image is None:
        raise TorchcapError(f"cannot read image {path}")
    return np.ascontiguousarray(image[..., ::-1])


@dataclass
class CameraImages:
    """One camera's pictures: image files by frame number, or a video whose frames are numbered from 0."""

    name: str
    files: dict[int, Path] | None = None
    video: Path | None = None
    count: int = 0

    @property
    def frames(self) -> list[int]:
        return sorted(self.files) if self.files is not None else list(range(self.count))

    @property
    def where(self) -> Path:
        assert self.files is not None or self.video is not None
        return self.video if self.video is not None else next(iter(self.files.values())).parent  # type: ignore

    def read(self, frames: list[int]):
        """Yield ``(frame, (H, W, 3) uint8)`` for ``frames`` (ascending), a video read through once."""
        if self.files is not None:
            for f in frames:
                yield f, read_image(self.files[f])
            return
        import cv2

        capture = cv2.VideoCapture(str(self.video))
        wanted = set(frames)
        try:
            for index in range(max(frames) + 1 if frames else 0):
                ok, image = capture.read()
                if not ok:
                    raise TorchcapError(f"video {self.video}: cannot read frame {index} (of {self.count})")
                if index in wanted:
                    yield index, np.ascontiguousarray(image[..., ::-1])
        finally:
            capture.release()

    def size(self) -> tuple[int, int]:
        """``(width, height)`` of the first picture."""
        for _, image in self.read(self.frames[:1]):
            return image.shape[1], image.shape[0]
        raise TorchcapError(f"camera {self.name}: no picture in {self.where}")


def _video(path: Path) -> CameraImages:
    import cv2

    capture = cv2.VideoCapture(str(path))
    try:
        if not capture.isOpened():
            raise TorchcapError(f"cannot open video {path}")
        count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        capture.release()
    if count <= 0:
        raise TorchcapError(f"video {path} holds no frame")
    return CameraImages(path.stem, video=path, count=count)


def find_images(folder: str | Path) -> dict[str, CameraImages]:
    """Every camera's pictures in ``folder`` (module docstring), by camera name.

    Raises:
        TorchcapError: no such folder, nothing in it, a camera with both a folder and a video, badly named files.
    """
    from torchcap.io import camera_files

    folder = Path(folder)
    if not folder.is_dir():
        raise TorchcapError(f"--images {folder} is not a folder")
    cameras: dict[str, CameraImages] = {}
    for entry in sorted(folder.iterdir()):
        if entry.is_dir():
            files, _ = camera_files(entry)
            if files:
                cameras[entry.name] = CameraImages(entry.name, files=files)
        elif entry.suffix.lower() in VIDEO_SUFFIXES:
            if entry.stem in cameras:
                raise TorchcapError(f"camera {entry.stem} has both a folder of images and the video {entry}; keep one")
            cameras[entry.stem] = _video(entry)
    if not cameras:
        raise TorchcapError(f"--images {folder} holds no camera (a folder of images or a video per camera)")
    return cameras


def parse_median(spec: str) -> int | None:
    """N of ``median:N``, or None for a folder of plates."""
    if not spec.startswith("median:"):
        return None
    try:
        n = int(spec.split(":", 1)[1])
    except ValueError:
        n = 0
    if n < 3:
        raise TorchcapError(f"--background {spec}: N of median:N must be a whole number of at least 3")
    return n


def background(camera: CameraImages, spec: str) -> np.ndarray:
    """``(H, W, 3)`` uint8: the camera's plate from ``spec`` (a folder, or ``median:N``).

    Raises:
        TorchcapError: no plate for the camera, an unreadable plate, too few frames for the median.
    """
    n = parse_median(spec)
    if n is not None:
        frames = camera.frames
        if len(frames) < n:
            raise TorchcapError(f"camera {camera.name}: --background median:{n} needs {n} frames, it has "
                                f"{len(frames)}")
        chosen = [frames[round(k * (len(frames) - 1) / (n - 1))] for k in range(n)]
        stack = np.stack([image for _, image in camera.read(sorted(set(chosen)))])
        return np.median(stack, axis=0).astype(np.uint8)
    folder = Path(spec)
    if not folder.is_dir():
        raise TorchcapError(f"--background {spec} is neither a folder of plates nor median:N")
    plates = [p for p in sorted(folder.glob(f"{camera.name}.*")) if p.is_file()]
    if not plates:
        raise TorchcapError(f"camera {camera.name} has images but no background plate {folder}/{camera.name}.png")
    if len(plates) > 1:
        raise TorchcapError(f"camera {camera.name} has several plates: {', '.join(p.name for p in plates)}; keep one")
    return read_image(plates[0])
