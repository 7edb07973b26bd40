"""The mesh dummy as a first-class body: its objective (hand-checked D, finite gradients), a fit on a carved hull,
batched rendering, and the commands and sweeps with ``body = "mesh"``."""

import numpy as np
import pandas as pd
import pytest
import torch

from torchcap import MeshDummy
from torchcap.bodies import parameter_names, segment_names
from torchcap.bodies.mesh.model import vertex_error
from torchcap.bodies.mesh.motions import motion
from torchcap.bodies.mesh.render import render_mesh_camera
from torchcap.cameras import RigBatch
from torchcap.cameras.presets import preset
from torchcap.carving.carve import carve
from torchcap.carving.grid import VoxelGrid
from torchcap.cli import main
from torchcap.errors import TorchcapError
from torchcap.fitting import FitConfig, FitTargets, fit, frame_loss, initial_posture, make_targets
from torchcap.io import read_poses
from torchcap.sweep import RESULT_COLUMNS, result_columns, run


@pytest.fixture(scope="module")
def dummy():
    return MeshDummy()


def _targets(points):
    points = torch.as_tensor(points, dtype=torch.float64)[None]
    return FitTargets(points, torch.ones(points.shape[:2], dtype=torch.bool))


def test_paper_D_hand_checked_under_the_soles(dummy):
    """Centres 1 cm below the flat soles of the standing dummy: each is 1 cm from the foot's patch, so
    D = n (0.01 m)^2 with unit weights, and 2 n (0.01)^2 with the feet weighted 2."""
    xs = torch.linspace(-0.03, 0.19, 6, dtype=torch.float64)
    pts = [[x, y, -0.01] for x in xs.tolist() for y in (-0.095, 0.095)]
    stand = dummy.standing_pose()[None]
    for weight in (1.0, 2.0):
        weights = (1.0,) * 13 + (weight, weight)
        objective = frame_loss(dummy, _targets(pts), FitConfig(weights=weights, dtype=torch.float64).resolved())
        assert float(objective.paper_D(stand)[0]) == pytest.approx(weight * len(pts) * 1e-4, rel=1e-9)
        closest = objective.surface.closest(dummy(stand), exact=True)
        assert set(closest.segment.tolist()) == {13, 14} and bool(closest.outside.all())


def test_mesh_objective_gradients_are_finite_on_the_surface(dummy):
    """Centres exactly on vertices, edges and faces of the posed surface, every objective, two postures
    (the standing one has all angles exactly 0)."""
    gen = torch.Generator().manual_seed(1)
    tri = dummy.posed_patches(dummy.standing_pose()[None])[0]
    picks = torch.randint(0, tri.shape[0], (300,), generator=gen)
    on_surface = torch.cat([tri[picks[:100], 0], 0.5 * (tri[picks[100:200], 0] + tri[picks[200:], 1]),
                            tri[picks[200:]].mean(1)])
    masks = dummy.render(dummy.standing_pose()[None], preset("P1+top"))
    rigs = RigBatch.stack([preset("P1+top")])
    for objective in ("paper", "axis", "improved"):
        targets = _targets(on_surface)
        if objective == "improved":
            from torchcap.fitting import silhouette_distance_maps

            targets = FitTargets(targets.points, targets.valid, silhouette_distance_maps(masks),
                                 torch.zeros(1, dtype=torch.long), rigs)
        obj = frame_loss(dummy, targets, FitConfig(objective=objective).resolved())
        for pose in (dummy.standing_pose()[None], dummy.standing_pose()[None] + 0.05):
            p = pose.float().clone().requires_grad_(True)
            obj(p).sum().backward()
            assert torch.isfinite(p.grad).all(), objective


@pytest.fixture(scope="module")
def carved(dummy):
    poses = motion("walk", dummy)[[0, 1]]
    rig = preset("P1+top")
    masks = dummy.render(poses, rig)
    hulls = carve(masks, RigBatch.stack([rig, rig]), [VoxelGrid.from_bounds(voxel_size=0.035)])
    return poses, rig, masks, hulls


def test_batched_render_equals_one_frame_at_a_time(dummy, carved):
    poses, rig, masks, _ = carved
    for c in (0, 4):
        for t in range(2):
            single = render_mesh_camera(dummy.vertices(poses[t:t + 1]), dummy.faces, rig, c)[0]
            assert torch.equal(masks[t, c], single)


