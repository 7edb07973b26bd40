"""Exact distances from points to the dummy's solids, batched.

Every segment's solid lives in its solid frame (:class:`torchcap.bodies.simple.model.Skeleton`):
local z along the axis from 0 (start) to the segment length, local x forward and
local y left for the trunk. Signed distances are negative inside.

Norms use :func:`safe_norm`, whose gradient is zero (not NaN) at the origin, so
points on an axis or exactly on a surface keep finite gradients.
"""

from __future__ import annotations

import torch

from torchcap.bodies.frames import affine_rows, local_transform, safe_norm, to_local, to_local_rows
from torchcap.bodies.simple.model import SimpleDummy, Skeleton


def _extrude(section_sdf: torch.Tensor, height: torch.Tensor, length: torch.Tensor) -> torch.Tensor:
    """Exact SDF of a 2D section (signed distance ``section_sdf``) extruded over z in [0, length]."""
    wz = (height - 0.5 * length).abs() - 0.5 * length
    w = torch.stack([section_sdf, wz], -1)
    return torch.clamp(w.amax(-1), max=0.0) + safe_norm(torch.clamp(w, min=0.0))


def cylinder_sdf(local: torch.Tensor, radius: torch.Tensor, length: torch.Tensor) -> torch.Tensor:
    """Signed distance to a capped cylinder about local z from 0 to ``length``.

    Args:
        local: ``(*, 3)`` local points; ``radius`` and ``length`` broadcast against ``(*)``.

    Returns:
        ``(*)`` signed distances (negative inside).
    """
    return _extrude(safe_norm(local[..., :2]) - radius, local[..., 2], length)


def rounded_rectangle_sdf(xy: torch.Tensor, half_x, half_y, corner) -> torch.Tensor:
    """Exact signed distance ``(*)`` to a rectangle with rounded corners, ``xy`` of shape ``(*, 2)`` (the
    dimensions floats, or 0-d tensors whose gradients it keeps)."""
    if isinstance(half_x, torch.Tensor):
        inner = torch.stack([half_x - corner, half_y - corner]).to(xy.dtype)
    else:
        inner = torch.tensor([half_x - corner, half_y - corner], dtype=xy.dtype, device=xy.device)
    q = xy.abs() - inner
    return safe_norm(torch.clamp(q, min=0.0)) + torch.clamp(q.amax(-1), max=0.0) - corner


def trunk_sdf(local: torch.Tensor, body: SimpleDummy) -> torch.Tensor:
    """Signed distance ``(*)`` to the trunk prism, ``local`` of shape ``(*, 3)`` in the breast's frame."""
    half_depth, half_width, corner = body.trunk
    section = rounded_rectangle_sdf(local[..., :2], half_depth, half_width, corner)
    return _extrude(section, local[..., 2], body.lengths[0].to(local.dtype))


def solid_sdf(body: SimpleDummy, local: torch.Tensor, solid: torch.Tensor) -> torch.Tensor:
    """Signed distance to one given solid per row, in that solid's local frame.

    Args:
        local: ``(P, M, 3)`` points in the frame of solid ``solid[p]``.
        solid: ``(P,)`` segment indices.

    Returns:
        ``(P, M)``.
    """
    dtype = local.dtype
    radius = body.radii.to(dtype)[solid][:, None]
    length = body.lengths.to(dtype)[solid][:, None]
    out = cylinder_sdf(local, radius, length)
    is_trunk = solid == 0
    if bool(is_trunk.any()):
        out[is_trunk] = trunk_sdf(local[is_trunk], body)
    return out


