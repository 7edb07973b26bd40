"""Subjects of other sizes: the simple dummy's shape, subject specs, the shape estimate and its sweep axes."""

from __future__ import annotations

import pytest
import torch

from torchcap.bodies.shape import HEIGHTS, LENGTH_SPREAD, NOMINAL_HEIGHT, WIDTH_SPREAD, random_shape, subject_shape
from torchcap.bodies.simple.model import SHAPE, SimpleDummy
from torchcap.errors import TorchcapError


def test_the_nominal_shape_is_the_dummy_to_the_last_bit():
    a, b = SimpleDummy(), SimpleDummy(SHAPE.nominal_tensor())
    assert torch.equal(a.lengths, b.lengths) and torch.equal(a.radii, b.radii) and a.trunk == b.trunk
    assert a.standing_root_height == b.standing_root_height
    poses = a.clamp(a.standing_pose()[None] + 0.3 * torch.randn(4, 32, generator=torch.Generator().manual_seed(1),
                                                                 dtype=torch.float64))
    assert torch.equal(a(poses).ends, b(poses).ends) and torch.equal(a.true_volume(poses), b.true_volume(poses))
    assert torch.equal(a.surface_samples(48), b.surface_samples(48))
    assert torch.equal(a.motion("walk"), b.motion("walk"))


def test_height_scales_every_dimension_and_the_motion_stands_on_the_floor():
    body = SimpleDummy.with_height(1.62)
    assert float(SHAPE.stature(body.shape)) == pytest.approx(1.62)
    assert torch.allclose(body.lengths, SimpleDummy().lengths * 1.62 / NOMINAL_HEIGHT)
    walk = body.motion("walk")
    assert float(body.lowest_point(walk).min()) == pytest.approx(0.002, abs=1e-6)  # feet on the floor, as nominal
    assert float(SimpleDummy().motion("walk")[0, 2] - walk[0, 2]) > 0.05  # a shorter subject's hips are lower


def test_random_subjects_spread_as_documented_and_are_reproducible():
    nominal = SHAPE.nominal_tensor()
    is_length = torch.tensor([SHAPE.is_length(n) for n in SHAPE.names])
    heights = []
    for seed in range(60):
        shape = random_shape(SHAPE, seed)
        assert torch.equal(shape, random_shape(SHAPE, seed))
        height = float(SHAPE.stature(shape))
        heights.append(height)
        assert HEIGHTS[0] - 1e-9 <= height <= HEIGHTS[1] + 1e-9
        widths = shape[~is_length] / (nominal[~is_length] * height / NOMINAL_HEIGHT)
        assert float((widths - 1).abs().max()) <= WIDTH_SPREAD + 1e-9
        ratios = shape[is_length] / nominal[is_length]
        # lengths within 10 % of their share of the height: their spread about the common scale
        assert float(ratios.max() / ratios.min()) <= (1 + LENGTH_SPREAD) / (1 - LENGTH_SPREAD) + 1e-9
        SHAPE.check(shape)
    assert max(heights) - min(heights) > 0.3  # the heights do spread
    assert not torch.equal(random_shape(SHAPE, 1), random_shape(SHAPE, 2))


@pytest.mark.parametrize("spec, message", [
    ({"thigh_length": 1.6}, "thigh_length"),
    ({"thigh_length": -0.4}, "thigh_length"),
    ({"forearm_width": 0.5, "forearm_length": 0.2}, "forearm_width"),
    ({"tail_length": 0.3}, "tail_length"),
    ({"height": 1.7, "random": 3}, "not both"),
    ({"random": 1.5}, "random"),
    ({"height": 7.0}, "height"),
    ({"thigh_length": "long"}, "thigh_length"),
    ("giant", "nominal"),
])
def test_bad_subjects_are_refused_naming_the_key(spec, message):
    with pytest.raises(TorchcapError, match=message):
        subject_shape(SHAPE, spec)


def test_explicit_dimensions_after_a_height():
    shape = subject_shape(SHAPE, {"height": 1.70, "thigh_length": 0.45})
    assert float(shape[SHAPE.names.index("thigh_length")]) == 0.45
    assert float(shape[SHAPE.names.index("shank_length")]) == pytest.approx(0.42 * 1.70 / 1.80)


def test_errors_pose_the_fit_on_its_own_body():
    true_body, fitted_body = SimpleDummy(), SimpleDummy.with_height(1.70)
    poses = true_body.motion("walk")[:3]
    assert float(true_body.posture_error(poses, poses).abs().max()) == 0
    assert float(true_body.posture_error(poses, poses, fitted_body).min()) > 10  # same angles, other lengths


