"""Rotation helpers: pure tensor functions, batched over leading dimensions.

All matrices are proper rotations acting on column vectors (``y = R @ x``).
"""

from __future__ import annotations

import torch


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

    Kornia's :func:`~kornia.geometry.conversions.axis_angle_to_rotation_matrix`: Rodrigues' formula, and
    its Taylor series near zero, so the derivative at the zero vector is the true one
    (``d R / d r_k = [e_k]_x``; ``d R[0, 1] / d r_z = -1``) and values are exact to rounding everywhere.

    Args:
        rvec: ``(*, 3)``; direction is the axis, norm the angle in radians.

    Returns:
        ``(*, 3, 3)``.

    >>> rodrigues_to_matrix(torch.tensor([0.0, 0.0, torch.pi / 2], dtype=torch.float64)).round().tolist()
    [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    """
    import kornia.geometry.conversions as kc  # imported on use: it adds about 0.3 s to every start-up

    return kc.axis_angle_to_rotation_matrix(rvec)


def matrix_to_rodrigues(rotation: torch.Tensor) -> torch.Tensor:
    """Rotation matrices to Rodrigues vectors (inverse of :func:`rodrigues_to_matrix`).

    Kornia's :func:`~kornia.geometry.conversions.rotation_matrix_to_axis_angle`, through the quaternion,
    which is stable at 0 and at pi.

    Args:
        rotation: ``(*, 3, 3)`` proper rotations.

    Returns:
        ``(*, 3)`` with angle in [0, pi].

    >>> matrix_to_rodrigues(axis_rotation("x", torch.tensor(0.5, dtype=torch.float64))).tolist()
    [0.5, 0.0, 0.0]
    """
    import kornia.geometry.conversions as kc

    return kc.rotation_matrix_to_axis_angle(rotation.contiguous())


def is_rotation(matrix: torch.Tensor, atol: float = 1e-6) -> torch.Tensor:
    """Whether each ``(*, 3, 3)`` matrix is a proper rotation (orthonormal, det +1).

    Returns:
        ``(*)`` booleans.
    """
    eye = torch.eye(3, dtype=matrix.dtype, device=matrix.device)
    orthonormal = ((matrix @ matrix.transpose(-1, -2)) - eye).abs().amax(dim=(-1, -2)) <= atol
    return orthonormal & (torch.linalg.det(matrix) > 0)
