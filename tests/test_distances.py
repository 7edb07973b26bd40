"""Exact distances against an independent construction: the minimum over each solid's surface pieces."""

import itertools
import math

import pytest
import torch

from torchcap import SimpleDummy
from torchcap.bodies.frames import to_local, to_local_padded, to_local_rows
from torchcap.bodies.simple.distances import axis_distance, nearest_surface, segment_sdf, surface_distance
from torchcap.testing import random_poses


def _dist_to_disc_region(r, radius):
    return max(r - radius, 0.0)


def _rr_outline_distance(x, y, hx, hy, rc):
    """2D distance from (x, y) to the outline of a rounded rectangle: 4 edges and 4 arcs, one by one."""
    best = math.inf
    edges = [((-(hx - rc), hy), (hx - rc, hy)), ((-(hx - rc), -hy), (hx - rc, -hy)),
             ((hx, -(hy - rc)), (hx, hy - rc)), ((-hx, -(hy - rc)), (-hx, hy - rc))]
    for (ax, ay), (bx, by) in edges:
        dx, dy = bx - ax, by - ay
        t = max(0.0, min(1.0, ((x - ax) * dx + (y - ay) * dy) / (dx * dx + dy * dy)))
        best = min(best, math.hypot(x - ax - t * dx, y - ay - t * dy))
    for sx, sy in itertools.product((-1, 1), (-1, 1)):
        cx, cy = sx * (hx - rc), sy * (hy - rc)
        ang = math.atan2(y - cy, x - cx)
        # the arc of this corner spans the quadrant facing (sx, sy)
        lo = {(1, 1): 0.0, (-1, 1): math.pi / 2, (-1, -1): -math.pi, (1, -1): -math.pi / 2}[(sx, sy)]
        if lo <= ang <= lo + math.pi / 2 or (sx, sy) == (-1, -1) and ang >= math.pi:
            best = min(best, abs(math.hypot(x - cx, y - cy) - rc))
        else:
            for a in (lo, lo + math.pi / 2):
                best = min(best, math.hypot(x - cx - rc * math.cos(a), y - cy - rc * math.sin(a)))
    return best


def _rr_inside(x, y, hx, hy, rc):
    qx, qy = abs(x) - (hx - rc), abs(y) - (hy - rc)
    if qx <= 0 or qy <= 0:
        return abs(x) <= hx and abs(y) <= hy
    return qx * qx + qy * qy <= rc * rc


def reference_surface_distance(local, j, body):
    """Distance from a local point to solid j's surface: min over side, bottom cap and top cap."""
    x, y, z = local
    length = float(body.lengths[j])
    excess = max(-z, z - length, 0.0)
    if j == 0:
        hx, hy, rc = body.trunk
        side_2d = _rr_outline_distance(x, y, hx, hy, rc)
        region_2d = 0.0 if _rr_inside(x, y, hx, hy, rc) else side_2d
    else:
        radius = float(body.radii[j])
        r = math.hypot(x, y)
        side_2d = abs(r - radius)
        region_2d = _dist_to_disc_region(r, radius)
    side = math.hypot(side_2d, excess)
    caps = min(math.hypot(region_2d, z), math.hypot(region_2d, z - length))
    return min(side, caps)


def test_surface_distance_matches_reference():
    body = SimpleDummy()
    gen = torch.Generator().manual_seed(3)
    poses = random_poses(gen, 3, body)
    sk = body(poses)
    # points around every segment: near the surface, inside, far, near rims and corners
    mids = 0.5 * (sk.starts + sk.ends)
    pts = (mids[:, torch.randint(0, 14, (400,), generator=gen)]
           + 0.25 * torch.randn(3, 400, 3, generator=gen, dtype=torch.float64))
    fast = surface_distance(body, sk, pts)
    local = to_local(pts, sk)
    for b in range(3):
        for n in range(0, 400, 7):
            for j in range(14):
                ref = reference_surface_distance(local[b, n, j].tolist(), j, body)
                assert abs(float(fast[b, n, j]) - ref) < 1e-9, (b, n, j)


