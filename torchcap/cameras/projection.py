"""The one projection path: world points to pixels, lens distortion and its inverse, pixels back to rays.

These functions are the package's one implementation of the camera model, for rendering,
carving and fitting alike; its conventions (world-to-camera extrinsics, OpenCV axes and
distortion, pixel centres at integers) are written down in :mod:`torchcap.cameras.rig`.
The pipeline of :func:`project` is

1. :func:`to_camera`: ``x_cam = R X + t``;
2. :func:`perspective`: ``(x, y) = x_cam[:2] / z``;
3. :func:`distort`: OpenCV's ``(k1, k2, p1, p2, k3)``, or for a fisheye camera OpenCV's fisheye model
   (:func:`distort_fisheye`);
4. :func:`normalised_to_pixels`: ``(u, v) = K (x_d, y_d, 1)``;

and :func:`pixel_rays` runs it backwards (:func:`pixels_to_normalised`, then :func:`undistort`).
Interval bounds of the same maps over boxes (the carver's cell test) are a different computation
and live with their user, :mod:`torchcap.carving.carve`.
"""

from __future__ import annotations

import math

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


def distort(xy: torch.Tensor, dist: torch.Tensor, fisheye: torch.Tensor | None = None) -> torch.Tensor:
    """OpenCV distortion of normalised coordinates.

    Args:
        xy: ``(*, N, 2)``; dist: ``(*, 5)`` as ``(k1, k2, p1, p2, k3)``; fisheye: ``(*)`` booleans, the cameras
            distorted by :func:`distort_fisheye` instead (their ``(k1, k2, k3, k4)`` in ``dist[..., :4]``).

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
    out = torch.stack([xd, yd], -1)
    if fisheye is not None and bool(fisheye.any()):
        out = torch.where(fisheye[..., None, None], distort_fisheye(xy, dist), out)
    return out


def _fisheye_gain(theta: torch.Tensor, dist: torch.Tensor) -> torch.Tensor:
    """``theta_d / theta = 1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8`` ``(*, N)``; ``dist`` ``(*, 5)``."""
    k1, k2, k3, k4 = (d[..., None] for d in dist[..., :4].unbind(-1))
    t2 = theta * theta
    return 1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))


def distort_fisheye(xy: torch.Tensor, dist: torch.Tensor) -> torch.Tensor:
    """OpenCV's fisheye distortion (``cv2.fisheye``) of normalised coordinates ``(*, N, 2)``, coefficients
    ``(k1, k2, k3, k4)`` in ``dist[..., :4]``: the point at angle ``theta = atan(r)`` off the axis goes to radius
    ``theta (1 + k1 theta^2 + ... + k4 theta^8)``. Smooth at the axis (the gain ``theta_d / r`` tends to 1)."""
    r = xy.norm(dim=-1)
    theta = torch.atan(r)
    small = r < 1e-8
    # atan(r) / r = 1 - r^2 / 3 + ... near the axis, where the quotient would lose its digits
    scale = torch.where(small, 1 - r * r / 3, theta / torch.where(small, torch.ones_like(r), r))
    return xy * (scale * _fisheye_gain(theta, dist))[..., None]


def undistort(xy_distorted: torch.Tensor, dist: torch.Tensor, iterations: int = 40,
              tolerance: float = UNDISTORT_TOLERANCE, fisheye: torch.Tensor | None = None) -> torch.Tensor:
    """Invert :func:`distort` by fixed-point iteration (OpenCV's ``undistortPoints`` scheme), checked.

    After ``iterations`` steps the result is distorted again and compared with the input; a miss
    beyond ``tolerance`` (normalised image units) at any point raises. The iteration converges for
    the mild-to-moderate lenses of real studios; it fails for strong ones towards the image corners
    (``k1 = -0.6, k2 = 0.35`` beyond a distorted radius of about 0.9), where a distorted point may
    even lie outside the range of :func:`distort`.

    It raises rather than returning a flag: a ray from a non-converged inversion can be wrong by
    hundreds of pixels and nothing downstream can use it, and a flag would let a caller that forgets
    to read it render or fit from those rays silently.

    Fisheye cameras (``fisheye`` ``(*)``) are inverted by :func:`undistort_fisheye` and checked alike.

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
    if fisheye is not None and bool(fisheye.any()):
        xy = torch.where(fisheye[..., None, None], undistort_fisheye(xy_distorted, dist, iterations), xy)
    _check_undistorted(xy, xy_distorted, dist, iterations, tolerance, fisheye)
    return xy


def undistort_fisheye(xy_distorted: torch.Tensor, dist: torch.Tensor, iterations: int = 40) -> torch.Tensor:
    """Invert :func:`distort_fisheye` (unchecked: :func:`undistort` checks): Newton's method on
    ``theta (1 + k1 theta^2 + ...) = theta_d`` from ``theta = theta_d``, then ``r = tan(theta)``. A radius the lens
    cannot reach, or an angle of 90 degrees or more (no point in front of the camera), gives NaN."""
    k1, k2, k3, k4 = (d[..., None] for d in dist[..., :4].unbind(-1))
    theta_d = xy_distorted.norm(dim=-1)
    theta = theta_d.clone()
    for _ in range(iterations):
        t2 = theta * theta
        f = theta * _fisheye_gain(theta, dist) - theta_d
        df = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
        theta = theta - f / torch.where(df.abs() > 1e-12, df, torch.full_like(df, 1e-12))
    theta = torch.where((theta >= 0) & (theta < torch.pi / 2), theta, torch.full_like(theta, float("nan")))
    small = theta_d < 1e-8
    scale = torch.where(small, 1 + theta_d * theta_d / 3, torch.tan(theta) / torch.where(small, 1.0, theta_d))
    return xy_distorted * scale[..., None]


def _check_undistorted(xy: torch.Tensor, xy_distorted: torch.Tensor, dist: torch.Tensor, iterations: int,
                       tolerance: float, fisheye: torch.Tensor | None = None) -> None:
    residual = (distort(xy, dist, fisheye) - xy_distorted).norm(dim=-1)  # (*, N)
    failed = ~(residual <= tolerance)  # NaN (a diverged iteration) fails too
    if not bool(failed.any()):
        return
    worst = int(torch.where(failed, residual.nan_to_num(float("inf")), -1.0).argmax())
    lens = dist[..., None, :].expand(*residual.shape, 5).reshape(-1, 5)[worst].tolist()
    point = xy_distorted.reshape(-1, 2)[worst].tolist()
    miss = float(residual.reshape(-1)[worst])
    is_fisheye = fisheye is not None and bool(fisheye[..., None].expand(residual.shape).reshape(-1)[worst])
    names = ("k1", "k2", "k3", "k4") if is_fisheye else ("k1", "k2", "p1", "p2", "k3")
    coefficients = ", ".join(f"{k}={v:.6g}" for k, v in zip(names, lens))
    why = ("a fisheye camera here sees only points less than 90 degrees off its axis" if is_fisheye
           else "the lens is too strong for its field of view")
    missed = f"is missed by {miss:.3g}" if math.isfinite(miss) else "has no inverse"
    raise UndistortError(
        f"{'fisheye ' if is_fisheye else ''}lens distortion ({coefficients}) could not be inverted: after "
        f"{iterations} iterations the distorted point ({point[0]:.6g}, {point[1]:.6g}) {missed} "
        f"(normalised image units, tolerance {tolerance:g}; {int(failed.sum())} of {failed.numel()} points fail); "
        f"{why}", miss, lens)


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
    if rigs.has_distortion:  # zero coefficients (and no fisheye) map every finite point to itself: skip the work
        xy = distort(xy, rigs.dist, rigs.fisheye)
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
            xy = undistort(xy, one.dist, fisheye=one.fisheye)
        except UndistortError as err:
            focal = float(one.K[0, :2, :2].diagonal().max())
            about = f" (about {err.residual * focal:.3g} px)" if math.isfinite(err.residual) else ""
            raise TorchcapError(f"camera {one.names[0]!r}: {err}{about}") from None
    d_cam = torch.cat([xy[0], torch.ones(xy.shape[1], 1, dtype=DTYPE)], -1)
    d_world = d_cam @ one.R[0]  # R^T d for each row
    d_world = d_world / d_world.norm(dim=-1, keepdim=True)
    return rig.centres[camera], d_world.reshape(h, w, 3)
