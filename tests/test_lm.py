"""Levenberg-Marquardt fits (torchcap.fitting.lm): the segments' twists, the objectives' Gauss-Newton systems
against the Jacobian of their residuals, the damped step, and fits that reach the answer."""

import pytest
import torch

from torchcap import SimpleDummy
from torchcap.bodies.base import Body
from torchcap.bodies.simple.distances import assigned_sdf_rows_reference
from torchcap.cameras import RigBatch
from torchcap.errors import TorchcapError
from torchcap.fitting import FitConfig, fit, make_targets
from torchcap.fitting.lm import assemble, damped_step, held_at_limits, huber_weight, temporal_normal
from torchcap.fitting.objectives import frame_loss
from torchcap.fitting.optimiser import temporal_cost
from torchcap.metrics import posture_error
from torchcap.testing import rendered_walk

F64 = torch.float64


@pytest.fixture(scope="module")
def walk():
    return rendered_walk(2, (0.035,))


def _random_poses(body, n, seed, spread=0.6):
    gen = torch.Generator().manual_seed(seed)
    poses = body.standing_pose()[None].repeat(n, 1)
    return body.clamp(poses + spread * (torch.rand(n, 32, generator=gen, dtype=F64) - 0.5))


def test_segment_twists_written_out_equal_forward_mode_and_move_points():
    """The simple dummy's written-out twists equal the generic forward-mode ones, on random postures and at
    limits; and a parameter's twist predicts how a point on each segment moves (finite differences)."""
    body = SimpleDummy()
    poses = torch.cat([_random_poses(body, 6, 0, 2.0), body.lower_limits[None], body.upper_limits[None]])
    poses[-2:, :3] = 0.3
    fast, generic = body.segment_twists(poses), Body.segment_twists(body, poses)
    assert fast.shape == (8, 14, 6, 32)
    assert torch.allclose(fast, generic, rtol=0, atol=1e-12)
    local = torch.tensor([0.02, -0.01, 0.1], dtype=F64)
    sk = body(poses)
    x = sk.frames @ local + sk.starts  # (B, J, 3): one point fixed on each segment
    eps = 1e-6
    for k in (0, 3, 4, 5, 8, 14, 22, 31):
        moved = poses.clone()
        moved[:, k] += eps
        sk2 = body(moved)
        numeric = ((sk2.frames @ local + sk2.starts) - x) / eps
        omega, v = fast[..., :3, k], fast[..., 3:, k]
        assert torch.allclose(torch.linalg.cross(omega, x, dim=-1) + v, numeric, atol=1e-5), k


def _residual_reference(objective, poses, segments, hull_w, cont_w):
    """Every weighted residual of one row, ``sqrt(w) r``, with the assignment and reweighting fixed: the hull
    centres' signed distances (the obvious autograd path) and each (camera, sample)'s metres outside."""
    body = objective.body
    sk = body(poses)
    s = assigned_sdf_rows_reference(body, objective.points, objective.rows, sk, segments)
    out = [hull_w.sqrt() * s]
    if hasattr(objective, "samples"):
        u, v, depth = objective._sample_pixels_reference(sk)
        out.append((cont_w.sqrt() * objective._outside_metres(u, v, depth)).reshape(-1))
    return torch.cat(out)


@pytest.mark.parametrize("objective, lens, band", [("paper", False, 0.0), ("improved", False, 0.0),
                                                   ("improved", True, 0.0), ("improved", False, 1.0)])
def test_normal_equations_equal_the_residuals_jacobian(walk, objective, lens, band):
    """H and g assembled from per-segment sums equal J^T W J and J^T W r of the residual vector differentiated by
    autograd (assignment and Huber weights held), the loss equals the objective, and 2 g is its gradient."""
    body, truth, rig, sil, hulls = walk
    if lens:  # a distorted lens takes the general projection
        from dataclasses import replace

        rig = replace(rig, dist=rig.dist.clone())
        rig.dist[:, 0], rig.dist[:, 1] = -0.05, 0.01
    targets = make_targets([hulls[0], hulls[1]], sil, RigBatch.stack([rig, rig]), [0, 1])
    config = FitConfig(objective=objective, dtype=F64, samples_per_segment=8, containment_band_px=band)
    loss = frame_loss(body, targets, config.resolved())
    poses = truth.clone()
    poses[:, 10] += 0.4  # an arm off its silhouettes: some residuals beyond their Huber thresholds
    poses[1, 0] += 0.05
    normal = loss.normal(poses)
    hessian, gradient = assemble(body.segment_twists(poses), normal)
    assert torch.allclose(normal.loss, loss(poses, exact=True), rtol=1e-10)
    p = poses.clone().requires_grad_(True)
    (autograd,) = torch.autograd.grad(loss(p, exact=True).sum(), p)
    assert torch.allclose(2 * gradient, autograd, rtol=1e-7, atol=1e-12)
    closest, _ = loss.surface.linearised(body(poses))
    config = loss.config
    hull_w = (loss.weights[closest.segment] / loss.count[loss.rows]
              * huber_weight(closest.signed, config.huber_m if objective == "improved" else 0.0))
    cont_w = None
    if objective == "improved":
        u, v, depth = loss._sample_pixels_reference(body(poses))
        metres = loss._outside_metres(u, v, depth)
        n = metres.shape[1] * metres.shape[2]
        cont_w = config.containment_weight / n * huber_weight(metres, config.containment_huber_m)
        assert (metres > config.containment_huber_m).any()
    for b in range(2):
        mine = loss.rows == b
        row = frame_loss(body, targets.select(torch.tensor([b])), config)

        def residuals(q, b=b, mine=mine, row=row):
            return _residual_reference(row, q[None], closest.segment[mine], hull_w[mine],
                                       None if cont_w is None else cont_w[b:b + 1])

        r = residuals(poses[b])
        jac = torch.autograd.functional.jacobian(residuals, poses[b])  # (N, P)
        assert torch.allclose(hessian[b], jac.T @ jac, rtol=1e-7, atol=1e-10)
        assert torch.allclose(gradient[b], jac.T @ r, rtol=1e-7, atol=1e-12)


