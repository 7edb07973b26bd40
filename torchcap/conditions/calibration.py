"""Calibration errors: the rig the carver and the fit are given, when the masks were seen by the true one."""

from __future__ import annotations

import math
from dataclasses import replace

import torch

from torchcap.cameras import Rig
from torchcap.rotations import rodrigues_to_matrix


def perturb_rig(rig: Rig, rot_deg: float, pos_mm: float, focal_pct: float, generator: torch.Generator) -> Rig:
    """``rig`` with each camera's calibration wrong by a random amount (drawn once: a calibration is done once).

    Rotation: the world-to-camera rotation turned by a random rotation vector whose RMS angle is ``rot_deg``
    (each component normal with standard deviation ``rot_deg / sqrt 3``). Position: the camera centre moved by a
    random vector of RMS length ``pos_mm``. Focal: ``fx`` and ``fy`` scaled by ``1 + e``, ``e`` normal with
    standard deviation ``focal_pct`` percent. Principal point, distortion and image size are kept.
    """
    c = len(rig)
    dtype = rig.R.dtype
    omega = torch.randn(c, 3, generator=generator, dtype=dtype) * math.radians(rot_deg) / math.sqrt(3)
    shift = torch.randn(c, 3, generator=generator, dtype=dtype) * pos_mm / 1000.0 / math.sqrt(3)
    scale = 1 + torch.randn(c, generator=generator, dtype=dtype) * focal_pct / 100.0
    R = rodrigues_to_matrix(omega) @ rig.R  # an error in the camera's own frame
    centres = rig.centres + shift
    t = -(R @ centres[..., None])[..., 0]
    K = rig.K.clone()
    K[:, 0, 0] *= scale
    K[:, 1, 1] *= scale
    return replace(rig, K=K, R=R, t=t, rvec=None)
