"""The one projection path: world points to pixels, lens distortion and its inverse, pixels back to rays.

These functions are the package's one implementation of the camera model, for rendering,
carving and fitting alike; its conventions (world-to-camera extrinsics, OpenCV axes and
distortion, pixel centres at integers) are written down in :mod:`torchcap.cameras.rig`.
The pipeline of :func:`project` is

1. :func:`to_camera`: ``x_cam = R X + t``;
2. :func:`perspective`: ``(x, y) = x_cam[:2] / z``;
3. :func:`distort`: OpenCV's ``(k1, k2, p1, p2, k3)``;
4. :func:`normalised_to_pixels`: ``(u, v) = K (x_d, y_d, 1)``;

and :func:`pixel_rays` runs it backwards (:func:`pixels_to_normalised`, then :func:`undistort`).
Interval bounds of the same maps over boxes (the carver's cell test) are a different computation
and live with their user, :mod:`torchcap.carving.carve`.
"""

from __future__ import annotations

import torch

from torchcap.cameras.rig import DTYPE, Rig, RigBatch
from torchcap.errors import TorchcapError

#: Largest residual ``|distort(undistort(x_d)) - x_d|`` (normalised image units, about 1e-6 px at a
#: 1000 px focal length) that :func:`undistort` accepts; converged inversions reach about 1e-16.
UNDISTORT_TOLERANCE = 1e-9


class UndistortError(TorchcapError):
    """:func:`undistort` did not converge; ``residual`` is the worst miss (normalised units), ``dist`` its lens."""

    def __init__(self, message: str, residual: float, dist: list[float]):
        super().__init__(message)
        self.residual = residual
        self.dist = dist


def to_camera(points: torch.Tensor, rigs: RigBatch) -> torch.Tensor:
    """World points in every camera's frame: ``(B, N, 3)`` -> ``(B, C, N, 3)``."""
    return torch.einsum("bcij,bnj->bcni", rigs.R, points) + rigs.t[:, :, None, :]


def safe_depth(depth: torch.Tensor) -> torch.Tensor:
    """``depth`` ``(*)`` with values within 1e-12 of zero replaced by 1e-12, to divide by."""
    return torch.where(depth.abs() > 1e-12, depth, 1e-12)


def perspective(cam: torch.Tensor) -> torch.Tensor:
    """Undistorted normalised coordinates ``(*, 2)`` of camera-frame points ``(*, 3)``: ``x_cam[:2] / z``.

    Meaningful for points in front (``z > 0``); ``z`` near zero is replaced by :func:`safe_depth`.

    >>> perspective(torch.tensor([2.0, -1.0, 4.0])).tolist()
    [0.5, -0.25]
    """
    return cam[..., :2] / safe_depth(cam[..., 2])[..., None]


def distort(xy: torch.Tensor, dist: torch.Tensor) -> torch.Tensor:
    """OpenCV distortion of normalised coordinates.

    Args:
        xy: ``(*, N, 2)``; dist: ``(*, 5)`` as ``(k1, k2, p1, p2, k3)``.

    Returns:
        ``(*, N, 2)`` distorted normalised coordinates.

    >>> distort(torch.tensor([[0.5, 0.0]], dtype=DTYPE), torch.tensor([0.1, 0.0, 0.0, 0.0, 0.0], dtype=DTYPE)).tolist()
    [[0.5125, 0.0]]
    """
    k1, k2, p1, p2, k3 = (d[..., None] for d in dist.unbind(-1))
    x, y = xy.unbind(-1)
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return torch.stack([xd, yd], -1)


def undistort(xy_distorted: torch.Tensor, dist: torch.Tensor, iterations: int = 40,
              tolerance: float = UNDISTORT_TOLERANCE) -> torch.Tensor:
    """Invert :func:`distort` by fixed-point iteration (OpenCV's ``undistortPoints`` scheme), checked.

    After ``iterations`` steps the result is distorted again and compared with the input; a miss
    beyond ``tolerance`` (normalised image units) at any point raises. The iteration converges for
    the mild-to-moderate lenses of real studios; it fails for strong ones towards the image corners
    (``k1 = -0.6, k2 = 0.35`` beyond a distorted radius of about 0.9), where a distorted point may
    even lie outside the range of :func:`distort`.

    It raises rather than returning a flag: a ray from a non-converged inversion can be wrong by
    hundreds of pixels and nothing downstream can use it, and a flag would let a caller that forgets
    to read it render or fit from those rays silently.

    Args:
        xy_distorted: ``(*, N, 2)`` distorted normalised coordinates; dist: ``(*, 5)``.

    Returns:
        ``(*, N, 2)`` undistorted normalised coordinates.

    Raises:
        UndistortError: a :class:`~torchcap.errors.TorchcapError` naming the worst point's lens
            coefficients, the point and its residual.
    """
    k1, k2, p1, p2, k3 = (d[..., None] for d in dist.unbind(-1))
    xd, yd = xy_distorted.unbind(-1)
    x, y = xd.clone(), yd.clone()
    for _ in range(iterations):
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        x, y = (xd - dx) / radial, (yd - dy) / radial
    xy = torch.stack([x, y], -1)
    _check_undistorted(xy, xy_distorted, dist, iterations, tolerance)
    return xy