def test_sign_inside_outside():
    body = SimpleDummy()
    sk = body(body.standing_pose()[None])
    mid = 0.5 * (sk.starts + sk.ends)
    sdf = segment_sdf(body, sk, mid)
    assert torch.all(sdf[0].diagonal() < 0)


def test_axis_distance_reference():
    body = SimpleDummy()
    gen = torch.Generator().manual_seed(4)
    sk = body(random_poses(gen, 2, body))
    pts = (torch.randn(2, 50, 3, generator=gen, dtype=torch.float64) * 0.5
           + torch.tensor([0, 0, 1.0], dtype=torch.float64))
    fast = axis_distance(sk, pts)
    # brute force: densely sampled axis
    t = torch.linspace(0, 1, 20001, dtype=torch.float64)
    line = sk.starts[:, :, None] + t[None, None, :, None] * (sk.ends - sk.starts)[:, :, None]  # (B, J, S, 3)
    brute = (pts[:, :, None, None] - line[:, None]).norm(dim=-1).amin(-1)
    assert torch.allclose(fast, brute, atol=2e-5)


@pytest.mark.parametrize("where", ["axis", "surface", "rim", "trunk-corner"])
def test_gradients_finite_on_degenerate_points(where):
    body = SimpleDummy()
    poses = body.standing_pose()[None].clone().requires_grad_(True)
    sk = body(poses.detach())
    j = 4  # right upper arm
    start, axis, frame = sk.starts[0, j], sk.frames[0, j, :, 2], sk.frames[0, j]
    r, length = float(body.radii[j]), float(body.lengths[j])
    if where == "axis":
        p = start + 0.5 * length * axis
    elif where == "surface":
        p = start + 0.5 * length * axis + r * frame[:, 0]
    elif where == "rim":
        p = start + r * frame[:, 0]
    else:
        hx, hy, _ = body.trunk
        p = sk.starts[0, 0] + hx * sk.frames[0, 0, :, 0] + hy * sk.frames[0, 0, :, 1]
    pts = p.reshape(1, 1, 3).clone().requires_grad_(True)
    d = surface_distance(body, body(poses), pts)
    (d**2 + d).sum().backward()
    assert torch.isfinite(poses.grad).all() and torch.isfinite(pts.grad).all()
    a = axis_distance(body(poses), pts)
    a.sum().backward()
    assert torch.isfinite(poses.grad).all()


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_nearest_surface_matches_surface_distance(dtype):
    """The fit's fast reassignment picks a segment at the minimum surface distance, for many random cases."""
    body = SimpleDummy()
    gen = torch.Generator().manual_seed(11)
    for _ in range(8):
        poses = random_poses(gen, 4, body)
        sk = body(poses)
        pts = torch.rand(4, 3000, 3, generator=gen, dtype=torch.float64) * torch.tensor([1.4, 1.4, 1.9]) \
            + torch.tensor([-0.7, -0.7, 0.05])
        pts[:, :14] = 0.5 * (sk.starts + sk.ends)  # on every axis
        pts[:, 14:28] = sk.starts  # on every joint
        sk_d = type(sk)(sk.starts.to(dtype), sk.ends.to(dtype), sk.frames.to(dtype))
        full = surface_distance(body, sk_d, pts.to(dtype))  # (B, N, J), the reference
        j = nearest_surface(body, sk_d, pts.to(dtype))
        chosen = full.gather(-1, j[..., None])[..., 0]
        tol = 1e-12 if dtype == torch.float64 else 2e-6
        assert torch.all(chosen <= full.amin(-1) + tol)


