"""Batched fitting: independence of rows, per-row stopping, limits, finite gradients, and the no-truth guard."""

import inspect
import math

import pytest
import torch

from torchcap import SimpleDummy
from torchcap.bodies.simple.distances import assigned_sdf, axis_distance, segment_sdf, surface_distance
from torchcap.bodies.simple.motions import motion
from torchcap.cameras import RigBatch, project
from torchcap.cameras.presets import preset
from torchcap.carving.carve import carve
from torchcap.carving.grid import VoxelGrid
from torchcap.cli import main
from torchcap.errors import TorchcapError
from torchcap.fitting import (
    FitConfig,
    FitTargets,
    capture,
    fit,
    fit_candidates,
    frame_loss,
    initial_posture,
    make_targets,
)
from torchcap.io import read_poses
from torchcap.metrics import posture_error
from torchcap.testing import rendered_walk


@pytest.fixture(scope="module")
def walk():
    return rendered_walk(3, (0.05, 0.035))  # hulls frame-major: (f0, 50), (f0, 35), (f1, 50), ...


def test_assigned_sdf_equals_gather(walk):
    body, poses, *_ , hulls = walk
    pts = hulls[0].boundary_centres[None].float()
    sk = body(poses[:1].float())
    full = segment_sdf(body, sk, pts)
    j = torch.randint(0, 14, pts.shape[:2])
    assert torch.allclose(assigned_sdf(body, sk, pts, j), full.gather(-1, j[..., None])[..., 0], atol=1e-6)


@pytest.mark.parametrize("objective", ["paper", "axis"])
def test_objective_equals_its_definition(walk, objective):
    """D over flat, unpadded rows equals the paper's formula evaluated centre by centre with the reference distances."""
    body, poses, rig, sil, hulls = walk
    targets = make_targets([hulls[0], hulls[3]])  # two rows of different sizes
    weights = tuple(1.0 + 0.25 * j for j in range(14))
    config = FitConfig(objective=objective, weights=weights, dtype=torch.float64)
    trial = poses[:2].clone()
    trial[:, 10] += 0.2
    obj = frame_loss(body, targets, config.resolved())
    sk = body(trial)
    radii = body.axis_radii
    for b in range(2):
        pts = targets.points[b, targets.valid[b]][None]
        one = type(sk)(sk.starts[b:b + 1], sk.ends[b:b + 1], sk.frames[b:b + 1])
        dist = (surface_distance(body, one, pts)[0] if objective == "paper"
                else (axis_distance(one, pts)[0] - radii).abs())
        d, j = dist.min(-1)
        expected = (torch.tensor(weights, dtype=torch.float64)[j] * d * d).sum()
        assert torch.isclose(obj(trial)[b] * targets.counts[b], expected, rtol=1e-9)
        if objective == "paper":
            assert torch.isclose(obj.paper_D(trial)[b], expected, rtol=1e-9)


def test_paper_D_hand_checked():
    """One centre 0.1 m straight out from a forearm's side, far from every other segment: D = w * 0.1^2."""
    body = SimpleDummy()
    pose = body.standing_pose()[None]
    sk = body(pose)
    j = body.segment_names.index("right forearm")
    mid = 0.5 * (sk.starts[0, j] + sk.ends[0, j])
    out = mid + (float(body.radii[j]) + 0.1) * torch.tensor([0.0, -1.0, 0.0], dtype=torch.float64)  # to the right
    targets = FitTargets(out[None, None], torch.ones(1, 1, dtype=torch.bool))
    weights = tuple(3.0 if k == j else 1.0 for k in range(14))
    obj = frame_loss(body, targets, FitConfig(weights=weights, dtype=torch.float64).resolved())
    assert torch.isclose(obj.paper_D(pose)[0], torch.tensor(3.0 * 0.01, dtype=torch.float64), rtol=1e-12)


