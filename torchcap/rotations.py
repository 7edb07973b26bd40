"""Rotation helpers: pure tensor functions, batched over leading dimensions.

All matrices are proper rotations acting on column vectors (``y = R @ x``).
"""

from __future__ import annotations

import torch

_AXES = {"x": 0, "y": 1, "z": 2}


def axis_rotation(axis: str, angle: torch.Tensor) -> torch.Tensor:
    """Rotation by ``angle`` about a coordinate axis.

    Args:
        axis: ``"x"``, ``"y"`` or ``"z"``.
        angle: ``(*)`` radians.

    Returns:
        ``(*, 3, 3)`` rotation matrices. Smooth in ``angle`` everywhere (no poles).

    >>> axis_rotation("z", torch.tensor(0.0)).diagonal().tolist()
    [1.0, 1.0, 1.0]
    """
    c, s = torch.cos(angle), torch.sin(angle)
    one, zero = torch.ones_like(angle), torch.zeros_like(angle)
    if axis == "x":
        rows = [one, zero, zero, zero, c, -s, zero, s, c]
    elif axis == "y":
        rows = [c, zero, s, zero, one, zero, -s, zero, c]
    elif axis == "z":
        rows = [c, -s, zero, s, c, zero, zero, zero, one]
    else:
        raise ValueError(f"unknown axis {axis!r}")
    return torch.stack(rows, dim=-1).reshape(*angle.shape, 3, 3)


def rodrigues_to_matrix(rvec: torch.Tensor) -> torch.Tensor:
    """Rodrigues (axis-angle) vectors to rotation matrices, as OpenCV's ``Rodrigues``.

    Args:
        rvec: ``(*, 3)``; direction is the axis, norm the angle in radians.

    Returns:
        ``(*, 3, 3)``.
    """
    theta = rvec.norm(dim=-1, keepdim=True)  # (*, 1)
    small = theta < 1e-12
    axis = rvec / torch.where(small, torch.ones_like(theta), theta)
    kx, ky, kz = axis.unbind(-1)
    zero = torch.zeros_like(kx)
    k = torch.stack([zero, -kz, ky, kz, zero, -kx, -ky, kx, zero], -1).reshape(*rvec.shape[:-1], 3, 3)
    eye = torch.eye(3, dtype=rvec.dtype, device=rvec.device).expand_as(k)
    s = torch.sin(theta)[..., None]
    c = torch.cos(theta)[..., None]
    return eye + s * k + (1 - c) * (k @ k)


def matrix_to_rodrigues(rotation: torch.Tensor) -> torch.Tensor:
    """Rotation matrices to Rodrigues vectors (inverse of :func:`rodrigues_to_matrix`).

    Uses the quaternion route, which is stable at 0 and at pi.

    Args:
        rotation: ``(*, 3, 3)`` proper rotations.

    Returns:
        ``(*, 3)`` with angle in [0, pi].
    """
    import kornia.geometry.conversions as kc

    quat = kc.rotation_matrix_to_quaternion(rotation.contiguous())  # (*, 4) as (w, x, y, z)
    return kc.quaternion_to_axis_angle(quat)


def is_rotation(matrix: torch.Tensor, atol: float = 1e-6) -> torch.Tensor:
    """Whether each ``(*, 3, 3)`` matrix is a proper rotation (orthonormal, det +1).

    Returns:
        ``(*)`` booleans.
    """
    eye = torch.eye(3, dtype=matrix.dtype, device=matrix.device)
    orthonormal = ((matrix @ matrix.transpose(-1, -2)) - eye).abs().amax(dim=(-1, -2)) <= atol
    return orthonormal & (torch.linalg.det(matrix) > 0)