def test_to_local_rows_equals_padded_to_local():
    body = SimpleDummy()
    gen = torch.Generator().manual_seed(5)
    sk = body(random_poses(gen, 3, body))
    pts = torch.randn(3, 50, 3, generator=gen, dtype=torch.float64)
    full = to_local(pts, sk)  # (3, 50, J, 3)
    rows = torch.arange(3).repeat_interleave(50)
    flat = to_local_rows(pts.reshape(-1, 3), rows, sk)
    assert torch.allclose(flat, full.reshape(150, 14, 3), atol=1e-12)
    # padded: rows of 50, 20 and 35 points in slots of 50 (the padding holds junk)
    keep = torch.cat([torch.arange(50), 50 + torch.arange(20), 100 + torch.arange(35)])
    homog = torch.cat([pts, torch.ones(3, 50, 1, dtype=torch.float64)], -1)
    homog.reshape(-1, 4)[torch.tensor([i for i in range(150) if i not in set(keep.tolist())])] = 1e3
    padded = to_local_padded(homog, keep, sk)
    assert torch.allclose(padded, full.reshape(150, 14, 3)[keep], atol=1e-12)
    seg = torch.randint(0, 14, (150,), generator=gen)
    one = to_local_rows(pts.reshape(-1, 3), rows, sk, seg)
    assert torch.allclose(one, full.reshape(150, 14, 3)[torch.arange(150), seg], atol=1e-12)
    # no point at all (a hull the cameras do not see): an empty (0, J, 3), not an error
    assert to_local_padded(homog, keep[:0], sk).shape == (0, 14, 3)


@pytest.mark.parametrize("seed", range(4))
def test_to_local_rows_is_the_gathered_product_to_the_last_bit(seed):
    """``to_local_rows`` sums ``[p, 1] @ M`` elementwise in the order and roundings of ``torch.bmm`` on these small
    matrices: the values of one gathered product per point, bit for bit, with the points grouped by row or not,
    in every segment or one, in both dtypes, and with the same gradient."""
    from torchcap.bodies.frames import to_local_rows_reference
    from torchcap.fitting import deterministic

    body = SimpleDummy()
    gen = torch.Generator().manual_seed(40 + seed)
    b, n = (1, 3, 6, 11)[seed], 3000
    for dtype in (torch.float32, torch.float64):
        pose = random_poses(gen, b, body).to(dtype).requires_grad_(True)
        pts = (2 * torch.randn(n, 3, generator=gen, dtype=torch.float64)).to(dtype)
        pts[:100] = 0.0  # zeros, and a point on every axis
        pts[100:400, 1:] = 0.0
        rows = torch.randint(0, b, (n,), generator=gen)
        seg = torch.randint(0, 14, (n,), generator=gen)
        for r in (rows.sort().values, rows):  # grouped as fits hold them, and not
            assert torch.equal(to_local_rows(pts, r, body(pose)), to_local_rows_reference(pts, r, body(pose)))
            fast, slow = to_local_rows(pts, r, body(pose), seg), to_local_rows_reference(pts, r, body(pose), seg)
            assert torch.equal(fast, slow)
            w = torch.randn(n, 3, generator=gen, dtype=torch.float64).to(dtype)
            with deterministic():  # as fits run (the gather's backward accumulates in any order otherwise)
                g_fast = torch.autograd.grad((fast * w).sum(), pose)[0]
                g_slow = torch.autograd.grad((slow * w).sum(), pose)[0]
            assert torch.equal(g_fast, g_slow)
    assert to_local_rows(pts[:0], rows[:0], body(pose)).shape == (0, 14, 3)