def test_rows_fit_together_as_alone(walk):
    body, poses, rig, sil, hulls = walk
    targets = make_targets([hulls[0], hulls[1]])  # different hull sizes: padding
    start = poses[:1].repeat(2, 1).clone()
    start[:, 0] += 0.03
    start[:, 10] += 0.1
    # float64, so that the only difference between batched and alone is rounding (float32 rounding
    # differs with the padding and grows over the steps; a leak between rows would not be this small)
    config = FitConfig(max_iterations=40, dtype=torch.float64)
    both = fit(body, start, targets, config)
    for b in range(2):
        alone = fit(body, start[b:b + 1], make_targets([hulls[b]]), config)
        assert torch.allclose(alone.poses[0], both.poses[b], atol=1e-8)
        assert alone.iterations[0] == both.iterations[b]


def test_converged_rows_stop_while_others_continue(walk):
    body, poses, rig, sil, hulls = walk
    config = FitConfig(max_iterations=150)
    near = fit(body, poses[:1], make_targets([hulls[0]]), config).poses  # already fitted
    far = poses[:1].clone()
    far[0, 0] += 0.06
    far[0, 6 + 2 * 9] -= 0.3  # left thigh swung
    result = fit(body, torch.cat([near, far]), make_targets([hulls[0], hulls[0]]), config)
    assert result.iterations[0] < result.iterations[1]
    assert torch.allclose(result.poses[0], near[0], atol=0.02)
    assert body.within_limits(result.poses).all()
    err = posture_error(body, poses[:1].repeat(2, 1), result.poses)
    assert float(err[1]) < float(posture_error(body, poses[:1], far)[0])


@pytest.mark.parametrize("objective", ["paper", "axis", "improved"])
def test_objective_gradients_finite_at_zero_pose_and_on_surfaces(walk, objective):
    body, poses, rig, sil, hulls = walk
    # centres placed exactly on a segment's axis and surface, plus the hull
    sk = body(torch.zeros(1, 32, dtype=torch.float64))
    on_axis = 0.5 * (sk.starts + sk.ends)[0]
    on_surface = on_axis + body.radii[:, None] * sk.frames[0, :, :, 0]
    pts = torch.cat([on_axis, on_surface, hulls[0].boundary_centres[:50]])
    targets = FitTargets(pts[None], torch.ones(1, len(pts), dtype=torch.bool))
    if objective == "improved":
        full = make_targets([hulls[0]], sil[:1], rig.batch(), [0])
        targets.distance_maps, targets.view, targets.rigs = full.distance_maps, full.view, full.rigs
    obj = frame_loss(body, targets, FitConfig(objective=objective))
    for start in (torch.zeros(1, 32), poses[:1].float()):
        p = start.clone().float().requires_grad_(True)
        obj(p).sum().backward()
        assert torch.isfinite(p.grad).all()


def test_capture_starts_from_standing_then_previous_result(walk):
    body, poses, rig, sil, hulls = walk
    frames = [make_targets([hulls[2 * f]]) for f in range(3)]
    result = capture(body, iter(frames), heading=0.0,
                     config=FitConfig(max_iterations=30, max_iterations_first=100, tracking="paper"))
    expected0 = initial_posture(body, frames[0], 0.0)
    assert torch.equal(result.starts[0], expected0)
    assert torch.equal(result.starts[1], result.poses[0]) and torch.equal(result.starts[2], result.poses[1])
    # the standing start differs from the truth: the fit did not start from it
    assert float(posture_error(body, poses[:1], expected0)[0]) > 50
    assert float(posture_error(body, poses[2:3], result.poses[2])[0]) < 40


def test_capture_of_rows_that_end_early(walk):
    """Two rows, one a sequence of one frame: the other row's fit is the one it gets alone, the ended row's later
    frames are NaN, and a frame's rows must be a subset of the frame before's."""
    body, poses, rig, sil, hulls = walk
    config = FitConfig(max_iterations=30, max_iterations_first=100)
    both = [(None, make_targets([hulls[0], hulls[2]])), (torch.tensor([1]), make_targets([hulls[4]]))]
    result = capture(body, iter(both), torch.tensor([0.0, 0.1]), config)
    alone = capture(body, iter([make_targets([hulls[2]]), make_targets([hulls[4]])]), 0.1, config)
    assert (torch.equal(result.poses[:, 1], alone.poses[:, 0])
            and torch.equal(result.iterations[:, 1], alone.iterations[:, 0]))
    assert (torch.isnan(result.poses[1, 0]).all() and result.iterations[1, 0] == 0
            and torch.isfinite(result.poses[0]).all())
    with pytest.raises(TorchcapError, match="every row"):
        capture(body, iter([(torch.tensor([1]), make_targets([hulls[0]]))]), 0.0, config)
    with pytest.raises(TorchcapError, match="among the rows"):
        capture(body, iter([both[0], (torch.tensor([1]), make_targets([hulls[4]])),
                            (torch.tensor([0]), make_targets([hulls[4]]))]), 0.0, config)


