"""Segment frames: world points in every segment's local frame, for any body's skeleton.

A skeleton (:mod:`torchcap.bodies.base`) holds ``starts`` ``(B, J, 3)`` and ``frames`` ``(B, J, 3, 3)``; a
point's local coordinates in segment ``j`` are ``frames[j]^T (p - starts[j])``. Norms use :func:`safe_norm`,
whose gradient is zero (not NaN) at the origin.
"""

from __future__ import annotations

import torch


def safe_norm(x: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """Euclidean norm over ``dim`` with a finite (zero) gradient at the zero vector.

    ``torch.linalg.vector_norm``'s backward masks the zero vector to a zero gradient;
    ``test_gradients_finite_on_degenerate_points`` keeps that promise under test.
    """
    return torch.linalg.vector_norm(x, dim=dim)


def to_local(points: torch.Tensor, skeleton) -> torch.Tensor:
    """Points in every segment's solid frame.

    Args:
        points: ``(B, N, 3)`` world points.
        skeleton: forward kinematics of ``B`` postures.

    Returns:
        ``(B, N, J, 3)`` local coordinates.
    """
    # one batched product: local = F^T p - F^T s, as (B, N, 4) @ (B, 4, J * 3)
    b, j = skeleton.starts.shape[:2]
    ones = torch.ones(*points.shape[:2], 1, dtype=points.dtype, device=points.device)
    return (torch.cat([points, ones], -1) @ local_transform(skeleton)).reshape(b, points.shape[1], j, 3)


def local_transform(skeleton) -> torch.Tensor:
    """``(B, 4, J * 3)`` matrices ``M`` with ``[p, 1] @ M`` = every segment's local coordinates of ``p``."""
    frames, starts = skeleton.frames, skeleton.starts  # (B, J, 3, 3), (B, J, 3)
    b, j = starts.shape[:2]
    rot = frames.permute(0, 2, 1, 3).reshape(b, 3, j * 3)  # [k, (j, c)] = F[j][k, c]
    shift = -(starts[:, :, None, :] @ frames)[:, :, 0, :].reshape(b, 1, j * 3)  # -(F^T s) as a row
    return torch.cat([rot, shift], 1)


def to_local_rows(points: torch.Tensor, rows: torch.Tensor, skeleton,
                  segments: torch.Tensor | None = None) -> torch.Tensor:
    """Local coordinates of a flat set of points, each with its own skeleton row.

    Args:
        points: ``(P, 3)`` world points; ``rows``: ``(P,)`` their rows of ``skeleton`` (``B`` rows).
        segments: optional ``(P,)`` one segment per point.

    Returns:
        ``(P, J, 3)`` in every segment's frame, or ``(P, 3)`` in the given segment's frame.
    """
    m = local_transform(skeleton)  # (B, 4, J * 3)
    b, _, j3 = m.shape
    if segments is None:
        return affine_rows(points, m.index_select(0, rows)).reshape(points.shape[0], j3 // 3, 3)
    m = m.reshape(b, 4, j3 // 3, 3).permute(0, 2, 1, 3)  # (B, J, 4, 3)
    return affine_rows(points, m[rows, segments])


def affine_rows(points: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
    """``[p, 1] @ m`` for points ``(P, 3)`` and their matrices ``(P, 4, K)``: ``(P, K)``, summed in the order
    and with the roundings of ``torch.bmm`` on matrices this small (its plain loop, ``((x m0 + y m1) + z m2) + m3``,
    without fused multiply-adds; :func:`to_local_rows_reference` is the product itself)."""
    x, y, z = points[:, 0:1], points[:, 1:2], points[:, 2:3]
    return ((x * m[..., 0, :] + y * m[..., 1, :]) + z * m[..., 2, :]) + m[..., 3, :]


def to_local_rows_reference(points: torch.Tensor, rows: torch.Tensor, skeleton,
                            segments: torch.Tensor | None = None) -> torch.Tensor:
    """:func:`to_local_rows` as one gathered matrix product per point (``torch.bmm`` of ``[p, 1]`` and its row's
    matrix): the obvious version, which it equals to the last bit."""
    m = local_transform(skeleton)  # (B, 4, J * 3)
    b, _, j3 = m.shape
    homog = torch.cat([points, torch.ones_like(points[:, :1])], -1)  # (P, 4)
    if segments is None:
        return torch.bmm(homog[:, None, :], m[rows]).reshape(points.shape[0], j3 // 3, 3)
    m = m.reshape(b, 4, j3 // 3, 3).permute(0, 2, 1, 3)  # (B, J, 4, 3)
    return torch.bmm(homog[:, None, :], m[rows, segments])[:, 0]


def to_local_padded(homog: torch.Tensor, flat: torch.Tensor, skeleton) -> torch.Tensor:
    """:func:`to_local_rows` of points held padded, by one batched product per row (no gathered matrices).

    Args:
        homog: ``(B, N, 4)`` each skeleton row's points with a 1 appended (padding slots: anything finite).
        flat: ``(P,)`` the points wanted, as indices into the ``B * N`` slots.

    Returns:
        ``(P, J, 3)`` in every segment's frame.
    """
    m = local_transform(skeleton)  # (B, 4, J * 3)
    out = torch.bmm(homog, m).reshape(-1, m.shape[-1])  # (B * N, J * 3)
    return out.index_select(0, flat).reshape(flat.shape[0], m.shape[-1] // 3, 3)  # (P, J, 3), also for P = 0
