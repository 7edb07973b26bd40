"""Levenberg-Marquardt fits (``FitConfig.optimiser = "lm"``): Gauss-Newton steps on the objective's residuals,
damped per row.

Both objectives that measure to the surface are sums of squared (Huber-weighted) per-point residuals, each of
which moves with one segment: a hull centre's distance to its assigned segment, a surface sample's distance
outside a silhouette. So a residual ``r`` needs only its derivative ``a`` ``(6,)`` with respect to a small
rigid motion (a *twist*: rotation ``omega`` about the world origin, then shift ``v``) of its segment, and the
segments' twists per posture parameter (:meth:`~torchcap.bodies.base.Body.segment_twists`, ``(B, J, 6, P)``).
The Gauss-Newton system of a row is then ``H = sum_j Xi_j^T (sum_i w_i a_i a_i^T) Xi_j`` and
``g = sum_j Xi_j^T sum_i w_i r_i a_i``: one ``6 x 6`` sum per (row, segment) and a ``P x P`` solve per row
(:class:`Normal`, built by :meth:`torchcap.fitting.objectives.FrameLoss.normal`). Huber kernels enter as
iteratively reweighted least squares (weight ``tau / r`` beyond ``tau``), so ``2 g`` is the loss's gradient.

A step solves ``(H + lambda diag(H)) delta = -g`` per row; a row keeps the step if its objective falls
(``lambda`` / 3) and refuses it otherwise (``lambda`` x 4). Parameters on a joint limit whose descent points
outwards are held. A row stops when its objective has not fallen by ``rel_tol`` for ``lm_patience`` consecutive
iterations, or at the cap. The assignment of centres to segments is redone at every linearisation, as the
Adam fits redo it at every step. Residuals and twists are measured in float32 as the fit's other terms are;
the ``P x P`` systems are solved in float64.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

#: damping at a fit's start, and its bounds: a row whose damping passes the upper one has stopped moving. Started at
#: 1e-3 (nearly Gauss-Newton), the first step from the previous frame jumped to a nearby worse minimum on early walk
#: frames (8.4 against 4.6 mm at frame 1, P1+top, 50 mm); 0.1 and 1 both avoid it (docs/accuracy.md#optimiser)
LAMBDA_START, LAMBDA_MIN, LAMBDA_MAX = 0.1, 1e-9, 1e8


@dataclass
class Normal:
    """One row batch's Gauss-Newton system at a posture, summed per segment.

    Attributes:
        loss: ``(B,)`` the objective at the posture (the value :meth:`FrameLoss.__call__` gives).
        hessian: ``(B, J, 6, 6)`` per segment ``sum_i w_i a_i a_i^T`` over its residuals.
        gradient: ``(B, J, 6)`` per segment ``sum_i w_i r_i a_i`` (half the loss's gradient in its twist).
    """

    loss: torch.Tensor
    hessian: torch.Tensor
    gradient: torch.Tensor

    def __add__(self, other: Normal) -> Normal:
        return Normal(self.loss + other.loss, self.hessian + other.hessian, self.gradient + other.gradient)


def point_twists(points: torch.Tensor, gradient: torch.Tensor) -> torch.Tensor:
    """``(*, 6)`` the derivative of a residual of a point ``(*, 3)`` moving with its segment, whose gradient with
    respect to the point is ``gradient`` ``(*, 3)``: a twist ``(omega, v)`` moves the point by
    ``omega x p + v``, so the derivative is ``(p x gradient, gradient)``."""
    return torch.cat([torch.linalg.cross(points, gradient, dim=-1), gradient], -1)


def segment_sums(flat: torch.Tensor, size: int, weight: torch.Tensor, residual: torch.Tensor,
                 twist: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-segment sums of flat residuals ``(N,)`` with twist derivatives ``(N, 6)`` and weights ``(N,)``, each
    belonging to the flat (row, segment) ``flat`` ``(N,)`` of ``size``: ``(size, 6, 6)`` and ``(size, 6)``."""
    wa = weight[:, None] * twist
    hessian = twist.new_zeros(size, 36).index_add_(0, flat, (wa[:, :, None] * twist[:, None, :]).reshape(-1, 36))
    gradient = twist.new_zeros(size, 6).index_add_(0, flat, wa * residual[:, None])
    return hessian.reshape(size, 6, 6), gradient


def huber_weight(residual: torch.Tensor, tau: float) -> torch.Tensor:
    """The reweighting of :func:`~torchcap.bodies.base.huber_square` ``(*)``: 1 up to ``tau``, ``tau / r``
    beyond (so that ``2 w r`` is its slope)."""
    if tau == 0:
        return torch.ones_like(residual)
    return torch.where(residual > tau, tau / residual.clamp_min(tau), torch.ones_like(residual))


def assemble(twists: torch.Tensor, normal: Normal) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-row systems ``(B, P, P)`` and ``(B, P)`` from the segments' twists ``(B, J, 6, P)`` and per-segment
    sums (:class:`Normal`)."""
    hessian = torch.einsum("bjkp,bjkl,bjlq->bpq", twists, normal.hessian, twists)
    gradient = torch.einsum("bjkp,bjk->bp", twists, normal.gradient)
    return hessian, gradient


def damped_step(hessian: torch.Tensor, gradient: torch.Tensor, damping: torch.Tensor,
                held: torch.Tensor) -> torch.Tensor:
    """``(B, P)`` the step ``-(H + lambda diag(H))^-1 g`` of each row (``damping`` ``(B,)``), in float64, with the
    parameters ``held`` ``(B, P)`` (booleans) kept where they are."""
    h, g = hessian.double(), gradient.double()
    diag = torch.diagonal(h, dim1=1, dim2=2)
    # a parameter no residual moves (diag 0) gets a tiny curvature: no step rather than a singular system
    floor = 1e-9 * diag.amax(1, keepdim=True).clamp_min(1e-30)
    scale = (diag + floor) * damping.double()[:, None]
    free = (~held).double()
    h = h * free[:, :, None] * free[:, None, :] + torch.diag_embed(scale + floor + held.double())
    return -(torch.linalg.solve(h, (g * free)[..., None])[..., 0] * free).to(gradient.dtype)


def held_at_limits(poses: torch.Tensor, gradient: torch.Tensor, lower: torch.Tensor,
                   upper: torch.Tensor) -> torch.Tensor:
    """``(B, P)`` the parameters on a limit whose descent direction ``-gradient`` points out of the box."""
    return ((poses <= lower) & (gradient > 0)) | ((poses >= upper) & (gradient < 0))


def lm_stage(body, objective, start: torch.Tensor, active: torch.Tensor, cap: int, config,
             pull=None) -> tuple[torch.Tensor, torch.Tensor]:
    """One Levenberg-Marquardt stage with per-row stopping (module docstring), as
    :func:`torchcap.fitting.optimiser._adam`: each row's best posture ``(B, P)`` and its iterations ``(B,)``.

    ``pull``: the temporal prior's end points ``(B, J, 3)`` and weights ``(B,)``, whose squared distances join
    the residuals (:func:`torchcap.fitting.optimiser.temporal_cost`).
    """
    dt = config.dtype
    lower, upper = body.lower_limits.to(dt), body.upper_limits.to(dt)
    rows = start.shape[0]
    poses = start.clone()
    active = active.clone()
    damping = torch.full((rows,), LAMBDA_START, dtype=dt)
    stall = torch.zeros(rows, dtype=torch.long)
    steps = torch.zeros(rows, dtype=torch.long)
    with torch.no_grad():
        best, hessian, gradient = _system(body, objective, poses, pull)
        for _ in range(cap):
            if not bool(active.any()):
                break
            held = held_at_limits(poses, gradient, lower, upper)
            step = damped_step(hessian, gradient, damping, held)
            trial = torch.where(active[:, None], torch.maximum(torch.minimum(poses + step, upper), lower), poses)
            loss, trial_hessian, trial_gradient = _system(body, objective, trial, pull)
            steps += active
            accept = active & (loss < best)
            significant = accept & (loss < best * (1 - config.rel_tol))
            stall = torch.where(significant, torch.zeros_like(stall), stall + active.long())
            poses = torch.where(accept[:, None], trial, poses)
            hessian = torch.where(accept[:, None, None], trial_hessian, hessian)
            gradient = torch.where(accept[:, None], trial_gradient, gradient)
            best = torch.where(accept, loss, best)
            damping = torch.where(accept, (damping / 3).clamp_min(LAMBDA_MIN), damping * 4)
            active &= (stall < config.lm_patience) & (damping < LAMBDA_MAX)
    return poses, steps


def _system(body, objective, poses: torch.Tensor, pull=None):
    """The objective (plus the temporal prior) and its per-row Gauss-Newton system at ``poses``."""
    normal = objective.normal(poses)
    if pull is not None:
        normal = normal + temporal_normal(body, poses, pull[0], pull[1])
    hessian, gradient = assemble(body.segment_twists(poses), normal)
    return normal.loss, hessian, gradient


def temporal_normal(body, poses: torch.Tensor, prior_ends: torch.Tensor, weight: torch.Tensor) -> Normal:
    """:func:`torchcap.fitting.optimiser.temporal_cost` as a :class:`Normal`: each segment end's three coordinate
    residuals from ``prior_ends`` ``(B, J, 3)``, weighted ``weight / J`` per row ``(B,)``."""
    ends = body(poses).ends  # (B, J, 3)
    b, j = ends.shape[:2]
    residual = ends - prior_ends  # (B, J, 3)
    axes = torch.eye(3, dtype=ends.dtype).expand(b, j, 3, 3)  # each coordinate's gradient
    twist = point_twists(ends[:, :, None].expand(b, j, 3, 3), axes)  # (B, J, 3, 6)
    w = (weight / j)[:, None, None]
    hessian = torch.einsum("bjc,bjck,bjcl->bjkl", w.expand(b, j, 3), twist, twist)
    gradient = torch.einsum("bjc,bjck->bjk", w * residual, twist)
    return Normal((w[..., 0] * residual.pow(2).sum(-1)).sum(1), hessian, gradient)