@pytest.mark.parametrize("max_tests", [4_000_000, 5_000])
def test_bounding_box_pass_equals_tile_pass(dummy, max_tests):
    """Without distortion triangles test their own bounding boxes; in any chunking that is the tile pass."""
    poses = motion("run", dummy)[[0, 9, 17]]
    vertices = dummy.vertices(poses)
    rig = preset("P1+top")
    for c in (1, 4):
        boxes = render_mesh_camera(vertices, dummy.faces, rig, c, max_tests=max_tests)
        tiles = render_mesh_camera(vertices, dummy.faces, rig, c, tiles_only=True)
        assert boxes.any() and torch.equal(boxes, tiles)


def _first_frame_targets(carved, objective):
    """The walk's first frame as fit targets (with its silhouettes for the improved objective)."""
    poses, rig, masks, hulls = carved
    if objective == "improved":
        return make_targets(hulls[:1], masks[:1], RigBatch.stack([rig]), [0])
    return make_targets(hulls[:1])


@pytest.mark.parametrize("objective", ["paper", "improved"])
def test_fit_recovers_the_first_walk_frame(dummy, carved, objective):
    """From the standing posture at the hull's centroid, the first frame's vertex error ends within 2.5 cm."""
    poses = carved[0]
    targets = _first_frame_targets(carved, objective)
    start = initial_posture(dummy, targets, float(poses[0, 3]))
    result = fit(dummy, start, targets, FitConfig(objective=objective), first=True)
    error = float(vertex_error(dummy, poses[:1], result.poses)[0])
    assert error < 25.0, error
    assert float(vertex_error(dummy, poses[:1], start)[0]) > 2 * error


MESH_SWEEP = """
title = "mesh"
body = "mesh"
motions = ["walk"]
rigs = ["P1+top"]
voxel_mm = [45]
frames = "0:2"
[fit]
objective = ["paper", "improved"]
max_iterations = 30
max_iterations_first = 150
"""


def test_sweep_with_the_mesh_body(tmp_path):
    config = tmp_path / "mesh.toml"
    config.write_text(MESH_SWEEP)
    table = run(config, tmp_path / "out")
    results = pd.read_csv(tmp_path / "out" / "results.csv")
    assert list(results.columns) == result_columns("mesh") == RESULT_COLUMNS + ["vertex_error_mm"]
    assert len(results) == 4 and results["vertex_error_mm"].between(0.5, 80).all()
    assert (results["volume_ratio"] > 1).all()
    parts = pd.read_csv(tmp_path / "out" / "parts.csv")
    assert list(parts.columns[9:]) == list(segment_names("mesh"))
    poses = pd.read_csv(tmp_path / "out" / "poses.csv")
    assert list(poses.columns[9:]) == parameter_names("mesh")
    assert np.isfinite(table["vertex_error_mm"]).all()
    from torchcap.report import write_report

    report = write_report(tmp_path / "out").read_text()
    assert "Vertex error (mm)" in report and "right foot" in report


def test_mesh_sweep_config_checks_weights_per_body(tmp_path, capsys):
    config = tmp_path / "bad.toml"
    config.write_text(MESH_SWEEP + "weights = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]\n")
    assert main(["sweep", str(config), "--out", str(tmp_path / "o")]) == 2
    assert "fit.weights" in capsys.readouterr().err


def test_render_capture_and_mesh_commands(tmp_path, capsys, dummy):
    out = tmp_path / "walk"
    assert main(["render", "--body", "mesh", "--motion", "walk", "--rig", "P1+top", "--frames", "0:2",
                 "--out", str(out)]) == 0
    assert "mesh body" in capsys.readouterr().out
    frames, truth = read_poses(out / "poses.csv")
    assert frames == [0, 1] and torch.allclose(truth, motion("walk", dummy)[:2], atol=1e-8)
    fitted = tmp_path / "fit.csv"
    assert main(["capture", "--body", "mesh", "--calib", str(out / "calibration.toml"), "--masks", str(out / "masks"),
                 "--voxel", "45", "--heading", "0", "--out", str(fitted), "--quiet"]) == 0
    capsys.readouterr()
    frames, poses = read_poses(fitted, body="mesh")
    assert frames == [0, 1]
    assert float(vertex_error(dummy, truth, poses).max()) < 40.0
    ply = tmp_path / "mesh.ply"
    assert main(["mesh", "--body", "mesh", "--motion", "run", "--frame", "3", "--out", str(ply)]) == 0
    import trimesh

    mesh = trimesh.load(ply, process=False)
    assert len(mesh.faces) == len(dummy.faces) and mesh.is_watertight
    with pytest.raises(TorchcapError, match="posture parameters of the simple body"):
        read_poses(fitted, body="simple")


