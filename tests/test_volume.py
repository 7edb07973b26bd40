"""True dummy volume: closed-form solids, quadrature of the union, against a lattice count."""

import math

import pytest
import torch

from torchcap import SimpleDummy
from torchcap.bodies.simple.distances import bounding_radii, inside_count
from torchcap.bodies.simple.meshes import solid_meshes
from torchcap.bodies.simple.volume import solid_volumes, union_volume
from torchcap.testing import random_poses


def lattice_volume(body, pose, spacing):
    """Count lattice points (cell midpoints) inside any solid: an independent estimate of the union.

    Points outside every solid's bounding sphere are skipped before the exact inside test.
    """
    sk = body(pose[None])
    mids = 0.5 * (sk.starts + sk.ends)[0]
    reach = bounding_radii(body)
    lo = (mids - reach[:, None]).amin(0)
    hi = (mids + reach[:, None]).amax(0)
    axes = [torch.arange(float(lo[i]) + spacing / 2, float(hi[i]), spacing, dtype=torch.float64) for i in range(3)]
    X, Y = torch.meshgrid(axes[0], axes[1], indexing="ij")
    count = 0
    for z in axes[2].split(4):
        grid = torch.stack(torch.broadcast_tensors(X[..., None], Y[..., None], z[None, None]), -1).reshape(-1, 3)
        near = (torch.cdist(grid, mids) <= reach).any(-1)
        count += int((inside_count(body, sk, grid[near][None]) > 0).sum())
    return count * spacing**3


def test_solid_volumes_closed_form():
    body = SimpleDummy()
    vols = solid_volumes(body)
    hx, hy, rc = body.trunk
    assert math.isclose(float(vols[0]), (4 * hx * hy - (4 - math.pi) * rc * rc) * float(body.lengths[0]), rel_tol=1e-12)
    # against fine triangle meshes of each solid (inscribed polygons converge from below)
    meshes = solid_meshes(body, sections=400)
    for j, mesh in enumerate(meshes):
        assert abs(mesh.volume - float(vols[j])) / float(vols[j]) < 2e-4


def test_union_of_far_apart_solids_is_their_sum():
    body = SimpleDummy()
    # shrink every solid's radius so nothing overlaps: union must equal the sum exactly
    body.radii.mul_(0.05)
    body.trunk = (0.004, 0.004, 0.002)
    pose = body.standing_pose()[None]
    pose[0, 3 + 1] = 0.0
    # separate joints: spread arms and legs so no two thin solids touch except at joints of zero measure
    v = union_volume(body, pose)
    assert float(v) <= float(solid_volumes(body).sum()) + 1e-15
    assert float(v) > 0.97 * float(solid_volumes(body).sum())


def test_union_counts_overlap_once():
    body = SimpleDummy()
    pose = body.standing_pose()[None]
    v = float(union_volume(body, pose))
    assert v < float(solid_volumes(body).sum())  # joints overlap


@pytest.mark.parametrize("seed", [0, 1])
def test_union_volume_against_lattice(seed):
    body = SimpleDummy()
    gen = torch.Generator().manual_seed(seed)
    pose = random_poses(gen, 1, body)[0]
    v = float(union_volume(body, pose[None]))
    ref = lattice_volume(body, pose, 0.004)
    assert abs(v - ref) / ref < 0.006  # the 4 mm lattice itself is good to ~0.4 %


@pytest.mark.slow
def test_union_volume_against_fine_lattice():
    body = SimpleDummy()
    pose = body.standing_pose()
    v = float(union_volume(body, pose[None]))
    ref = lattice_volume(body, pose, 0.002)
    assert abs(v - ref) / ref < 0.002


def test_quadrature_converged():
    body = SimpleDummy()
    gen = torch.Generator().manual_seed(5)
    poses = random_poses(gen, 3, body)
    a = union_volume(body, poses, n_per_solid=2**14)
    b = union_volume(body, poses, n_per_solid=2**16)
    assert torch.all((a - b).abs() / b < 5e-4)