def _check_undistorted(xy: torch.Tensor, xy_distorted: torch.Tensor, dist: torch.Tensor, iterations: int,
                       tolerance: float) -> None:
    residual = (distort(xy, dist) - xy_distorted).norm(dim=-1)  # (*, N)
    failed = ~(residual <= tolerance)  # NaN (a diverged iteration) fails too
    if not bool(failed.any()):
        return
    worst = int(torch.where(failed, residual.nan_to_num(float("inf")), -1.0).argmax())
    lens = dist[..., None, :].expand(*residual.shape, 5).reshape(-1, 5)[worst].tolist()
    point = xy_distorted.reshape(-1, 2)[worst].tolist()
    miss = float(residual.reshape(-1)[worst])
    coefficients = ", ".join(f"{k}={v:.6g}" for k, v in zip(("k1", "k2", "p1", "p2", "k3"), lens, strict=True))
    raise UndistortError(
        f"lens distortion ({coefficients}) could not be inverted: after {iterations} iterations the distorted "
        f"point ({point[0]:.6g}, {point[1]:.6g}) is missed by {miss:.3g} (normalised image units, tolerance "
        f"{tolerance:g}; {int(failed.sum())} of {failed.numel()} points fail); the lens is too strong for its "
        f"field of view", miss, lens)


def normalised_to_pixels(xy: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Pixel coordinates ``(*, N, 2)`` of (distorted) normalised coordinates ``(*, N, 2)``; ``K`` ``(*, 3, 3)``."""
    return torch.stack(pixel_coordinates(xy, K), -1)


def pixel_coordinates(xy: torch.Tensor, K: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`normalised_to_pixels` as two tensors ``u``, ``v`` ``(*, N)`` (no stacking, for hot loops)."""
    u = K[..., 0, 0, None] * xy[..., 0] + K[..., 0, 1, None] * xy[..., 1] + K[..., 0, 2, None]
    v = K[..., 1, 1, None] * xy[..., 1] + K[..., 1, 2, None]
    return u, v


def pixels_to_normalised(uv: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`normalised_to_pixels`: ``(*, N, 2)`` pixels to (distorted) normalised coordinates."""
    y = (uv[..., 1] - K[..., 1, 2, None]) / K[..., 1, 1, None]
    x = (uv[..., 0] - K[..., 0, 2, None] - K[..., 0, 1, None] * y) / K[..., 0, 0, None]
    return torch.stack([x, y], -1)


def project(points: torch.Tensor, rigs: RigBatch) -> tuple[torch.Tensor, torch.Tensor]:
    """Project world points into every camera of every rig.

    Args:
        points: ``(B, N, 3)`` world points (one point set per rig).
        rigs: ``B`` rigs of ``C`` cameras.

    Returns:
        ``uv`` ``(B, C, N, 2)`` pixel coordinates and ``depth`` ``(B, C, N)`` (z in the
        camera frame; a point is in front of the camera iff depth > 0). Points at
        depth <= 0 get meaningless ``uv``; callers test depth first.
    """
    u, v, depth = project_coordinates(points, rigs)
    return torch.stack([u, v], -1), depth


def project_coordinates(points: torch.Tensor, rigs: RigBatch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`project` with the pixel coordinates apart: ``u``, ``v`` and ``depth``, each ``(B, C, N)``.

    For callers that use ``u`` and ``v`` separately (the carver's pixel look-up), which saves stacking them.
    """
    cam = to_camera(points, rigs)  # (B, C, N, 3)
    xy = perspective(cam)
    if rigs.has_distortion:  # zero coefficients map every finite point to itself: skip the work
        xy = distort(xy, rigs.dist)
    u, v = pixel_coordinates(xy, rigs.K)
    return u, v, cam[..., 2]


def nearest_pixel(uv: torch.Tensor) -> torch.Tensor:
    """Integer pixel ``(*, 2)`` (column i, row j) whose centre is nearest to ``uv`` ``(*, 2)``: ``floor(uv + 0.5)``.

    Elementwise, so a single coordinate ``(*)`` gives its pixel index ``(*)``.

    Indices are limited to ``[-1e9, 1e9]`` (off every image), so that the conversion to integers is
    defined for points projected from near the camera plane.

    >>> nearest_pixel(torch.tensor([[0.49, 0.5], [-0.5, 1e30]])).tolist()
    [[0, 1], [0, 1000000000]]
    """
    return (uv + 0.5).clamp_(-1e9, 1e9).floor_().to(torch.long)  # in place: one temporary


def pixel_rays(rig: Rig, camera: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Rays through every pixel centre of one camera.

    Returns:
        ``origin`` ``(3,)`` (the camera centre) and unit ``directions`` ``(H, W, 3)`` in the
        world, for pixel centres ``u = i, v = j``; distortion is inverted with :func:`undistort`.

    Raises:
        TorchcapError: the camera's distortion cannot be inverted over its image (naming the camera).
    """
    one = rig[camera]
    w, h = (int(s) for s in one.sizes[0])
    v, u = torch.meshgrid(torch.arange(h, dtype=DTYPE), torch.arange(w, dtype=DTYPE), indexing="ij")
    uv = torch.stack([u, v], -1).reshape(1, -1, 2)  # (1, H W, 2)
    xy = pixels_to_normalised(uv, one.K)
    if one.has_distortion:
        try:
            xy = undistort(xy, one.dist)
        except UndistortError as err:
            focal = float(one.K[0, :2, :2].diagonal().max())
            raise TorchcapError(f"camera {one.names[0]!r}: {err} (about {err.residual * focal:.3g} px)") from None
    d_cam = torch.cat([xy[0], torch.ones(xy.shape[1], 1, dtype=DTYPE)], -1)
    d_world = d_cam @ one.R[0]  # R^T d for each row
    d_world = d_world / d_world.norm(dim=-1, keepdim=True)
    return rig.centres[camera], d_world.reshape(h, w, 3)
