"""Silhouettes from pictures: background subtraction, then clean-up of the mask.

A pixel is foreground when its colour ``I`` is far from the background's ``E`` at that pixel:

- plainly (:func:`colour_distance`): ``|I - E| > T`` (8-bit levels), which also keeps the subject's shadow;
- with ``shadows`` (:func:`shadow_aware`), as Horprasert, Harwood and Davis (1999) separate shadows from objects:
  the brightness distortion ``a = I.E / E.E`` (how much darker or brighter the pixel is along the background's
  own colour) and the chromaticity distortion ``CD = |I - a E|`` (how far its colour is from the background's
  hue). A pixel is background when ``CD <= T_cd`` and ``a`` lies in :data:`SHADOW_BRIGHTNESS` (a shadow is the
  background's colour, darker), foreground otherwise. Gamma encoding keeps colours proportional, so the test
  works on encoded pixels as on linear ones.

Then (:func:`clean`) components smaller than ``min_area`` pixels are dropped, holes smaller than ``max_hole``
pixels (background components not touching the border) are filled, and optionally only the ``largest``
components are kept.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: default thresholds (8-bit levels) of the colour distance and, with ``shadows``, of the chromaticity distortion
#: (measured on the virtual studio's images: docs/real-cameras.md)
THRESHOLD = {False: 30.0, True: 18.0}
#: the brightness distortion of a shadow or of the background itself (lower: darker than any shadow)
SHADOW_BRIGHTNESS = (0.45, 1.15)


@dataclass(frozen=True)
class Segmentation:
    """How pictures are cut into masks (the ``torchcap masks`` options)."""

    threshold: float | None = None  # None: THRESHOLD[shadows]
    shadows: bool = False
    min_area: int = 20
    max_hole: int = 50
    largest: int = 0  # 0: keep every component of at least min_area


class PlateModel:
    """A background plate ``(H, W, 3)`` uint8 prepared once for many pictures: its channels as contiguous float32
    planes and ``1 / (E.E + 1)`` (the + 1: a black background pixel has no hue)."""

    def __init__(self, plate: np.ndarray):
        self.shape = plate.shape
        e = plate.astype(np.float32)
        self.channels = [np.ascontiguousarray(e[..., k]) for k in range(3)]
        self.inverse = 1.0 / (np.einsum("hwc,hwc->hw", e, e) + 1.0)


def _planes(image: np.ndarray) -> list[np.ndarray]:
    return [np.ascontiguousarray(image[..., k], dtype=np.float32) for k in range(3)]


def colour_distance(image: np.ndarray, plate: PlateModel, threshold: float) -> np.ndarray:
    """``(H, W)`` bool: ``|I - E| > threshold`` for an ``(H, W, 3)`` uint8 picture ``image``."""
    d2 = np.zeros(plate.shape[:2], np.float32)
    for i, e in zip(_planes(image), plate.channels):
        d2 += (i - e) ** 2
    return d2 > threshold * threshold


def shadow_aware(image: np.ndarray, plate: PlateModel, threshold: float) -> np.ndarray:
    """``(H, W)`` bool: foreground by brightness and chromaticity distortion (module docstring).

    ``|I - a E|^2 = I.I - (I.E)^2 / E.E``: the chromaticity distortion from two dot products, no residual image."""
    i = _planes(image)
    ie, ii = np.zeros(plate.shape[:2], np.float32), np.zeros(plate.shape[:2], np.float32)
    for a, b in zip(i, plate.channels):
        ie += a * b
        ii += a * a
    a = ie * plate.inverse
    cd2 = ii - ie * a
    background = (cd2 <= threshold * threshold) & (a >= SHADOW_BRIGHTNESS[0]) & (a <= SHADOW_BRIGHTNESS[1])
    return ~background


def shadow_aware_reference(image: np.ndarray, plate: np.ndarray, threshold: float) -> np.ndarray:
    """:func:`shadow_aware` pixel by pixel from the definitions (the slow, obvious version, for tests)."""
    out = np.zeros(image.shape[:2], bool)
    for j in range(image.shape[0]):
        for k in range(image.shape[1]):
            i, e = image[j, k].astype(float), plate[j, k].astype(float)
            a = float(i @ e) / (float(e @ e) + 1.0)
            cd = float(np.linalg.norm(i - a * e))
            out[j, k] = not (cd <= threshold and SHADOW_BRIGHTNESS[0] <= a <= SHADOW_BRIGHTNESS[1])
    return out


def clean(mask: np.ndarray, how: Segmentation) -> np.ndarray:
    """``(H, W)`` bool ``mask`` after the speck, hole and component steps (module docstring); a median filter
    was tried and left out: it rounds thin limbs' ends (IoU 0.987 against 0.993 without, measured)."""
    import cv2

    m = mask.astype(np.uint8)
    if how.min_area > 1 or how.largest:
        n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
        area = stats[1:, cv2.CC_STAT_AREA]
        keep = area >= how.min_area
        if how.largest and keep.sum() > how.largest:
            keep &= area >= np.sort(area[keep])[-how.largest]
        m = np.r_[False, keep][labels].astype(np.uint8)
    if how.max_hole > 0:
        n, labels, stats, _ = cv2.connectedComponentsWithStats(1 - m, connectivity=4)
        x, y, w, h, area = (stats[1:, k] for k in range(5))
        inner = (x > 0) & (y > 0) & (x + w < m.shape[1]) & (y + h < m.shape[0])  # not touching the border
        m = m | np.r_[False, inner & (area < how.max_hole)][labels].astype(np.uint8)
    return m.astype(bool)


def segment(image: np.ndarray, plate: np.ndarray | PlateModel, how: Segmentation) -> np.ndarray:
    """``(H, W)`` bool silhouette of ``(H, W, 3)`` uint8 ``image`` over its background ``plate`` (a picture, or a
    :class:`PlateModel` of it for many pictures)."""
    model = plate if isinstance(plate, PlateModel) else PlateModel(plate)
    test = shadow_aware if how.shadows else colour_distance
    threshold = THRESHOLD[how.shadows] if how.threshold is None else how.threshold
    return clean(test(image, model, threshold), how)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two boolean masks (1 when both are empty)."""
    union = int(np.logical_or(a, b).sum())
    return 1.0 if union == 0 else int(np.logical_and(a, b).sum()) / union
