"""The paper's error measures (section 4.2), exactly as defined.

Segment reconstruction error: the mean distance between corresponding points
of the true axis ``S1 + (E1 - S1) t`` and the recovered axis ``S2 + (E2 - S2) t``,

    d_i = integral_0^1 || a + b t || dt,   a = S1 - S2,  b = (E1 - S1) - (E2 - S2),

computed in closed form: with ``A = |b|^2`` and ``k`` the distance of the
line ``a + b t`` from the origin divided by ``|b|``, the integrand is
``|b| sqrt((t - t0)^2 + k^2)``, whose primitive is
``(s sqrt(s^2 + k^2) + k^2 asinh(s / k)) / 2``.

Posture error of a frame: ``sum_i L_i d_i / sum_i L_i`` over the segments, in mm.
"""

from __future__ import annotations

import torch

from torchcap.bodies.base import Body


def _primitive(s: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    """``F(s) = (s sqrt(s^2 + k^2) + k^2 asinh(s / k)) / 2``; ``F(s) = s |s| / 2`` at ``k = 0``."""
    root = torch.sqrt(s * s + k * k)
    safe_k = torch.where(k > 0, k, torch.ones_like(k))
    log_term = torch.where(k > 0, k * k * torch.asinh(s / safe_k), torch.zeros_like(k))
    return 0.5 * (s * root + log_term)


def mean_axis_distance(s1: torch.Tensor, e1: torch.Tensor, s2: torch.Tensor, e2: torch.Tensor) -> torch.Tensor:
    """``integral_0^1 ||(s1 + (e1 - s1) t) - (s2 + (e2 - s2) t)|| dt`` for ``(*, 3)`` end points; returns ``(*)``."""
    a = (s1 - s2).to(torch.float64)
    b = ((e1 - s1) - (e2 - s2)).to(torch.float64)
    A = (b * b).sum(-1)
    moving = A > 1e-30 * (1 + (a * a).sum(-1))
    safe_A = torch.where(moving, A, torch.ones_like(A))
    t0 = -(a * b).sum(-1) / safe_A
    perp = a + t0[..., None] * b  # the point of the line nearest the origin
    k = torch.sqrt((perp * perp).sum(-1) / safe_A)
    integral = torch.sqrt(safe_A) * (_primitive(1 - t0, k) - _primitive(-t0, k))
    return torch.where(moving, integral, a.norm(dim=-1))


def part_errors(body: Body, true_poses: torch.Tensor, fitted_poses: torch.Tensor,
                fitted_body: Body | None = None) -> torch.Tensor:
    """Per-segment reconstruction errors ``(T, J)`` in mm for postures ``(T, P)`` of any body; the fitted postures
    posed on ``fitted_body`` (the shape the fit used; None: ``body``, the subject's)."""
    a = body(true_poses.to(torch.float64))
    b = (fitted_body or body)(fitted_poses.to(torch.float64))
    return 1000.0 * mean_axis_distance(a.starts, a.ends, b.starts, b.ends)


def posture_error(body: Body, true_poses: torch.Tensor, fitted_poses: torch.Tensor,
                  fitted_body: Body | None = None) -> torch.Tensor:
    """The paper's posture error ``(T,)`` in mm: segment errors weighted by the subject's segment lengths."""
    lengths = body.lengths.to(torch.float64)
    return (part_errors(body, true_poses, fitted_poses, fitted_body) * lengths).sum(-1) / lengths.sum()


def summary(errors: torch.Tensor) -> dict[str, float]:
    """The paper's Table 1 statistics of per-frame errors: mean, standard deviation, variance, minimum, maximum.

    The standard deviation is the population one (divide by n), variance its square.
    """
    e = errors.to(torch.float64)
    std = e.std(unbiased=False) if len(e) > 1 else torch.tensor(0.0, dtype=torch.float64)
    return {"mean": float(e.mean()), "std": float(std), "variance": float(std**2), "min": float(e.min()),
            "max": float(e.max())}