def assigned_sdf_local(body: SimpleDummy, local: torch.Tensor, j: torch.Tensor) -> torch.Tensor:
    """Signed distance ``(*)`` of points ``(*, 3)`` given in the frame of their own segment ``j`` ``(*)``:
    :func:`trunk_sdf` where ``j`` is 0, :func:`cylinder_sdf` elsewhere (the obvious version, autograd through it)."""
    dtype = local.dtype
    limb = cylinder_sdf(local, body.radii.to(dtype)[j], body.lengths.to(dtype)[j])
    trunk = trunk_sdf(local, body)
    return torch.where(j == 0, trunk, limb)


def _ratio(num: torch.Tensor, den: torch.Tensor) -> torch.Tensor:
    """``num / den`` for a component ``num`` of a vector of norm ``den`` (elementwise): 0 where the vector is
    zero, the zero gradient :func:`safe_norm` gives there."""
    return num / den.clamp_min(1e-30)


def assigned_sdf_local_with_gradient(body: SimpleDummy, local: torch.Tensor,
                                     j: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`assigned_sdf_local` ``(*)`` and its gradient ``(*, 3)`` with respect to ``local``, written out.

    The same exact distance, with ``sqrt(a * a + b * b)`` for the norms (equal to :func:`safe_norm`'s up
    to rounding; tested). With ``a`` the section's signed distance (the rounded rectangle's for the trunk,
    ``|(x, y)| - r`` for a cylinder) and ``w = |z - L/2| - L/2``, the distance is
    ``min(max(a, w), 0) + |(a+, w+)|``: outside both slabs (``a, w > 0``) its gradient is
    ``(a grad a + w grad w) / |(a, w)|``; where one of them is positive it is that one's gradient, and
    inside (neither) the larger one's. The section's gradient is the same construction in ``(x, y)``.
    Where autograd through :func:`assigned_sdf_local` has a choice (ties, the origin of a norm) the two may
    differ; elsewhere they agree (tested), and the gradient is finite everywhere.
    """
    dtype = local.dtype
    x, y, z = local.unbind(-1)
    half_depth, half_width, corner = body.trunk
    trunk = j == 0
    length = body.lengths.to(dtype)[j]
    one, zero = torch.ones((), dtype=dtype), torch.zeros((), dtype=dtype)
    # the section: the trunk's rounded rectangle or a disc
    radial = torch.sqrt(x * x + y * y)
    qx, qy = x.abs() - (half_depth - corner), y.abs() - (half_width - corner)
    px, py = qx.clamp(min=0.0), qy.clamp(min=0.0)
    q_norm = torch.sqrt(px * px + py * py)
    rounded = q_norm + torch.maximum(qx, qy).clamp(max=0.0) - corner
    section = torch.where(trunk, rounded, radial - body.radii.to(dtype)[j])
    rounded_out, x_side = q_norm > 0, qx >= qy
    trunk_x = torch.where(rounded_out, _ratio(px, q_norm), torch.where(x_side, one, zero)) * torch.sign(x)
    trunk_y = torch.where(rounded_out, _ratio(py, q_norm), torch.where(x_side, zero, one)) * torch.sign(y)
    section_x = torch.where(trunk, trunk_x, _ratio(x, radial))
    section_y = torch.where(trunk, trunk_y, _ratio(y, radial))
    # extruded over z in [0, L] (as _extrude)
    offset = z - 0.5 * length
    wz = offset.abs() - 0.5 * length
    sa, sw = section.clamp(min=0.0), wz.clamp(min=0.0)
    w_norm = torch.sqrt(sa * sa + sw * sw)
    value = torch.maximum(section, wz).clamp(max=0.0) + w_norm
    out, section_side = w_norm > 0, section >= wz
    by_section = torch.where(out, _ratio(sa, w_norm), torch.where(section_side, one, zero))
    by_z = torch.where(out, _ratio(sw, w_norm), torch.where(section_side, zero, one))
    return value, torch.stack([by_section * section_x, by_section * section_y, by_z * torch.sign(offset)], -1)


class _AssignedSDF(torch.autograd.Function):
    """Signed distances of points to their assigned segments, from the (row, segment) local transforms, with
    the gradient written out (:func:`assigned_sdf_local_with_gradient`) and summed per (row, segment)."""

    @staticmethod
    def forward(ctx, transforms, points, flat, segments, body, local):
        if local is None:  # as to_local_rows with segments
            local = affine_rows(points, transforms.detach().index_select(0, flat))  # (P, 3)
        value, gradient = assigned_sdf_local_with_gradient(body, local, segments)
        ctx.save_for_backward(points, flat, gradient)
        ctx.n_transforms = transforms.shape[0]
        return value

    @staticmethod
    def backward(ctx, grad_value):
        points, flat, gradient = ctx.saved_tensors
        grad_local = grad_value[:, None] * gradient  # (P, 3)
        homog = torch.cat([points, torch.ones_like(points[:, :1])], -1)  # (P, 4)
        outer = (homog[:, :, None] * grad_local[:, None, :]).reshape(-1, 12)  # each point's d value / d transform
        grad = outer.new_zeros(ctx.n_transforms, 12).index_add_(0, flat, outer)
        return grad.reshape(-1, 4, 3), None, None, None, None, None


def assigned_sdf_rows(body: SimpleDummy, points: torch.Tensor, rows: torch.Tensor, skeleton: Skeleton,
                      segments: torch.Tensor, local: torch.Tensor | None = None) -> torch.Tensor:
    """Signed distance ``(P,)`` of flat points ``(P, 3)`` (skeleton rows ``(P,)``) to one segment each
    ``(P,)``: the fit's distance to the assigned segment, differentiable in ``skeleton``.

    :func:`assigned_sdf_rows_reference` (autograd through :func:`to_local_rows` and
    :func:`assigned_sdf_local`) up to rounding, with the backward written out: a few elementwise products
    and one ``index_add`` per call instead of autograd through some forty operations on ``P`` points.

    Args:
        local: optional ``(P, 3)`` the points in their segments' frames, if already at hand (without
            gradient; e.g. gathered from :func:`torchcap.bodies.frames.to_local_padded` of every segment, as the
            fit does: equal up to rounding). The gradient is that of the exact linear map either way; ``points``
            get none.
    """
    transforms = local_transform(skeleton)  # (B, 4, J * 3)
    b, _, j3 = transforms.shape
    per_segment = transforms.reshape(b, 4, j3 // 3, 3).permute(0, 2, 1, 3).reshape(-1, 4, 3)  # (B * J, 4, 3)
    return _AssignedSDF.apply(per_segment, points, rows * (j3 // 3) + segments, segments, body, local)


def assigned_sdf_rows_reference(body: SimpleDummy, points: torch.Tensor, rows: torch.Tensor, skeleton: Skeleton,
                                segments: torch.Tensor) -> torch.Tensor:
    """:func:`assigned_sdf_rows` by autograd through the obvious operations."""
    return assigned_sdf_local(body, to_local_rows(points, rows, skeleton, segments), segments)


def bounding_radii(body: SimpleDummy) -> torch.Tensor:
    """``(J,)`` radius of the sphere about each segment's midpoint that contains its solid."""
    half_depth, half_width, _ = body.trunk
    section = body.radii.clone()
    section[0] = (half_depth**2 + half_width**2) ** 0.5
    return torch.sqrt((0.5 * body.lengths) ** 2 + section**2)