def test_a_shape_that_requires_gradients_gives_the_same_values_and_finite_gradients():
    """The estimate's path (autograd through the distances and stretched samples) against the fast one."""
    from torchcap.cameras.presets import preset
    from torchcap.carving.carve import carve
    from torchcap.carving.grid import VoxelGrid
    from torchcap.fitting import FitConfig, make_targets
    from torchcap.fitting.objectives import get

    subject = SimpleDummy(random_shape(SHAPE, 5))
    truth = subject.motion("walk")[:1]
    rig = preset("P1+top")
    masks = subject.render(truth, rig)
    hull = carve(masks, rig.batch(), [VoxelGrid.from_bounds((-2, -2, 0, 2, 2, 2.2), 0.05)])[0]
    targets = make_targets([hull], masks, rig.batch(), [0])
    config = FitConfig(objective="improved").resolved("simple")
    loss = get("improved").loss(subject, targets, config)
    shape = subject.shape.clone().requires_grad_(True)
    poses = truth.float().clone().requires_grad_(True)
    live = loss.with_body(SimpleDummy(shape))
    fast_closest = loss.surface.closest(subject(truth.float()))
    slow_closest = live.surface.closest(live.body(poses))
    assert torch.equal(fast_closest.segment, slow_closest.segment)
    assert torch.allclose(fast_closest.signed, slow_closest.signed.detach(), atol=1e-6)
    # the containment term sees other samples of the same surface (stretched from the nominal's): close, not equal
    fast, slow = loss._containment(subject(truth.float())), live._containment(live.body(poses))
    assert torch.allclose(slow.detach(), fast, rtol=0.15)
    live(poses).sum().backward()
    assert torch.isfinite(shape.grad).all() and torch.isfinite(poses.grad).all() and float(shape.grad.abs().sum()) > 0
    # stretched samples lie on the stretched cylinders (within the sag of the 32-gon the samples are drawn on)
    samples = SimpleDummy(shape).surface_samples(48).detach()
    from torchcap.bodies.simple.distances import cylinder_sdf

    limbs = cylinder_sdf(samples[1:], subject.radii[1:, None], subject.lengths[1:, None])
    assert float(limbs.abs().max()) < 5e-4


def test_spread_frames_picks_distinct_far_apart_frames():
    from torchcap.fitting.shape import spread_frames

    body = SimpleDummy()
    poses = body.motion("gymnastics")
    chosen = spread_frames(body, poses, 5)
    assert len(chosen) == len(set(chosen)) == 5 and chosen == sorted(chosen)
    usable = torch.ones(len(poses), dtype=torch.bool)
    usable[chosen[0]] = False
    assert chosen[0] not in spread_frames(body, poses, 5, usable)


def test_concatenated_targets_keep_each_rows_views():
    from torchcap.cameras.presets import preset
    from torchcap.carving.carve import carve
    from torchcap.carving.grid import VoxelGrid
    from torchcap.fitting import make_targets
    from torchcap.fitting.targets import concat_targets

    body = SimpleDummy()
    truth = body.motion("walk")[:2]
    rigs = [preset("P1+top"), preset("P1")]
    grid = VoxelGrid.from_bounds((-2, -2, 0, 2, 2, 2.2), 0.06)
    parts = []
    for f in range(2):
        masks = torch.cat([body.render(truth[f:f + 1], r)[0][None, :len(r)] for r in rigs[:1]])
        hulls = carve(masks, rigs[0].batch(), [grid])
        parts.append(make_targets(hulls, masks, rigs[0].batch(), [0]))
    both = concat_targets(parts)
    assert both.points.shape[0] == 2 and both.distance_maps.shape[0] == 2 and both.view.tolist() == [0, 1]
    for f in range(2):
        n = int(parts[f].counts[0])
        assert torch.equal(both.points[f, :n], parts[f].points[0, :n]) and int(both.counts[f]) == n
        assert torch.equal(both.distance_maps[f], parts[f].distance_maps[0])


