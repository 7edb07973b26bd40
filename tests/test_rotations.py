"""Rotation conversions: values, round trips, and gradients where parameterisations break (0, tiny angles, pi)."""

import itertools
import math

import pytest
import torch

from torchcap.rotations import axis_rotation, is_rotation, matrix_to_rodrigues, rodrigues_to_matrix

DTYPE = torch.float64


def rodrigues_reference(rvec: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula on the unit axis, ``I + sin(theta) k + (1 - cos(theta)) k^2`` (the former implementation;
    its derivative at the zero vector is wrong, its values elsewhere are right)."""
    theta = rvec.norm(dim=-1, keepdim=True)
    axis = rvec / torch.where(theta < 1e-12, torch.ones_like(theta), theta)
    kx, ky, kz = axis.unbind(-1)
    zero = torch.zeros_like(kx)
    k = torch.stack([zero, -kz, ky, kz, zero, -kx, -ky, kx, zero], -1).reshape(*rvec.shape[:-1], 3, 3)
    eye = torch.eye(3, dtype=rvec.dtype).expand_as(k)
    return eye + torch.sin(theta)[..., None] * k + (1 - torch.cos(theta))[..., None] * (k @ k)


def _random_vectors(n: int, seed: int, max_angle: float = 3.1) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    r = torch.randn(n, 3, generator=gen, dtype=DTYPE)
    return r / r.norm(dim=-1, keepdim=True) * torch.rand(n, 1, generator=gen, dtype=DTYPE) * max_angle


def test_values_equal_rodrigues_formula():
    r = _random_vectors(2000, 0, max_angle=6.0)
    tiny = _random_vectors(200, 1) * torch.logspace(-9, -2, 200, dtype=DTYPE)[:, None]  # both sides of the series
    for vectors in (r, tiny):
        assert torch.allclose(rodrigues_to_matrix(vectors), rodrigues_reference(vectors), atol=2e-15, rtol=0)
    assert torch.equal(rodrigues_to_matrix(torch.zeros(2, 3, dtype=DTYPE)), torch.eye(3, dtype=DTYPE).expand(2, 3, 3))


@pytest.mark.parametrize("axis,angle", list(itertools.product("xyz", [0.0, 1e-7, 0.4, -2.0, math.pi])))
def test_agrees_with_axis_rotation(axis, angle):
    r = torch.zeros(3, dtype=DTYPE)
    r["xyz".index(axis)] = angle
    assert torch.allclose(rodrigues_to_matrix(r), axis_rotation(axis, torch.tensor(angle, dtype=DTYPE)), atol=1e-15)


def test_round_trip_float64():
    r = _random_vectors(200, 8)
    R = rodrigues_to_matrix(r)
    assert is_rotation(R).all()
    assert torch.allclose(matrix_to_rodrigues(R), r, atol=1e-9)
    assert torch.allclose(matrix_to_rodrigues(torch.eye(3, dtype=DTYPE)), torch.zeros(3, dtype=DTYPE))


def test_derivative_at_zero_is_the_skew_matrix():
    """d R / d r_k at r = 0 is ``[e_k]_x``: d R[0, 1] / d r_z = -1 (a zero-gradient pole would stall a fit)."""
    jac = torch.autograd.functional.jacobian(rodrigues_to_matrix, torch.zeros(3, dtype=DTYPE))  # (3, 3, 3)
    assert float(jac[0, 1, 2]) == -1.0
    skew = torch.zeros(3, 3, 3, dtype=DTYPE)
    for k, (i, j) in enumerate([(2, 1), (0, 2), (1, 0)]):  # [e_k]_x has +1 at (i, j) and -1 at (j, i)
        skew[i, j, k], skew[j, i, k] = 1.0, -1.0
    assert torch.equal(jac, skew)


POINTS = [[0.0, 0.0, 0.0], [1e-12, 0.0, 0.0], [0.0, -1e-12, 0.0], [3e-13, 4e-13, -1.2e-12], [math.pi, 0.0, 0.0],
          [0.0, 0.0, -math.pi], [math.pi / math.sqrt(3)] * 3, [1e-3, 0.0, 0.0]]


@pytest.mark.parametrize("point", POINTS + _random_vectors(6, 4, max_angle=6.0).tolist())
def test_gradient_matches_finite_differences(point):
    r = torch.tensor(point, dtype=DTYPE, requires_grad=True)
    assert torch.autograd.gradcheck(rodrigues_to_matrix, (r,), eps=1e-6, atol=1e-8, rtol=1e-6)


def test_gradients_finite_after_backward_on_a_batch():
    r = torch.cat([torch.zeros(1, 3, dtype=DTYPE), _random_vectors(50, 5)]).requires_grad_()
    (rodrigues_to_matrix(r) * torch.randn(51, 3, 3, dtype=DTYPE)).sum().backward()
    assert bool(torch.isfinite(r.grad).all()) and float(r.grad[0].abs().sum()) > 0