def test_temporal_prior_as_normal_equations(walk):
    """The temporal prior's Normal: its loss is temporal_cost and 2 g is that cost's gradient; H is J^T W J."""
    body = walk[0]
    poses = _random_poses(body, 3, 2)
    prior = body(_random_poses(body, 3, 3)).ends
    weight = torch.tensor([1.0, 2.0, 0.5], dtype=F64)
    normal = temporal_normal(body, poses, prior, weight)
    hessian, gradient = assemble(body.segment_twists(poses), normal)
    assert torch.allclose(normal.loss, temporal_cost(body, poses, prior, weight), rtol=1e-12)
    p = poses.clone().requires_grad_(True)
    (autograd,) = torch.autograd.grad(temporal_cost(body, p, prior, weight).sum(), p)
    assert torch.allclose(2 * gradient, autograd, rtol=1e-9, atol=1e-12)
    for b in range(3):
        jac = torch.autograd.functional.jacobian(lambda q, b=b: body(q[None]).ends[0].reshape(-1), poses[b])
        assert torch.allclose(hessian[b], weight[b] / 14 * jac.T @ jac, rtol=1e-9, atol=1e-12)


def test_damped_step_hand_checked():
    """``-(H + lambda diag H)^-1 g``, held parameters not moving; held at a limit only where descent leaves the box."""
    hessian = torch.tensor([[[2.0, 0.0], [0.0, 4.0]]])
    gradient = torch.tensor([[1.0, 2.0]])
    free = torch.zeros(1, 2, dtype=torch.bool)
    assert torch.allclose(damped_step(hessian, gradient, torch.tensor([0.0]), free), torch.tensor([[-0.5, -0.5]]))
    assert torch.allclose(damped_step(hessian, gradient, torch.tensor([1.0]), free), torch.tensor([[-0.25, -0.25]]))
    held = torch.tensor([[False, True]])
    assert torch.allclose(damped_step(hessian, gradient, torch.tensor([0.0]), held), torch.tensor([[-0.5, 0.0]]))
    coupled = torch.tensor([[[2.0, 1.0], [1.0, 2.0]]])
    step = damped_step(coupled, gradient, torch.tensor([0.0]), free)
    assert torch.allclose(step, -torch.linalg.solve(coupled[0], gradient[0])[None])
    lower, upper = torch.tensor([0.0, 0.0]), torch.tensor([1.0, 1.0])
    poses = torch.tensor([[0.0, 1.0], [0.0, 1.0]])
    grads = torch.tensor([[1.0, -1.0], [-1.0, 1.0]])  # row 0 pushes out at both, row 1 in
    assert held_at_limits(poses, grads, lower, upper).tolist() == [[True, True], [False, False]]


def test_normal_equations_finite_at_degenerate_postures(walk):
    """The zero posture (segments folded onto each other), the standing one and the limits give finite systems."""
    body, truth, rig, sil, hulls = walk
    targets = make_targets([hulls[0]] * 4, sil[:1], rig.batch(), [0] * 4)
    loss = frame_loss(body, targets, FitConfig(objective="improved").resolved())
    poses = torch.stack([torch.zeros(32, dtype=F64), body.standing_pose(), body.lower_limits, body.upper_limits])
    poses[2:, :3] = truth[0, :3]
    normal = loss.normal(poses.float())
    hessian, gradient = assemble(body.segment_twists(poses.float()), normal)
    assert torch.isfinite(hessian).all() and torch.isfinite(gradient).all() and torch.isfinite(normal.loss).all()
    step = damped_step(hessian, gradient, torch.full((4,), 1e-3), torch.zeros(4, 32, dtype=torch.bool))
    assert torch.isfinite(step).all()