def _points_around_segments(gen, sk, n, dtype):
    """``(B * n, 3)`` world points around every segment (inside, near the surfaces, far), their rows and a
    random segment each (not only the nearest: every branch of the distance)."""
    b = sk.starts.shape[0]
    mids = 0.5 * (sk.starts + sk.ends)
    near = torch.randint(0, 14, (b, n), generator=gen)
    scale = torch.tensor([0.02, 0.08, 0.3], dtype=torch.float64)[torch.randint(0, 3, (b, n, 1), generator=gen)]
    pts = mids.gather(1, near[..., None].expand(-1, -1, 3)) + scale * torch.randn(b, n, 3, generator=gen,
                                                                                 dtype=torch.float64)
    rows = torch.arange(b).repeat_interleave(n)
    seg = torch.where(torch.rand(b * n, generator=gen) < 0.5, near.reshape(-1),
                      torch.randint(0, 14, (b * n,), generator=gen))
    return pts.reshape(-1, 3).to(dtype), rows, seg


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_assigned_sdf_rows_matches_autograd_reference(dtype):
    """The fit's distance to the assigned segment, with its written-out backward, against autograd through the
    obvious operations: values and gradients with respect to the postures, over many random cases, with the
    local coordinates computed inside or handed in."""
    from torchcap.bodies.simple.distances import assigned_sdf_rows, assigned_sdf_rows_reference

    body = SimpleDummy()
    gen = torch.Generator().manual_seed(21)
    tol = dict(rtol=1e-9, atol=1e-11) if dtype == torch.float64 else dict(rtol=2e-4, atol=2e-5)
    for _ in range(6):
        pose = random_poses(gen, 4, body).to(dtype).requires_grad_(True)
        pts, rows, seg = _points_around_segments(gen, body(pose.detach().double()), 500, dtype)
        w = torch.randn(len(pts), generator=gen, dtype=torch.float64).to(dtype)
        slow = assigned_sdf_rows_reference(body, pts, rows, body(pose), seg)
        g_slow = torch.autograd.grad((slow * w).sum() + (slow * slow).sum(), pose)[0]
        pick = seg[:, None, None].expand(-1, 1, 3)
        every = to_local_rows(pts, rows, body(pose.detach()))  # (P, J, 3); the fit's: padded, one product per row
        padded = to_local_padded(torch.cat([pts, torch.ones_like(pts[:, :1])], -1).reshape(4, -1, 4),
                                 torch.arange(len(pts)), body(pose.detach()))
        for local in (None, every.gather(1, pick)[:, 0], padded.gather(1, pick)[:, 0]):
            fast = assigned_sdf_rows(body, pts, rows, body(pose), seg, local)
            assert torch.allclose(fast, slow, **tol)
            g_fast = torch.autograd.grad((fast * w).sum() + (fast * fast).sum(), pose)[0]
            assert torch.allclose(g_fast, g_slow, rtol=tol["rtol"], atol=tol["atol"] * 100)


def test_assigned_sdf_gradient_matches_autograd_in_local_coordinates():
    """The written-out gradient equals autograd's (float64) wherever the distance is smooth, in every segment."""
    from torchcap.bodies.simple.distances import assigned_sdf_local, assigned_sdf_local_with_gradient

    body = SimpleDummy()
    gen = torch.Generator().manual_seed(22)
    local = 0.3 * torch.randn(20000, 3, generator=gen, dtype=torch.float64) + torch.tensor([0.0, 0.0, 0.2],
                                                                                          dtype=torch.float64)
    j = torch.randint(0, 14, (20000,), generator=gen)
    value, grad = assigned_sdf_local_with_gradient(body, local, j)
    leaf = local.clone().requires_grad_(True)
    ref = assigned_sdf_local(body, leaf, j)
    ref.sum().backward()
    assert torch.allclose(value, ref.detach(), rtol=0, atol=1e-15)
    assert torch.allclose(grad, leaf.grad, rtol=0, atol=1e-12)
    # outside the solid the gradient is a unit vector (the distance is 1-Lipschitz)
    outside = value > 1e-6
    assert torch.allclose(grad[outside].norm(dim=-1), torch.ones(int(outside.sum()), dtype=torch.float64), atol=1e-12)


