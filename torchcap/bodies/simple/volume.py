"""True volume of the posed dummy: the union of its 14 solids, overlaps counted once.

Method (exact up to quadrature error). For the union U of solids V_1..V_J,

    vol(U) = sum_j  integral over V_j of 1 / n(x) dx,

where n(x) >= 1 is the number of solids containing x. Each term is estimated
as vol(V_j) (closed form) times the mean of 1 / n over a scrambled-free Sobol
point set laid uniformly inside V_j in its own local frame. Where solids do
not overlap, 1 / n = 1 exactly, so only the overlaps near the joints carry
quadrature error; with 2^14 points per solid that error is far below 0.1 % of
the body (the tests compare with a dense 3 mm lattice count and with cases
whose union is known in closed form).
"""

from __future__ import annotations

import math

import torch

from torchcap.bodies.simple.distances import bounding_radii, rounded_rectangle_sdf, solid_sdf
from torchcap.bodies.simple.model import SimpleDummy


def solid_volumes(body: SimpleDummy) -> torch.Tensor:
    """``(J,)`` closed-form volume of each solid, m^3 (they do not depend on posture)."""
    half_depth, half_width, corner = body.trunk
    trunk_area = 4 * half_depth * half_width - (4 - math.pi) * corner**2
    vols = math.pi * body.radii**2 * body.lengths
    vols[0] = trunk_area * body.lengths[0]
    return vols


def _sobol(n: int, dim: int) -> torch.Tensor:
    # Deterministic, low-discrepancy; skip the first point (the origin) so radii stay > 0.
    engine = torch.quasirandom.SobolEngine(dim, scramble=False)
    return engine.draw(n + 1, dtype=torch.float64)[1:]


def solid_samples(body: SimpleDummy, n_per_solid: int = 2**14) -> torch.Tensor:
    """Points uniform inside each solid, in its local frame.

    Returns:
        ``(J, M, 3)`` local points, ``M = n_per_solid`` (the trunk's are drawn in its
        bounding box and rejected outside, then the first ``M`` kept).
    """
    u = _sobol(n_per_solid, 3)
    r = torch.sqrt(u[:, 0])[None, :] * body.radii[1:, None]  # (J-1, M): uniform in the disc
    phi = 2 * math.pi * u[:, 1][None, :].expand_as(r)
    h = u[:, 2][None, :] * body.lengths[1:, None]
    limbs = torch.stack([r * torch.cos(phi), r * torch.sin(phi), h], -1)
    half_depth, half_width, corner = body.trunk
    box = _sobol(2 * n_per_solid, 3)
    xy = (box[:, :2] * 2 - 1) * torch.tensor([half_depth, half_width], dtype=torch.float64)
    keep = rounded_rectangle_sdf(xy, half_depth, half_width, corner) <= 0
    trunk = torch.cat([xy, box[:, 2:] * body.lengths[0]], -1)[keep][:n_per_solid]
    if trunk.shape[0] < n_per_solid:  # the rounded rectangle fills > 85 % of its box
        raise RuntimeError("not enough trunk samples")
    return torch.cat([trunk[None], limbs], 0)


def union_volume(body: SimpleDummy, poses: torch.Tensor, n_per_solid: int = 2**14) -> torch.Tensor:
    """True volume of the posed dummy.

    Only solid pairs whose bounding spheres meet can overlap, so ``1 / n`` is
    evaluated on those pairs alone; elsewhere it is exactly 1.

    Args:
        poses: ``(B, 32)`` postures.
        n_per_solid: quadrature points per solid.

    Returns:
        ``(B,)`` volumes in m^3 (float64).
    """
    poses = poses.to(torch.float64)
    local = solid_samples(body, n_per_solid)  # (J, M, 3)
    vols = solid_volumes(body)
    sk = body(poses)
    mid = 0.5 * (sk.starts + sk.ends)  # (B, J, 3)
    reach = bounding_radii(body)
    gap = torch.cdist(mid, mid) - (reach[:, None] + reach[None, :])  # (B, J, J)
    eye = torch.eye(len(vols), dtype=torch.bool)
    b_idx, j_idx, k_idx = torch.nonzero((gap <= 0) & ~eye, as_tuple=True)  # (P,) each
    counts = torch.ones(poses.shape[0], len(vols), local.shape[1], dtype=torch.float64)
    for part in torch.arange(len(b_idx)).split(64):
        b, j, k = b_idx[part], j_idx[part], k_idx[part]
        world = torch.einsum("pck,pmk->pmc", sk.frames[b, j], local[j]) + sk.starts[b, j][:, None]
        in_k = torch.einsum("pkc,pmk->pmc", sk.frames[b, k], world - sk.starts[b, k][:, None])
        inside = (solid_sdf(body, in_k, k) <= 0).to(torch.float64)  # (P', M)
        counts.index_put_((b[:, None], j[:, None], torch.arange(local.shape[1])[None]), inside, accumulate=True)
    return ((1.0 / counts).mean(-1) * vols).sum(-1)