def segment_sdf(body: SimpleDummy, skeleton: Skeleton, points: torch.Tensor) -> torch.Tensor:
    """Signed distance from each point to each segment's solid.

    Args:
        points: ``(B, N, 3)`` world points; ``skeleton`` from ``body(poses)`` with ``B`` rows.

    Returns:
        ``(B, N, J)``, negative inside the solid.
    """
    local = to_local(points, skeleton)  # (B, N, J, 3)
    dtype = points.dtype
    limbs = cylinder_sdf(local[:, :, 1:], body.radii[1:].to(dtype), body.lengths[1:].to(dtype))
    trunk = trunk_sdf(local[:, :, 0], body)
    return torch.cat([trunk[..., None], limbs], dim=-1)


def surface_distance(body: SimpleDummy, skeleton: Skeleton, points: torch.Tensor) -> torch.Tensor:
    """Unsigned distance ``(B, N, J)`` from each point to each segment's surface (exact)."""
    return segment_sdf(body, skeleton, points).abs()


def axis_distance(skeleton: Skeleton, points: torch.Tensor) -> torch.Tensor:
    """Distance ``(B, N, J)`` from each point to each segment's axis (the line segment start-end)."""
    start = skeleton.starts[:, None]  # (B, 1, J, 3)
    seg = (skeleton.ends - skeleton.starts)[:, None]
    rel = points[:, :, None, :] - start  # (B, N, J, 3)
    t = ((rel * seg).sum(-1) / (seg * seg).sum(-1).clamp_min(1e-18)).clamp(0.0, 1.0)
    return safe_norm(rel - t[..., None] * seg)