def test_subset_keeps_each_centres_triangle(dummy):
    """When rows stop, the running rows' objective keeps their centres' triangles and search schedule."""
    gen = torch.Generator().manual_seed(2)
    tri = dummy.posed_patches(dummy.standing_pose()[None])[0]
    pts = tri[torch.randint(0, tri.shape[0], (40,), generator=gen)].mean(1) + 0.01
    points = torch.stack([pts[:20], pts[20:]])
    targets = FitTargets(points, torch.ones(2, 20, dtype=torch.bool))
    objective = frame_loss(dummy, targets, FitConfig().resolved("mesh"))
    poses = dummy.standing_pose()[None].repeat(2, 1).float()
    full = objective(poses)
    part = objective.subset(torch.tensor([1]))
    assert (torch.equal(part.surface._face, objective.surface._face[20:])
            and part.surface._calls == objective.surface._calls)
    assert torch.allclose(part(poses[1:]), full[1:])


def test_mesh_report_statistics_against_table_4(tmp_path):
    """Known vertex errors 1..42 for the mesh walk, P1+top, 35 mm: Table 4 beside them (it gives no variance)."""
    from torchcap.report import write_report
    from torchcap.sweep import Store, parse_config, plan

    out = tmp_path / "hand"
    config = parse_config({"body": "mesh", "motions": ["walk"], "rigs": ["P1+top"], "voxel_mm": [35]})
    store = Store(out, config)
    store.open()
    frame = np.arange(42)
    table = pd.DataFrame({"motion": "walk", "rig": "P1+top", "n_cameras": 5, "voxel_mm": 35.0, "objective": "paper",
                          "frame": frame, "volume_ratio": 1.2, "posture_error_mm": 5.0, "vertex_error_mm": frame + 1.0,
                          "objective_D": 0.5, "iterations": 50, "inner_voxels": 200, "boundary_voxels": 900,
                          "hull_volume_m3": 0.072, "true_volume_m3": 0.06, "render_ms": 40.0, "carve_ms": 4.0,
                          "fit_ms": 100.0})
    for name in segment_names("mesh"):
        table[name] = 10.0
    truth = motion("walk", MeshDummy()).numpy()
    for k, name in enumerate(parameter_names("mesh")):
        table[name] = truth[:, k]
    store.save(plan(config)[0], "paper", table)
    text = write_report(out).read_text()
    assert "Vertex error (mm) over 42 frames; in brackets the paper's published value (Table 4)." in text
    assert "| Mean | 21.50 (16.31) |" in text and "| Maximum | 42.00 (23.25) |" in text
    assert "| Variance | 146.92 |" in text
    assert "| posture error (axes), mean | 5.00 |" in text
    assert "5.19 mm worse than the paper's mean" in text


def test_between_searches_the_objective_is_an_upper_bound(dummy):
    """Between exact searches a centre keeps its segment and triangle: the objective is at least the exact one
    (a fresh objective, which searches at its first call), and a call with ``exact`` equals that."""
    gen = torch.Generator().manual_seed(3)
    tri = dummy.posed_patches(dummy.standing_pose()[None])[0]
    pts = tri[torch.randint(0, tri.shape[0], (300,), generator=gen)].mean(1)
    pts = pts + 0.02 * torch.randn(300, 3, generator=gen, dtype=torch.float64)
    targets = FitTargets(pts[None], torch.ones(1, 300, dtype=torch.bool))
    config = FitConfig().resolved("mesh")
    running = frame_loss(dummy, targets, config)
    start = dummy.standing_pose()[None].float()
    running(start)  # searches
    moved = start.clone()
    moved[0, 3:] += 0.04 * torch.randn(29, generator=gen).float()  # every joint turns by a few degrees
    moved = dummy.clamp(moved.double()).float()
    stale = running(moved)  # the second call: no search
    exact = frame_loss(dummy, targets, config)(moved)
    assert stale.item() >= exact.item() * (1 - 1e-5)
    assert stale.item() > exact.item() * 1.001  # the posture moved enough for some centre's triangle to change
    assert torch.allclose(running(moved, exact=True), exact, rtol=1e-6)


@pytest.mark.parametrize("objective", ["paper", "improved"])
def test_final_evaluation_is_one_exact_search(dummy, carved, objective):
    """:meth:`Objective.final` gives the exact objective and the paper's D of a posture from one search."""
    poses = carved[0]
    targets = _first_frame_targets(carved, objective)
    config = FitConfig(objective=objective).resolved("mesh")
    posture = (poses[:1] + 0.02).float()
    loss, D = frame_loss(dummy, targets, config).final(posture)
    assert torch.allclose(loss, frame_loss(dummy, targets, config)(posture, exact=True))
    assert torch.allclose(D, frame_loss(dummy, targets, config).paper_D(posture))