def test_the_shape_estimate_recovers_a_subject_from_its_silhouettes():
    """Two frames of the gymnastics sequence, started from the nominal shape and the true postures: the fit moves
    the dimensions towards the subject's and stays within the anatomical bounds."""
    from torchcap.cameras.presets import preset
    from torchcap.carving.carve import carve
    from torchcap.carving.grid import VoxelGrid
    from torchcap.fitting import FitConfig, make_targets
    from torchcap.fitting.shape import ShapeConfig, fit_shape
    from torchcap.fitting.targets import concat_targets

    true = subject_shape(SHAPE, {"height": 1.70, "thigh_length": 0.44, "upper_arm_width": 0.1})
    subject = SimpleDummy(true)
    poses = subject.motion("gymnastics")[[0, 25]]
    rig = preset("P1+top")
    grid = VoxelGrid.from_bounds((-1.2, -1.2, 0, 1.2, 1.2, 2.0), 0.035)
    parts = []
    for f in range(2):
        masks = subject.render(poses[f:f + 1], rig)
        parts.append(make_targets(carve(masks, rig.batch(), [grid]), masks, rig.batch(), [0]))
    est = fit_shape(SimpleDummy(), concat_targets(parts), poses, FitConfig(objective="improved"),
                    ShapeConfig(iterations=120))
    lo, hi = SHAPE.bounds()
    assert bool((est.shape >= lo).all() and (est.shape <= hi).all())
    nominal_error = (SHAPE.nominal_tensor() - true).abs()
    assert float((est.shape - true).abs().median()) < 0.5 * float(nominal_error.median())
    assert abs(float(SHAPE.stature(est.shape)) - 1.70) < 0.5 * (NOMINAL_HEIGHT - 1.70)  # at least half way there


def _config(tmp_path, text: str):
    from torchcap.sweep.config import load_config

    path = tmp_path / "s.toml"
    path.write_text(text)
    return load_config(path)


SWEEP = """
motions = ["walk"]
rigs = ["P1"]
voxel_mm = [50]
frames = "0:2"
subjects = ["nominal", { height = 1.65 }]
[fit]
objective = ["paper"]
shape = ["nominal", "true", "estimate"]
shape_frames = 2
shape_iterations = 15
"""


def test_sweep_config_subjects_and_shapes(tmp_path):
    from torchcap.sweep.plan import plan, units_of

    config = _config(tmp_path, SWEEP)
    assert [label for label, _ in config.subjects] == ["nominal", "height-1.65"]
    assert config.fits == ("paper", "paper-true", "paper-estimate")
    tasks = plan(config)
    assert {(t.subject, t.objectives) for t in tasks} == {(s, config.fits) for s in ("nominal", "height-1.65")}
    units = units_of(config, tasks)
    # the nominal shape batches every subject; the true one each subject's; an estimate runs alone
    assert sorted((u.objective, len(u.tasks)) for u in units) == [("paper", 2), ("paper-estimate", 1),
                                                                   ("paper-estimate", 1), ("paper-true", 1),
                                                                   ("paper-true", 1)]
    assert config.shape_config().frames == 2 and config.shape_config().iterations == 15


