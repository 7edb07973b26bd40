"""The virtual studio's photographs: the shaded dummy over each camera's plate, as a real camera records it.

Per camera and frame: the plate (:mod:`.plates`) darkened by the subject's floor shadow (each foot's patch of
:mod:`torchcap.conditions.shadow`, :data:`SHADOW_M` long, keeping the floor's colour: brightness times
:data:`SHADOW_GAIN`), the shaded body (:mod:`.shading`) inside its exact silhouette, a lens blur of
:data:`BLUR_PX`, Gaussian sensor noise of :data:`NOISE` (linear units), then gamma encoding and 8 bits.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy import ndimage

from torchcap.cameras import Rig
from torchcap.conditions.shadow import shadow_masks
from torchcap.imaging.plates import plate
from torchcap.imaging.shading import body_triangles, face_normals, segment_colours, shade_camera

SHADOW_M = 0.6
SHADOW_GAIN = 0.6
BLUR_PX = 0.6
NOISE = 0.008
GAMMA = 2.2


def encode(linear: np.ndarray) -> np.ndarray:
    """8-bit gamma-encoded pixels of linear values in [0, 1] (any shape)."""
    return np.round(255.0 * np.clip(linear, 0.0, 1.0) ** (1.0 / GAMMA)).astype(np.uint8)


class Studio:
    """Plates and photographs for one rig (plates made once per camera)."""

    def __init__(self, body, rig: Rig, seed: int = 0):
        self.body, self.rig, self.seed = body, rig, seed
        self.plates = [plate(rig, c, seed) for c in range(len(rig))]

    def backgrounds(self) -> list[np.ndarray]:
        """The empty plates ``(H, W, 3)`` uint8, one per camera (without noise: a plate is an average of many)."""
        return [encode(p.numpy()) for p in self.plates]

    def photographs(self, poses: torch.Tensor, silhouettes: torch.Tensor, rigs: list[Rig], frames: list[int]
                    ) -> np.ndarray:
        """``(T, C, H, W, 3)`` uint8 images of ``(T, P)`` postures whose exact silhouettes are ``(T, C, H, W)``
        (``rigs``: the rig at each frame; ``frames``: their numbers, which seed each frame's noise)."""
        vertices, faces, segment = body_triangles(self.body, poses)
        albedo = segment_colours(self.body.segment_names)[segment]  # (F, 3)
        normals = face_normals(vertices, faces)
        h, w = silhouettes.shape[-2:]
        shadows = shadow_masks(self.body, poses, rigs, SHADOW_M, h, w)
        out = np.zeros((*silhouettes.shape, 3), dtype=np.uint8)
        for t, rig in enumerate(rigs):
            for c in range(len(rig)):
                cw, ch = (int(s) for s in rig.sizes[c])
                sil = silhouettes[t, c, :ch, :cw]
                fg = shade_camera(vertices[t], faces, albedo, normals[t], sil, rig, c)
                bg = self.plates[c] * torch.where(shadows[t, c, :ch, :cw], SHADOW_GAIN, 1.0)[..., None]
                image = torch.where(sil[..., None], fg, bg).numpy()
                image = ndimage.gaussian_filter(image, (BLUR_PX, BLUR_PX, 0))
                rng = np.random.default_rng([self.seed, frames[t], c])
                out[t, c, :ch, :cw] = encode(image + rng.normal(0.0, NOISE, image.shape))
        return out


def decode(pixels: np.ndarray) -> np.ndarray:
    """Linear values of 8-bit gamma-encoded pixels (the inverse of :func:`encode` up to rounding)."""
    return (pixels.astype(np.float32) / 255.0) ** GAMMA