@pytest.mark.parametrize("objective", ["paper", "improved"])
def test_lm_fit_reaches_the_answer_in_few_iterations(walk, objective):
    """From the true posture disturbed by up to 0.1 rad and 5 cm, the fit comes back within a few mm, stays within
    the limits, stops within its cap and ends no higher than Adam's fit of the same rows."""
    body, truth, rig, sil, hulls = walk
    targets = make_targets([hulls[1]] * 3, sil[1:2], rig.batch(), [0] * 3)
    start = body.clamp(truth[1:2].repeat(3, 1) + 0.2 * (torch.rand(3, 32, generator=torch.Generator().manual_seed(5),
                                                                         dtype=F64) - 0.5))
    lm = fit(body, start, targets, FitConfig(objective=objective, optimiser="lm"))
    adam = fit(body, start, targets, FitConfig(objective=objective, optimiser="adam"))
    assert (lm.iterations <= 40).all() and (lm.iterations >= 3).all()
    assert body.within_limits(lm.poses).all()
    assert (lm.loss <= adam.loss * 1.01).all(), (lm.loss, adam.loss)
    error = posture_error(body, truth[1:2].repeat(3, 1), lm.poses)
    assert (error < (15.0 if objective == "paper" else 8.0)).all(), error


def test_lm_rows_fit_together_as_alone(walk):
    """A row's Levenberg-Marquardt fit does not depend on the rows it shares a batch with."""
    body, truth, rig, sil, hulls = walk
    both = make_targets([hulls[0], hulls[1]], sil, RigBatch.stack([rig, rig]), [0, 1])
    start = truth.clone()
    start[:, 10] += 0.2
    config = FitConfig(objective="improved", optimiser="lm")
    together = fit(body, start, both, config)
    alone = fit(body, start[1:], both.select(torch.tensor([1])), config)
    assert torch.allclose(together.poses[1], alone.poses[0], atol=1e-5)
    assert together.iterations[1] == alone.iterations[0]


def test_lm_refusals(walk, monkeypatch, tmp_path):
    """The axis objective, an unknown optimiser and a body without linearised hull distances are refused, naming
    the problem."""
    body, truth, rig, sil, hulls = walk
    with pytest.raises(TorchcapError, match="axis objective"):
        FitConfig(objective="axis", optimiser="lm").validate()
    with pytest.raises(TorchcapError, match="unknown optimiser 'newton'"):
        FitConfig(optimiser="newton").validate()
    monkeypatch.setattr(SimpleDummy, "linearises", False)
    with pytest.raises(TorchcapError, match="cannot be fitted with optimiser"):
        fit(body, truth[:1], make_targets([hulls[0]]), FitConfig(optimiser="lm"))


def test_lm_in_sweep_config_and_capture_command(tmp_path, capsys):
    """``[fit] optimiser`` is read and checked by sweeps; ``capture --optimiser lm`` fits and refuses the mesh."""
    from torchcap.cli import main
    from torchcap.sweep.config import load_config

    cfg = tmp_path / "s.toml"
    cfg.write_text('motions = ["walk"]\nrigs = ["P1+top"]\nvoxel_mm = [50]\nframes = "0:2"\n'
                   '[fit]\nobjective = "improved"\noptimiser = "lm"\nlm_iterations = 20\n')
    config = load_config(cfg)
    assert config.fit_config("improved").optimiser == "lm"
    cfg.write_text('motions = ["walk"]\nrigs = ["P1+top"]\nvoxel_mm = [50]\n[fit]\noptimiser = "bfgs"\n')
    with pytest.raises(TorchcapError, match="unknown optimiser 'bfgs'"):
        load_config(cfg)
    cfg.write_text('body = "mesh"\nmotions = ["walk"]\nrigs = ["P1+top"]\nvoxel_mm = [50]\n[fit]\noptimiser = "lm"\n')
    with pytest.raises(TorchcapError, match="fit.optimiser"):
        load_config(cfg)
    out = tmp_path / "layout"
    assert main(["render", "--motion", "walk", "--rig", "P1+top", "--out", str(out), "--frames", "0:2",
                 "--size", "256", "256"]) == 0
    assert main(["capture", "--masks", str(out / "masks"), "--calib", str(out / "calibration.toml"), "--heading", "0",
                 "--voxel", "50", "--objective", "improved", "--optimiser", "lm", "--out", str(tmp_path / "p.csv"),
                 "--quiet"]) == 0
    assert main(["capture", "--masks", str(out / "masks"), "--calib", str(out / "calibration.toml"), "--heading", "0",
                 "--voxel", "50", "--optimiser", "lm", "--body", "mesh", "--out", str(tmp_path / "q.csv"),
                 "--quiet"]) == 2
    assert "--optimiser lm" in capsys.readouterr().err