def test_candidates_keep_each_rows_lowest_objective(walk):
    body, poses, rig, sil, hulls = walk
    targets = make_targets([hulls[0], hulls[0]])
    good, bad = poses[:1].clone(), poses[:1].clone()
    bad[0, 10] += 0.8  # an arm swung far away
    # (K=2, B=2, 32): the good start differs per row
    starts = torch.stack([torch.cat([good, bad]), torch.cat([bad, good])])
    config = FitConfig(max_iterations=30, dtype=torch.float64)
    result = fit_candidates(body, starts, targets, config)
    alone = [fit(body, starts[k], targets, config) for k in range(2)]
    losses = torch.stack([a.loss for a in alone])  # (K, B)
    assert not torch.equal(losses.argmin(0)[0], losses.argmin(0)[1])  # the rows keep different candidates
    for b in range(2):
        k = int(losses[:, b].argmin())
        assert torch.allclose(result.poses[b], alone[k].poses[b], atol=1e-8)
        assert torch.isclose(result.loss[b], losses[k, b])
    assert torch.equal(result.iterations, alone[0].iterations + alone[1].iterations)


def test_capture_with_prediction_tracks_at_least_as_well(walk):
    body, poses, rig, sil, hulls = walk
    frames = [make_targets([hulls[2 * f]], sil[f:f + 1], rig.batch(), [0]) for f in range(3)]
    kw = dict(objective="improved", max_iterations=40, max_iterations_first=150)
    plain = capture(body, iter(frames), 0.0, FitConfig(predict=False, **kw))
    predicted = capture(body, iter(frames), 0.0, FitConfig(**kw))  # the improved objective predicts by default
    assert torch.equal(plain.poses[:2], predicted.poses[:2])  # no prediction before two frames exist
    assert (predicted.iterations[2:] > plain.iterations[2:]).all()  # two starts per row from frame 2 on
    final = [frame_loss(body, frames[2], FitConfig(**kw).resolved())(r.poses[2].float()) for r in (plain, predicted)]
    assert float(final[1][0]) <= float(final[0][0]) * 1.05


def test_no_fit_reads_the_true_posture(tmp_path, capsys):
    """Guard: the fitting API takes no true posture, and the capture command ignores poses.csv."""
    from torchcap.fitting import hypotheses, shape
    from torchcap.fitting.tracking import anchor_frame

    for fn in (fit, fit_candidates, capture, initial_posture, make_targets, hypotheses.track, hypotheses.best_path,
               hypotheses.limb_evidence, hypotheses.lost_limbs, anchor_frame, shape.fit_shape, shape.spread_frames,
               shape.capture_estimating_shape):
        params = set(inspect.signature(fn).parameters)
        assert not params & {"true_poses", "truth", "poses_true", "gt"}
    layout = tmp_path / "walk"
    assert main(["render", "--motion", "walk", "--rig", "P1+top", "--out", str(layout), "--frames", "0:2"]) == 0
    argv = ["capture", "--calib", str(layout / "calibration.toml"), "--masks", str(layout / "masks"), "--voxel", "50",
            "--heading", "0", "--quiet"]
    trackers = (["--tracking", "hypotheses"], ["--tracking", "hypotheses", "--direction", "both"],
                ["--tracking", "paper"], ["--estimate-shape"])
    for k, tracking in enumerate(trackers):
        assert main(argv + tracking + ["--out", str(tmp_path / f"a{k}.csv")]) == 0
    (layout / "poses.csv").write_text("garbage\n")  # a fit reading the truth would now fail or change
    for k, tracking in enumerate(trackers):
        assert main(argv + tracking + ["--out", str(tmp_path / f"b{k}.csv")]) == 0
        assert (tmp_path / f"a{k}.csv").read_text() == (tmp_path / f"b{k}.csv").read_text()
    assert (tmp_path / "a3-shape.csv").read_text() == (tmp_path / "b3-shape.csv").read_text()  # and reproducible
    assert main(argv + ["--out", str(tmp_path / "a.csv")]) == 0  # the default: multi-hypothesis tracking
    assert (tmp_path / "a.csv").read_text() == (tmp_path / "a0.csv").read_text()
    frames, fitted = read_poses(tmp_path / "a.csv")
    assert frames == [0, 1] and fitted.shape == (2, 32)
    truth = motion("walk")[:2]
    assert float(posture_error(SimpleDummy(), truth, fitted).mean()) < 40