@pytest.mark.parametrize("edit, message", [
    ('subjects = ["nominal", { height = 1.65 }]', None),
    ('subjects = [{ tail_length = 0.3 }]', "tail_length"),
    ('subjects = [{ thigh_length = 1.6 }]', "thigh_length"),
    ('subjects = ["giant"]', "nominal"),
    ('subjects = [{ height = 1.7 }, { height = 1.7 }]', "labelled"),
    ('subjects = []', "subjects"),
    ('subjects = [{ thigh_width = 0.25 }]\nconditions = ["ideal", "coat"]\n[condition.coat]\nclothing_mm = 30',
     "condition coat, subject 'thigh_width-0.25' clothed: thigh_width = 0.28 m is not a human dimension"),
])
def test_bad_subjects_in_a_sweep_are_refused_with_status_2(tmp_path, capsys, edit, message):
    from torchcap.cli import main

    text = SWEEP.replace('subjects = ["nominal", { height = 1.65 }]', edit)
    (tmp_path / "s.toml").write_text(text)
    if message is None:
        _config(tmp_path, text)  # (the valid spelling parses)
        return
    assert main(["sweep", str(tmp_path / "s.toml"), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_shape_options_are_checked(tmp_path):
    with pytest.raises(TorchcapError, match="fit.shape"):
        _config(tmp_path, SWEEP.replace('shape = ["nominal", "true", "estimate"]', 'shape = ["guess"]'))
    with pytest.raises(TorchcapError, match="shape_frames"):
        _config(tmp_path, SWEEP.replace("shape_frames = 2", "shape_frames = 0"))
    with pytest.raises(TorchcapError, match="one size|estimate"):
        _config(tmp_path, SWEEP.replace('motions = ["walk"]', 'body = "mesh"\nmotions = ["walk"]')
                .replace('subjects = ["nominal", { height = 1.65 }]', 'subjects = ["nominal"]'))


def test_a_sweep_over_subjects_and_shapes(tmp_path):
    """Rows carry their subject and shape; the nominal subject's true shape is its nominal fit to the last bit;
    shapes.csv holds the estimates; the report has its section; a rerun finds everything done."""
    import pandas as pd

    from torchcap.report import write_report
    from torchcap.sweep import run

    config = _config(tmp_path, SWEEP)
    out = tmp_path / "out"
    table = run(config, out)
    assert set(zip(table["subject"], table["shape"])) == {(s, h) for s in ("nominal", "height-1.65")
                                                          for h in ("nominal", "true", "estimate")}
    nominal = table[table["subject"] == "nominal"]
    a = nominal[nominal["shape"] == "nominal"]["posture_error_mm"].to_numpy()
    b = nominal[nominal["shape"] == "true"]["posture_error_mm"].to_numpy()
    assert (a == b).all()
    results = pd.read_csv(out / "results.csv", dtype={"shape": str})
    assert {"subject", "shape"} <= set(results.columns) and set(results["shape"]) == {"nominal", "true", "estimate"}
    shapes = pd.read_csv(out / "shapes.csv")
    assert len(shapes) == 2 * len(SHAPE.names) and set(shapes["dimension"]) == set(SHAPE.names)
    small = shapes[shapes["subject"] == "height-1.65"]
    assert small["true_m"].to_numpy() == pytest.approx(SHAPE.nominal_tensor().numpy() * 1.65 / 1.80)
    report = write_report(out, views=False).read_text()
    assert "## Subjects and shapes" in report and "height-1.65" in report and "### Estimated dimensions" in report
    assert run(config, out).shape[0] == table.shape[0]  # a rerun computes nothing new


def test_the_mesh_dummy_takes_a_shape():
    from torchcap.bodies.mesh.model import SHAPE as MESH_SHAPE
    from torchcap.bodies.mesh.model import MeshDummy

    nominal, same = MeshDummy(), MeshDummy(MESH_SHAPE.nominal_tensor())
    pose = nominal.standing_pose()[None]
    assert torch.equal(nominal.vertices(pose), same.vertices(pose)) and torch.equal(nominal.lengths, same.lengths)
    assert torch.equal(nominal.surface_samples(48), same.surface_samples(48))
    small = MeshDummy.with_height(1.62)
    stand = small.standing_pose()[None]
    v = small.vertices(stand)
    assert float(v[0, :, 2].max()) == pytest.approx(1.62, abs=1e-6) and abs(float(v[0, :, 2].min())) < 1e-9
    assert float(small.volume(stand) / nominal.volume(pose)) == pytest.approx((1.62 / 1.80) ** 3)
    # one part longer: its own length changes, the joints below it move, the soles stay on the floor
    thigh = MESH_SHAPE.names.index("thigh_length")
    values = MESH_SHAPE.nominal_tensor()
    values[thigh] = 0.46
    long = MeshDummy(values)
    j = long.segment_names.index("right thigh")
    assert float(long.lengths[j]) == pytest.approx(0.46) and float(long.lengths[j + 2]) == pytest.approx(0.415)
    assert float(long.rest_joints[0, 2] - nominal.rest_joints[0, 2]) == pytest.approx(0.04, abs=1e-3)
    walk = long.motion("walk")
    assert float(long.lowest_point(walk).min()) == pytest.approx(0.002, abs=1e-6)
    # the shaped samples lie on the shaped surface: each is its segment's nominal sample under the same map
    samples = long.surface_samples(48)[j]
    assert float((samples[:, 2] - nominal.surface_samples(48)[j][:, 2] * 0.46 / 0.42).abs().max()) < 1e-9


@pytest.mark.slow
def test_the_shape_benchmark_runs():
    from torchcap.bench import bench_shape

    table = bench_shape(repeats=1, frames=3)
    assert "estimating the shape" in table and "%" in table


def test_capture_estimating_the_shape_of_the_mesh_body_is_refused(tmp_path, capsys):
    from torchcap.cli import main

    layout = tmp_path / "walk"
    assert main(["render", "--motion", "walk", "--rig", "P1", "--out", str(layout), "--frames", "0:1"]) == 0
    capsys.readouterr()
    argv = ["capture", "--calib", str(layout / "calibration.toml"), "--masks", str(layout / "masks"), "--voxel", "60",
            "--heading", "0", "--quiet", "--out", str(tmp_path / "p.csv"), "--estimate-shape", "--body", "mesh"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "estimate" in err and "Traceback" not in err


@pytest.mark.slow
def test_a_mesh_subject_fitted_with_its_true_shape(tmp_path):
    """The mesh dummy's shaped lattices (built once per shape, a minute) serve a true-shape fit, which beats the
    nominal dummy's on a 1.62 m subject."""
    from torchcap.sweep import run

    config = _config(tmp_path, """
body = "mesh"
motions = ["walk"]
rigs = ["P1+top"]
voxel_mm = [50]
frames = "0:2"
subjects = [{ height = 1.62 }]
[fit]
objective = ["paper"]
shape = ["nominal", "true"]
""")
    table = run(config, tmp_path / "out")
    means = table.groupby("shape")["vertex_error_mm"].mean()
    assert means["true"] < means["nominal"]
