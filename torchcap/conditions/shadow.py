"""A floor shadow that segmentation keeps: a dark patch on the floor, joined to the feet, added to every mask.

The patch is one rectangle on the floor (``z = 0``) per foot (the two lowest segment end points of the posed
body): from the foot along the floor direction :data:`LIGHT_AZIMUTH` away from the light, of the given length and
:data:`SHADOW_WIDTH` wide, starting :data:`UNDER_FOOT` behind the foot point so that it meets the foot. Each
camera's pixels are cast back onto the floor (through the calibration's distortion) and set where they land inside
the patch, so it is exact for any camera.
"""

from __future__ import annotations

import math

import torch

from torchcap.cameras.projection import pixels_to_normalised, undistort

#: direction (radians from +x) in which shadows fall on the floor
LIGHT_AZIMUTH = math.radians(30.0)
#: width of each foot's patch (m)
SHADOW_WIDTH = 0.15
#: each patch starts this far (m) behind its foot point: under the foot
UNDER_FOOT = 0.08


def feet(body, poses: torch.Tensor) -> torch.Tensor:
    """``(T, 2, 2)`` floor positions x, y of the feet: the two lowest segment end points of each posture."""
    sk = body(poses)
    ends = torch.cat([sk.starts, sk.ends], 1)  # (T, 2J, 3)
    lowest = ends[..., 2].argsort(dim=1)[:, :2]
    return torch.gather(ends[..., :2], 1, lowest[..., None].expand(-1, -1, 2))


def floor_points(rig, height: int, width: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Where each pixel's ray meets the floor: ``(C, H, W, 2)`` x, y and ``(C, H, W)`` whether it does (in front of
    the camera, and the pixel inside the camera's own image)."""
    v, u = torch.meshgrid(torch.arange(height, dtype=torch.float64), torch.arange(width, dtype=torch.float64),
                          indexing="ij")
    uv = torch.stack([u, v], -1).reshape(1, -1, 2).expand(len(rig), -1, -1)
    xy = pixels_to_normalised(uv, rig.K.to(torch.float64))
    if rig.has_distortion:
        xy = undistort(xy, rig.dist.to(torch.float64), fisheye=rig.fisheye)
    rays_cam = torch.cat([xy, torch.ones_like(xy[..., :1])], -1)  # (C, N, 3)
    rays = rays_cam @ rig.R.to(torch.float64)  # world directions (R^T d)
    centres = rig.centres.to(torch.float64)
    s = -centres[:, None, 2] / torch.where(rays[..., 2].abs() > 1e-12, rays[..., 2], 1e-12)
    hit = centres[:, None, :2] + s[..., None] * rays[..., :2]
    inside = (s > 0) & (uv[..., 0] < rig.sizes[:, None, 0]) & (uv[..., 1] < rig.sizes[:, None, 1])
    return hit.reshape(len(rig), height, width, 2), inside.reshape(len(rig), height, width)


def shadow_masks(body, poses: torch.Tensor, rigs: list, length: float, height: int, width: int) -> torch.Tensor:
    """``(T, C, H, W)`` the pixels of each frame's floor shadow in each camera (``rigs``: one per frame)."""
    at = feet(body, poses).to(torch.float64)
    along = torch.tensor([math.cos(LIGHT_AZIMUTH), math.sin(LIGHT_AZIMUTH)], dtype=torch.float64)
    across = torch.stack([-along[1], along[0]])
    out = torch.zeros(len(rigs), len(rigs[0]), height, width, dtype=torch.bool)
    cache: dict[int, tuple[torch.Tensor, torch.Tensor]] = {}
    for t, rig in enumerate(rigs):
        if id(rig) not in cache:
            cache[id(rig)] = floor_points(rig, height, width)
        hit, inside = cache[id(rig)]
        for foot in at[t]:
            rel = hit - foot
            a, b = rel @ along, rel @ across
            out[t] |= inside & (a >= -UNDER_FOOT) & (a <= length) & (b.abs() <= SHADOW_WIDTH / 2)
    return out