def test_capture_command_improved_objective_and_bad_input(tmp_path, capsys):
    layout = tmp_path / "walk"
    assert main(["render", "--motion", "walk", "--rig", "P1+top", "--out", str(layout), "--frames", "0:1"]) == 0
    base = ["capture", "--calib", str(layout / "calibration.toml"), "--masks", str(layout / "masks"), "--heading", "0",
            "--out", str(tmp_path / "p.csv")]
    assert main(base + ["--voxel", "50", "--objective", "improved", "--quiet"]) == 0
    capsys.readouterr()
    assert main(base + ["--voxel", "50", "--bounds", "30", "30", "0", "31", "31", "1"]) == 2
    assert "empty" in capsys.readouterr().err


def test_capture_command_drops_phantoms_unless_asked(tmp_path):
    """A ball-shaped blob drawn into every mask carves a second component: capture ignores it by default."""
    import numpy as np
    from PIL import Image

    from torchcap.cameras import project

    layout = tmp_path / "walk"
    assert main(["render", "--motion", "walk", "--rig", "P1+top", "--out", str(layout), "--frames", "0:1"]) == 0
    rig = preset("P1+top")
    direction = torch.randn(40000, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    ball = torch.tensor([1.2, 1.2, 1.0], dtype=torch.float64) + 0.15 * direction / direction.norm(dim=-1, keepdim=True)
    uv, _ = project(ball[None], rig.batch())
    for c, name in enumerate(rig.names):
        path = layout / "masks" / name / "000000.png"
        mask = np.array(Image.open(path).convert("L")) > 127
        u, v = uv[0, c].round().long().unbind(-1)
        mask[v.clamp(0, mask.shape[0] - 1).numpy(), u.clamp(0, mask.shape[1] - 1).numpy()] = True
        Image.fromarray(mask.astype(np.uint8) * 255).save(path)
    argv = ["capture", "--calib", str(layout / "calibration.toml"), "--masks", str(layout / "masks"), "--voxel", "50",
            "--heading", "0", "--quiet"]
    assert main(argv + ["--out", str(tmp_path / "one.csv")]) == 0
    assert main(argv + ["--out", str(tmp_path / "all.csv"), "--all-components"]) == 0
    truth = motion("walk")[:1]
    one = posture_error(SimpleDummy(), truth, read_poses(tmp_path / "one.csv")[1])
    every = posture_error(SimpleDummy(), truth, read_poses(tmp_path / "all.csv")[1])
    assert float(one) < 40 and float(every) > float(one) + 5


def test_config_validation():
    from torchcap.errors import TorchcapError

    with pytest.raises(TorchcapError, match="objective"):
        FitConfig(objective="magic").validate()
    with pytest.raises(TorchcapError, match="weights"):
        FitConfig(weights=(1.0, -1.0)).validate()
    body = SimpleDummy()
    points = torch.zeros(1, 4, 3, dtype=torch.float64)
    with pytest.raises(TorchcapError, match="14 positive numbers"):
        frame_loss(body, FitTargets(points, torch.ones(1, 4, dtype=torch.bool)),
                   FitConfig(weights=(1.0,) * 3).resolved())


def test_step_defaults_per_objective():
    """The presets, written out by hand: each (body, objective) resolves to these values, and given values win."""
    plain = {"lr": 0.015, "lr_decay": 0.98, "rel_tol": 1e-3, "patience": 10, "max_iterations": 150,
             "adam_eps": 1e-8, "predict": False, "containment_weight": 10.0, "containment_huber_m": 0.0,
             "weights": None, "optimiser": "adam"}
    improved = {**plain, "lr": 0.01, "lr_decay": 1.0, "predict": True}
    expected = {
        ("simple", "paper"): plain,
        ("simple", "axis"): plain,
        ("simple", "improved"): {**improved, "containment_weight": 30.0, "containment_huber_m": 0.01,
                                 "rel_tol": 1e-4, "patience": 20, "max_iterations": 300, "optimiser": "lm"},
        ("mesh", "paper"): {**plain, "lr": 0.03, "lr_decay": 1.0, "rel_tol": 3e-5, "patience": 15,
                            "max_iterations": 250, "adam_eps": 1e-3, "weights": (0.5, 0.5) + (1.0,) * 13},
        ("mesh", "axis"): {**plain, "adam_eps": 1e-3},
        ("mesh", "improved"): {**improved, "adam_eps": 1e-4},
        ("a body without presets", "improved"): improved,
    }
    for (body, objective), values in expected.items():
        resolved = FitConfig(objective=objective, tracking="paper").resolved(body)
        assert {k: getattr(resolved, k) for k in values} == values, (body, objective)
    # the multi-hypothesis tracker's own row: the simple dummy's paper objective predicts, at a constant step
    hypotheses = {**expected, ("simple", "paper"): {**plain, "predict": True, "lr_decay": 1.0, "max_iterations": 200}}
    for (body, objective), values in hypotheses.items():
        resolved = FitConfig(objective=objective).resolved(body)
        assert {k: getattr(resolved, k) for k in values} == values, (body, objective)
    assert FitConfig(objective="paper", lr=0.003).resolved().lr == 0.003
    mine = FitConfig(objective="paper", rel_tol=0.01, weights=(2.0,) * 15).resolved("mesh")  # given values win
    assert (mine.rel_tol, mine.weights, mine.patience) == (0.01, (2.0,) * 15, 15)
    mine = FitConfig(objective="improved", containment_weight=5.0).resolved("simple")
    assert (mine.containment_weight, mine.rel_tol) == (5.0, 1e-4)
    from torchcap.fitting.objectives import get

    costs = {(b, o): get(o).relative_cost(b) for b in ("simple", "mesh") for o in ("paper", "axis", "improved")}
    assert costs == {("simple", "paper"): 1.0, ("simple", "axis"): 1.0, ("simple", "improved"): 0.6,
                     ("mesh", "paper"): 1.0, ("mesh", "axis"): 1.0, ("mesh", "improved"): 0.9}
    with pytest.raises(TorchcapError, match="objective must be one of paper, axis, improved"):
        FitConfig(objective="nope").validate()
    for name in ("containment_weight", "containment_huber_m"):
        with pytest.raises(TorchcapError, match=name):
            FitConfig(**{name: -1.0}).validate()


def test_targets_keep_the_largest_component_unless_asked():
    """A phantom not joined to the body is dropped (the paper's tracker never reaches it)."""
    body, rig = SimpleDummy(), preset("P1+top")
    a, b = body.standing_pose((-1.0, -1.0)), body.standing_pose((1.0, 1.2))
    sil = body.render(torch.stack([a, b]), rig)
    masks = (sil[0] | sil[1])[None]
    hull = carve(masks, rig.batch(), [VoxelGrid.from_bounds(voxel_size=0.05)])[0]
    keep = hull.connected()
    assert 0 < keep.boundary_voxels < hull.boundary_voxels
    one, every = make_targets([hull]), make_targets([hull], connected=False)
    assert int(one.counts[0]) == keep.boundary_voxels and int(every.counts[0]) == hull.boundary_voxels
    assert torch.equal(one.points[0, :keep.boundary_voxels], keep.boundary_centres)
    improved = make_targets([hull], masks, rig.batch(), [0])
    assert torch.equal(improved.points, one.points)


DETERMINISM = """
import hashlib
import torchcap.fitting as F
from torchcap import SimpleDummy
from torchcap.cameras import RigBatch
from torchcap.carving.carve import carve
from torchcap.carving.grid import VoxelGrid
from torchcap.bodies.simple.motions import motion
from torchcap.cameras.presets import preset
body = SimpleDummy()
poses = motion("walk", body)[:1]
hulls = []
for name in ("P1+top", "P1"):
    rig = preset(name)
    hulls += carve(body.render(poses, rig), RigBatch.stack([rig]),
                   [VoxelGrid.from_bounds(voxel_size=v) for v in (0.05, 0.02)])
targets = F.make_targets(hulls)
start = F.initial_posture(body, targets, 0.0)
result = F.fit(body, start, targets, F.FitConfig(max_iterations_first=150, max_iterations=40), first=True)
print(hashlib.sha1(result.poses.numpy().tobytes()).hexdigest())
"""


def test_fit_is_deterministic_across_processes():
    """Two threads, rows of different sizes: without deterministic kernels these hashes differ from run to run."""
    import subprocess
    import sys

    runs = [subprocess.run([sys.executable, "-c", DETERMINISM], capture_output=True, text=True, check=True).stdout
            for _ in range(3)]
    assert runs[0] == runs[1] == runs[2] and len(runs[0].strip()) == 40


@pytest.mark.parametrize("body_name", ["simple", "mesh"])
def test_linear_projection_of_samples_equals_project(body_name):
    """Without lens distortion the containment term maps each segment's samples to pixels with one matrix per
    (row, camera, segment); it must agree with posing the samples and calling project(), and the containment
    value with either path."""
    from torchcap.bodies import make

    body = make(body_name)
    gen = torch.Generator().manual_seed(11)
    rows = 3
    poses = body.clamp(body.standing_pose()[None].repeat(rows, 1)
                       + 0.6 * (torch.rand(rows, 32, generator=gen, dtype=torch.float64) - 0.5))
    rig = preset("P1+top")
    masks = body.render(poses[:1], rig)
    hull = carve(masks, RigBatch.stack([rig]), [VoxelGrid.from_bounds(voxel_size=0.05)])[0]
    targets = make_targets([hull] * rows, masks, rig.batch(), [0] * rows)
    for dtype in (torch.float64, torch.float32):
        objective = frame_loss(body, targets, FitConfig(objective="improved", dtype=dtype))
        assert objective.linear_cameras
        sk = body(poses.to(dtype))
        fast, slow = objective._sample_pixels(sk), objective._sample_pixels_reference(sk)
        tol = 1e-9 if dtype == torch.float64 else 2e-3  # pixels (float32 rounds 1e-7 of ~600)
        for a, b in zip(fast, slow):
            assert torch.allclose(a, b, rtol=0, atol=tol)
        value = objective._containment(sk)
        objective.linear_cameras = False
        assert torch.allclose(value, objective._containment(sk), rtol=1e-4 if dtype == torch.float32 else 1e-10)


def _containment_reference(objective, poses, tau, band=0.0):
    """The containment term point by point: pose each sample, project it, read the distance map bilinearly
    (a point off the image: at the nearest border pixel, plus its distance to the image), less the tolerated
    ``band`` (pixels, never below 0), metres at its depth, squared or, beyond ``tau`` (if not 0), Huber-linear;
    the mean over samples and cameras of each row."""
    body, rigs = objective.body, objective.rigs
    sk = body(poses)
    out = []
    for b in range(poses.shape[0]):
        pts = (torch.einsum("jck,jmk->jmc", sk.frames[b], objective.samples) + sk.starts[b, :, None]).reshape(-1, 3)
        total, n = 0.0, 0
        for c in range(rigs.K.shape[1]):
            uv, depth = project(pts[None], rigs.index(torch.tensor([b])))
            dmap = objective.maps_rows[b, c]
            h, w = dmap.shape
            for (u, v), z in zip(uv[0, c].tolist(), depth[0, c].tolist()):
                cu, cv = min(max(u, 0.0), w - 1.0), min(max(v, 0.0), h - 1.0)
                u0, v0 = min(int(cu), w - 2), min(int(cv), h - 2)
                fu, fv = cu - u0, cv - v0
                px = ((1 - fu) * (1 - fv) * dmap[v0, u0] + fu * (1 - fv) * dmap[v0, u0 + 1]
                      + (1 - fu) * fv * dmap[v0 + 1, u0] + fu * fv * dmap[v0 + 1, u0 + 1]).item()
                px += math.hypot(u - cu, v - cv)
                px = max(px - band, 0.0)
                m = px * max(z, 1e-3) / rigs.K[b, c, 0, 0].item()
                total += m * m if tau == 0 or m <= tau else tau * (2 * m - tau)
                n += 1
        out.append(total / n)
    return torch.tensor(out, dtype=torch.float64)


@pytest.mark.parametrize("tau, band", [(0.0, 0.0), (0.01, 0.0), (0.0, 2.5), (0.01, 1.0)])
def test_containment_term_against_pointwise_reference(tau, band):
    """The improved objective's containment term (plain squares, with its Huber threshold, with a tolerance band)
    equals the point-by-point definition on postures whose limbs stick out of the silhouettes, with finite
    gradients."""
    body, rig = SimpleDummy(), preset("P1+top")
    gen = torch.Generator().manual_seed(3)
    truth = body.standing_pose()[None]
    poses = body.clamp(truth.repeat(2, 1) + 0.5 * (torch.rand(2, 32, generator=gen, dtype=torch.float64) - 0.5))
    poses[1, 0] += 0.3  # the whole body moved 0.3 m off its silhouettes
    masks = body.render(truth, rig)
    hull = carve(masks, RigBatch.stack([rig]), [VoxelGrid.from_bounds(voxel_size=0.05)])[0]
    targets = make_targets([hull] * 2, masks, rig.batch(), [0, 0])
    objective = frame_loss(body, targets, FitConfig(objective="improved", containment_huber_m=tau,
                                                    containment_band_px=band, samples_per_segment=8,
                                                    dtype=torch.float64))
    value = objective._containment(body(poses))
    expected = _containment_reference(objective, poses, tau, band)
    assert (expected > 0).all()
    assert torch.allclose(value, expected, rtol=1e-9, atol=1e-15)
    if tau:  # points beyond the threshold were reached, and pay less than their squares
        assert (value < _containment_reference(objective, poses, 0.0, band)).all()
    if band:  # the band forgives
        assert (value < _containment_reference(objective, poses, tau, 0.0)).all()
    p = poses.clone().requires_grad_(True)
    objective._containment(body(p)).sum().backward()
    assert torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0


def test_surface_samples_of_a_thinner_body_are_quiet(caplog):
    """trimesh's even sampler warns when it keeps fewer points than asked; the fit asks for four times what it
    keeps, so :func:`torchcap.bodies.simple.meshes.even_surface_samples` holds that warning back and returns the
    same points."""
    import logging

    import numpy as np
    import trimesh

    from torchcap.bodies.simple.meshes import even_surface_samples

    box = trimesh.creation.box((0.1, 0.2, 0.3))
    with caplog.at_level(logging.WARNING, logger="trimesh"):
        raw, _ = trimesh.sample.sample_surface_even(box, 10, seed=0)
    assert len(raw) < 10 and "only got" in caplog.text  # the case is real
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="trimesh"):
        quiet = even_surface_samples(box, 10, seed=0)
    assert np.array_equal(quiet, raw) and caplog.text == ""
    body = SimpleDummy()
    with torch.no_grad():
        body.radii[1:] *= 0.8  # a segment of this body keeps 190 of the 192 points asked for
    with caplog.at_level(logging.WARNING, logger="trimesh"):
        samples = body.surface_samples(48)
    assert caplog.text == ""
    assert samples.shape == (14, 48, 3) and torch.isfinite(samples).all()
    with caplog.at_level(logging.WARNING, logger="trimesh"):
        logging.getLogger(trimesh.sample.__name__).warning("only got 1/2 samples!")  # the filter was removed
    assert "only got 1/2" in caplog.text