def test_assigned_sdf_gradient_hand_checked():
    """Gradients worked out by hand: radial beside a limb, axial beyond its cap, diagonal off its rim, and the
    trunk's flat face, rounded corner and inside (the nearest face)."""
    from torchcap.bodies.simple.distances import assigned_sdf_local_with_gradient

    body = SimpleDummy()
    j = 4  # right upper arm: radius 0.045, length 0.30
    r, length = float(body.radii[j]), float(body.lengths[j])
    hx, hy, rc = body.trunk
    c = 1 / math.sqrt(2)
    cases = [  # (segment, local point, distance, gradient)
        (j, (0.06, 0.08, 0.15), 0.1 - r, (0.6, 0.8, 0.0)),  # beside the side
        (j, (0.0, 0.01, length + 0.05), 0.05, (0.0, 0.0, 1.0)),  # beyond the end cap
        (j, (0.0, 0.02, -0.03), 0.03, (0.0, 0.0, -1.0)),  # below the start cap
        (j, (r + 0.03, 0.0, length + 0.03), 0.03 * math.sqrt(2), (c, 0.0, c)),  # off the rim
        (j, (0.0, -0.04, 0.15), -(r - 0.04), (0.0, -1.0, 0.0)),  # inside, nearest the side
        (j, (0.0, 0.0, 0.01), -0.01, (0.0, 0.0, -1.0)),  # on the axis, nearest the start cap
        (0, (hx + 0.02, 0.03, 0.2), 0.02, (1.0, 0.0, 0.0)),  # the trunk's front face
        (0, (hx - rc + 0.03 * c, -(hy - rc + 0.03 * c), 0.2), 0.03 - rc, (c, -c, 0.0)),  # in a rounded corner
        (0, (0.0, hy - 0.02, 0.2), -0.02, (0.0, 1.0, 0.0)),  # inside, nearest the left side
    ]
    for seg, point, distance, gradient in cases:
        value, grad = assigned_sdf_local_with_gradient(body, torch.tensor([point], dtype=torch.float64),
                                                       torch.tensor([seg]))
        assert abs(float(value[0]) - distance) < 1e-12, (seg, point)
        assert torch.allclose(grad[0], torch.tensor(gradient, dtype=torch.float64), atol=1e-12), (seg, point, grad)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_assigned_sdf_gradient_finite_on_degenerate_points(dtype):
    """Points where the distance is not smooth (on axes, surfaces, rims, the trunk's corners and centre line,
    the frames' origins): finite gradients, with respect to the points' coordinates and the postures."""
    from torchcap.bodies.simple.distances import assigned_sdf_local_with_gradient, assigned_sdf_rows

    body = SimpleDummy()
    hx, hy, rc = body.trunk
    pts = []
    for j in range(14):
        r, length = float(body.radii[j]), float(body.lengths[j])
        if j == 0:
            section = [(0.0, 0.0), (hx, 0.0), (0.0, -hy), (hx, hy), (hx - rc, hy - rc), (hx - rc, 0.0)]
        else:
            section = [(0.0, 0.0), (r, 0.0), (0.0, -r), (r / math.sqrt(2), r / math.sqrt(2))]
        for (x, y), z in itertools.product(section, (0.0, 0.5 * length, length, -0.01)):
            pts.append((j, (x, y, z)))
    j = torch.tensor([p[0] for p in pts])
    local = torch.tensor([p[1] for p in pts], dtype=dtype)
    value, grad = assigned_sdf_local_with_gradient(body, local, j)
    assert torch.isfinite(value).all() and torch.isfinite(grad).all()
    pose = body.standing_pose()[None].to(dtype)
    for start in (torch.zeros_like(pose), pose):
        p = start.clone().requires_grad_(True)
        sk = body(p.detach())
        world = (sk.frames[0, j] @ local[..., None])[..., 0] + sk.starts[0, j]  # the local points, in the world
        s = assigned_sdf_rows(body, world, torch.zeros(len(j), dtype=torch.long), body(p), j)
        (s * s + s).sum().backward()
        assert torch.isfinite(p.grad).all()