def inside_count(body: SimpleDummy, skeleton: Skeleton, points: torch.Tensor) -> torch.Tensor:
    """``(B, N)`` number of solids containing each point (sdf <= 0)."""
    return (segment_sdf(body, skeleton, points) <= 0).sum(-1)


@torch.no_grad()
def nearest_surface(body: SimpleDummy, skeleton: Skeleton, points: torch.Tensor) -> torch.Tensor:
    """Index ``(B, N)`` of the segment whose surface is closest to each point (no gradient).

    The fast path of ``surface_distance(...).argmin(-1)`` (the fit's reassignment at
    every step): the same exact distances, up to rounding, written with ``sqrt(a * a + b * b)``
    and ``maximum`` instead of stacked norms, in place (on a fit's 12000 centres in 14 segments,
    1.0 ms against 1.4 ms with ``hypot``). Tested against :func:`surface_distance`.
    """
    return nearest_surface_local(body, to_local(points, skeleton))


@torch.no_grad()
def nearest_surface_local(body: SimpleDummy, local: torch.Tensor) -> torch.Tensor:
    """:func:`nearest_surface` from local coordinates ``(*, J, 3)``; returns ``(*)``.

    In place where it can (it runs at every step of every fit)."""
    x, y, z = local.unbind(-1)
    dtype = local.dtype
    radii, lengths = body.radii.to(dtype), body.lengths.to(dtype)
    half_depth, half_width, corner = body.trunk
    qx = x[..., 0].abs() - (half_depth - corner)
    qy = y[..., 0].abs() - (half_width - corner)
    trunk = torch.sqrt(qx.clamp(min=0).square() + qy.clamp(min=0).square())
    trunk.add_(torch.maximum(qx, qy).clamp_(max=0)).sub_(corner)
    section = torch.sqrt(x * x + y * y).sub_(radii)  # (*, J): the discs' signed distances ...
    section[..., 0] = trunk  # ... and the trunk's rounded rectangle's
    wz = (z - 0.5 * lengths).abs_().sub_(0.5 * lengths)
    sdf = torch.maximum(section, wz).clamp_(max=0)
    sdf.add_(section.clamp_(min=0).square_().add_(wz.clamp_(min=0).square_()).sqrt_())
    return sdf.abs_().argmin(-1)


def assigned_sdf(body: SimpleDummy, sk: Skeleton, points: torch.Tensor, j: torch.Tensor) -> torch.Tensor:
    """Signed distance ``(B, N)`` of each point to one given segment ``j`` ``(B, N)`` (equal to
    ``segment_sdf(...).gather(-1, j)``, computed for that segment only)."""
    local = to_local(points, sk)  # (B, N, J, 3)
    return assigned_sdf_local(body, local.gather(2, j[..., None, None].expand(*j.shape, 1, 3))[:, :, 0], j)
