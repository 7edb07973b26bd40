"""Empty-studio background plates: a tiled floor and textured walls, seen through each camera's own lens.

A pixel whose ray meets the floor (``z = 0``, in front of the camera) shows the floor's tiles (:data:`TILE_M`
squares of two greys) at that point, out to the walls :data:`ROOM_M` from the origin, so the floor is consistent
between cameras and bends with the lens distortion; other pixels show the wall, a cool grey with a smooth mottled
texture. Both carry fine texture from a seeded random field, the same for a camera at every frame.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy import ndimage

from torchcap.cameras import DTYPE, Rig
from torchcap.conditions.shadow import floor_points

TILE_M = 0.5
FLOOR = ((0.44, 0.45, 0.47), (0.52, 0.53, 0.55))
WALL = (0.58, 0.60, 0.64)
#: the floor reaches this far from the origin (m) in x and y; beyond it the walls stand
ROOM_M = 8.0
#: relative brightness variation of the mottled texture at coarse and fine scales
MOTTLE, GRAIN = 0.10, 0.04


def _field(rng: np.random.Generator, h: int, w: int, sigma: float) -> np.ndarray:
    """``(H, W)`` smooth random field of unit standard deviation (Gaussian-filtered white noise)."""
    f = ndimage.gaussian_filter(rng.standard_normal((h, w)), sigma, mode="wrap")
    return f / max(float(f.std()), 1e-12)


def plate(rig: Rig, camera: int, seed: int = 0) -> torch.Tensor:
    """``(H, W, 3)`` the empty studio seen by one camera, linear RGB in [0, 1]."""
    w, h = (int(s) for s in rig.sizes[camera])
    hits, seen = floor_points(rig[camera], h, w)
    at = hits[0].numpy()
    on_floor = seen[0].numpy() & (np.abs(at) < ROOM_M).all(-1)
    rng = np.random.default_rng([seed, camera])
    texture = 1 + MOTTLE * _field(rng, h, w, 24.0) + GRAIN * _field(rng, h, w, 1.5)
    checker = (np.floor(at[..., 0] / TILE_M) + np.floor(at[..., 1] / TILE_M)) % 2  # (H, W) 0 or 1
    floor = np.where(checker[..., None] > 0, np.asarray(FLOOR[1]), np.asarray(FLOOR[0]))
    image = np.where(on_floor[..., None], floor, np.asarray(WALL)) * texture[..., None]
    return torch.from_numpy(np.clip(image, 0, 1)).to(DTYPE)
