"""The diagnostic scripts in ``diagnostics/``: each imports against the current API, answers ``--help``, and runs end
to end through its ``main(argv)`` on a tiny case (a few frames, coarse voxels, short fits; their full runs take
minutes and are quoted in ``docs/``)."""

import importlib.util
import re
import runpy
import statistics
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from torchcap import RigBatch, SimpleDummy
from torchcap.bodies.simple.motions import motion
from torchcap.bodies.simple.silhouettes import render
from torchcap.cameras.presets import STUDIO_BOUNDS, preset, sees_box
from torchcap.carving.carve import carve
from torchcap.carving.grid import VoxelGrid
from torchcap.fitting import FitConfig, capture, fit, make_targets
from torchcap.metrics import posture_error

DIAGNOSTICS = Path(__file__).resolve().parents[1] / "diagnostics"
SCRIPTS = sorted(p.name for p in DIAGNOSTICS.glob("*.py") if not p.name.startswith("_"))  # _args.py: shared pieces
sys.path.insert(0, str(DIAGNOSTICS))  # the scripts import their sibling _args, as when run from the folder


def load(name: str):
    spec = importlib.util.spec_from_file_location(f"diagnostics_{Path(name).stem}", DIAGNOSTICS / name)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def table_rows(text: str) -> list[list[str]]:
    rows = [line.strip("|").split("|") for line in text.splitlines() if line.startswith("| ")]
    return [[cell.strip() for cell in row] for row in rows[2:]]  # without the header and its rule


def test_every_script_is_here():
    assert SCRIPTS == ["bias_dense_rig.py", "exact_voxelization.py", "fit_from_truth.py", "lattice_offsets.py",
                       "limb_widths.py", "open3d_side_by_side.py", "rig_stability.py", "weights_floor.py",
                       "weights_sweep.py"]


@pytest.mark.parametrize("name", SCRIPTS)
def test_script_imports_and_answers_help(name, monkeypatch, capsys):
    """Run as ``python diagnostics/NAME --help`` is (its ``__main__`` block, without a subprocess)."""
    assert callable(load(name).main)
    monkeypatch.setattr(sys, "argv", [str(DIAGNOSTICS / name), "--help"])
    with pytest.raises(SystemExit) as exit_:
        runpy.run_path(str(DIAGNOSTICS / name), run_name="__main__")
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: ") and f"python diagnostics/{name}" in out  # the docstring says how to run it


def test_rig_stability_moves_every_camera_by_the_shift_and_tabulates(capsys):
    script = load("rig_stability.py")
    rig = preset("TRI")
    shifted = script.moved(rig, 0.01, torch.Generator().manual_seed(0))
    centre = lambda r: -torch.einsum("cji,cj->ci", r.R, r.t)  # noqa: E731
    assert torch.allclose((centre(shifted) - centre(rig)).norm(dim=-1), torch.full((3,), 0.01, dtype=torch.float64))
    assert torch.equal(shifted.R, rig.R) and torch.equal(shifted.K, rig.K)
    out = script.main(["--rigs", "TRI", "--perturbations", "2", "--voxel-mm", "100", "--frames", "0:2",
                       "--objectives", "paper", "--tracking", "paper", "--optimiser", "lm"])
    rows = table_rows(capsys.readouterr().out)
    assert [row[:4] for row in rows] == [["TRI", "paper", "lm", "paper"]] and len(out["TRI", "paper", "paper"]) == 3
    means = out["TRI", "paper", "paper"]
    assert rows[0][6] == f"{max(means[1:]) - min(means[1:]):.2f}"


def test_limb_widths_runs(capsys):
    load("limb_widths.py").main(["--frames", "0:2", "--scales", "0.8", "1", "--rigs", "P1+top", "--voxels-mm", "100"])
    rows = table_rows(capsys.readouterr().out)
    assert [row[:3] for row in rows] == [["x0.8", "P1+top", "100"], ["x1", "P1+top", "100"]]
    assert all(re.fullmatch(r"\d+\.\d\d / \d+\.\d\d", row[3]) for row in rows)
    assert rows[0][3] != rows[1][3]  # another body, other hulls, another fit


def test_lattice_offsets_reports_the_spread_of_its_lattices(capsys):
    script = load("lattice_offsets.py")
    offsets = script.offsets(2)
    assert offsets[0] == (0.0, 0.0, 0.0) and len(offsets) == 3
    assert all(0.0 <= f < 1.0 for row in offsets[1:] for f in row) and offsets == script.offsets(2)  # seeded
    assert script.offsets(2, seed=1) != offsets
    for fraction in offsets:
        corner = [b - f * 0.05 for b, f in zip(STUDIO_BOUNDS[:3], fraction, strict=True)]
        assert script.shifted_grid(fraction, 0.05).origin == pytest.approx(corner, abs=1e-12)
    # the columns, checked by hand: the fixed lattice's error, then the mean, min and max of the shifted ones'
    assert (script.table_row("P1", 35, [12.0, 10.0, 14.0, 12.5], {"mean": 11.91})
            == "| P1 | 35 | 12.00 | 12.17, 10.00, 14.00 | 11.91 |")

    errors = script.main(["--frames", "0:2", "--rigs", "P1+top", "--voxels-mm", "50", "--shifts", "2"])
    out = capsys.readouterr().out
    assert "| 2 shifted lattices: mean, min, max |" in out
    (row,) = table_rows(out)
    (runs,) = errors.values()
    assert len({f"{e:.2f}" for e in runs}) == 3  # the lattices' errors differ, so using the wrong ones would show
    assert row == ["P1+top", "50", f"{runs[0]:.2f}",
                   f"{statistics.mean(runs[1:]):.2f}, {min(runs[1:]):.2f}, {max(runs[1:]):.2f}", "10.26"]  # Table 1
    # the first run is the fixed lattice's, tracked here without the script
    body = SimpleDummy()
    walk, rig = motion("walk", body)[:2], preset("P1+top")
    hulls = carve(render(body, walk, rig), RigBatch.stack([rig] * 2), [VoxelGrid.from_bounds(voxel_size=0.05)])
    result = capture(body, (make_targets([h]) for h in hulls), 0.0, FitConfig(objective="paper"))
    assert float(posture_error(body, walk, result.poses[:, 0]).mean()) == runs[0]


def floors_from_truth(body, walk, rig, frames, voxel_mm, iterations, segment_weights):
    """The posture error (mm, mean) of fitting ``walk[frames]`` from the truth, as a function of the group
    weights: written out here, without the script's search."""
    hulls = carve(render(body, walk, rig), RigBatch.stack([rig] * len(walk)),
                  [VoxelGrid.from_bounds(voxel_size=voxel_mm / 1000)])
    targets = make_targets([hulls[f] for f in frames])

    def floor(group_weights):
        config = FitConfig(objective="paper", weights=segment_weights(group_weights), max_iterations=iterations,
                           rel_tol=1e-5, patience=30)
        return float(posture_error(body, walk[frames], fit(body, walk[frames], targets, config).poses).mean())
    return floor


def test_weights_floor_reports_the_floor_of_the_weights_it_found(capsys):
    script = load("weights_floor.py")
    body = SimpleDummy()
    uniform = [1.0] * len(script.GROUPS)
    assert len(script.segment_weights(uniform)) == body.n_segments
    best, best_floor = script.main(["--frames", "0:3", "--every", "2", "--steps", "2", "--floor-voxel-mm", "50",
                                    "--track-voxels-mm", "100", "--max-iterations", "20"])
    out = capsys.readouterr().out
    printed_uniform = re.search(r"uniform weights: the minimum lies (\d+\.\d\d) mm .*frames 0, 2\)", out).group(1)
    lowest = re.search(r"lowest floor found: (.*): (\d+\.\d\d) mm", out)
    assert lowest.group(1) == ", ".join(f"{n} {w:.3g}" for n, w in zip(script.GROUPS, best, strict=True))
    assert lowest.group(2) == f"{best_floor:.2f}"
    assert [row[0] for row in table_rows(out)] == ["uniform", "lowest floor"]

    # the floors recomputed from the truth: the search reports the floor of the weights it returns, and kept a
    # change (so returning other weights than the best would show), one that lowered the floor by 0.02 mm or more
    floor = floors_from_truth(body, motion("walk", body)[:3], preset("P1+top"), [0, 2], 50, 20, script.segment_weights)
    assert best != uniform
    assert floor(best) == best_floor
    uniform_floor = floor(uniform)
    assert f"{uniform_floor:.2f}" == printed_uniform and best_floor <= uniform_floor - 0.02


def test_search_keeps_the_first_change_that_lowers_the_floor_enough():
    script = load("weights_floor.py")
    target = [1.0, 1.0, 2.0, 1.0, 1.0, 1.0, 0.5, 1.0]  # a floor (its distance from these weights) with one minimum

    def floor(weights):
        return sum(abs(np.log2(w / t)) for w, t in zip(weights, target, strict=True))

    kept = []
    best, value = script.search(floor, [1.0] * 8, floor([1.0] * 8), [2.0, 2.0], 0.5,
                                lambda name, factor, v: kept.append((name, factor)))
    assert best == target and value == 0.0 == floor(best)
    assert kept == [("shoulders", 2.0), ("thighs", 0.5)]
    assert script.search(floor, [1.0] * 8, floor([1.0] * 8), [2.0], 1.5) == ([1.0] * 8, 2.0)  # gains too small


def dense_body_hull(body, pose, grid):
    """Reference for ``exact_voxelization.body_hull``: every vertex of the whole lattice classified, then every
    voxel by the carver's reference rule (:func:`torchcap.carving.carve.hull_from_vertices`)."""
    from torchcap.bodies.simple.distances import segment_sdf
    from torchcap.carving.carve import hull_from_vertices

    idx = torch.stack(torch.meshgrid(*(torch.arange(n + 1) for n in grid.shape), indexing="ij"), -1).reshape(-1, 3)
    sdf = segment_sdf(body, body(pose[None]), grid.vertices(idx)[None])[0]
    return hull_from_vertices((sdf <= 0).any(-1).reshape(*(n + 1 for n in grid.shape)), grid)


def lattice_order(centres: torch.Tensor) -> torch.Tensor:
    """A permutation sorting ``(N, 3)`` centres by x, then y, then z (rounded to 0.1 mm)."""
    key = (centres * 1e4).round().long()
    return torch.argsort(key @ torch.tensor([10**10, 10**5, 1]))


@pytest.mark.parametrize("voxel_mm, frame", [(100, 0), (70, 11), (120, 30)])
def test_body_hull_matches_dense_reference(voxel_mm, frame):
    script = load("exact_voxelization.py")
    body = SimpleDummy()
    pose = motion("walk", body)[frame]
    # a lattice whose corner is not a round number, so the cut-out box must keep the lattice exactly
    grid = VoxelGrid.from_bounds((-2.013, -1.987, -0.031, 2.0, 2.0, 2.2), voxel_size=voxel_mm / 1000)
    hull = script.body_hull(body, pose, grid)
    dense = dense_body_hull(body, pose, grid)
    centres = dense.boundary_centres
    assert hull.boundary_voxels == len(centres) > 0
    mine, theirs = lattice_order(hull.boundary_centres), lattice_order(centres)
    torch.testing.assert_close(hull.boundary_centres[mine], centres[theirs], rtol=0, atol=1e-9)
    assert torch.equal(hull.boundary_codes[mine], dense.boundary_codes[theirs])
    assert hull.inner_voxels == dense.inner_voxels


def test_exact_voxelization_runs(capsys):
    load("exact_voxelization.py").main(["--frames", "0:2", "--voxels-mm", "100", "--max-iterations", "30"])
    out = capsys.readouterr().out
    assert "from the truth, every 6th frame" in out
    rows = table_rows(out)
    assert [row[:2] for row in rows] == [["100", "the body itself"], ["100", "P1+top"]] and rows[0][7] == "-"
    body_ratio, hull_ratio = float(rows[0][2]), float(rows[1][2])
    assert 0.8 < body_ratio < 1.3 and hull_ratio > body_ratio  # the visual hull holds more than the body
    assert all(re.fullmatch(r"\d+\.\d\d / \d+\.\d\d \(arms \d+\.\d, legs \d+\.\d\)", cell) for row in rows
               for cell in row[3:6])
    assert all(re.fullmatch(r"\d+\.\d\d\d", row[6]) for row in rows)


def test_fit_from_truth_runs(capsys):
    load("fit_from_truth.py").main(["--frames", "0:3", "--every", "2", "--voxels-mm", "100", "--max-iterations", "20"])
    out = capsys.readouterr().out
    assert "frames 0, 2 |" in out
    rows = table_rows(out)
    assert [row[:2] for row in rows] == [["100", "paper"], ["100", "improved"]]
    assert all(re.fullmatch(r"\d+\.\d, \d+\.\d", row[2]) and re.fullmatch(r"\d+\.\d", row[3]) for row in rows)


def test_bias_dense_rig_runs(capsys):
    script = load("bias_dense_rig.py")
    ring = script.dense_rig(6, radius=3.0)
    assert len(ring) == 7 and bool(sees_box(ring).all())  # six on the ring and the overhead one, all see the studio
    script.main(["--frames", "0:3", "--every", "2", "--voxels-mm", "100", "--ring-cameras", "6", "--hires-px", "600",
                 "--hires-voxels-mm", "100", "--max-iterations", "20"])
    rows = table_rows(capsys.readouterr().out)
    assert [row[:2] for row in rows] == [["P1+top", "100"], ["ring of 6 + top", "100"], ["P1+top, 600 x 600", "100"]]
    assert all(re.fullmatch(r"\d+\.\d, \d+\.\d", row[4]) for row in rows)


def test_weights_sweep_writes_its_table(tmp_path, capsys):
    script = load("weights_sweep.py")
    body = SimpleDummy()
    assert all(len(w) == body.n_segments for w in script.candidates(body).values())
    out = tmp_path / "weights.md"
    script.main(["--out", str(out), "--frames", "0:2", "--voxels-mm", "100", "--candidates", "uniform", "1/radius"])
    printed = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| ")]
    text = out.read_text()
    assert [row[:2] for row in table_rows(text)] == [["uniform", "100"], ["1/radius", "100"]]
    assert all(line in text for line in printed) and len(printed) == 2
    assert "tracking 2 frames" in text and "--candidates uniform 1/radius" in text
    # the weights the fit uses by default: uniform, one per segment
    assert text.splitlines()[-1].endswith("): " + ", ".join(["1"] * body.n_segments))


def render_layout(out: Path) -> Path:
    """Frame 0 of the walk in P1+top, written by ``torchcap render`` (the layout the Open3D script reads)."""
    from torchcap.cli import main as torchcap_main

    assert torchcap_main(["render", "--motion", "walk", "--rig", "P1+top", "--out", str(out), "--frames", "0:1"]) == 0
    return out


def test_open3d_side_by_side_reads_the_cameras_torchcap_wrote(tmp_path):
    from torchcap.cameras.calibration import read_calibration

    layout = render_layout(tmp_path)
    rig = read_calibration(layout / "calibration.toml")
    cams = {cam["name"]: cam for cam in load("open3d_side_by_side.py").cameras(layout)}
    assert sorted(cams) == sorted(rig.names)
    for i, name in enumerate(rig.names):
        cam = cams[name]
        np.testing.assert_allclose(cam["extrinsic"][:3, :3], rig.R[i].numpy(), atol=1e-9)
        np.testing.assert_allclose(cam["extrinsic"][:3, 3], rig.t[i].numpy(), atol=1e-12)
        np.testing.assert_allclose(cam["K"], rig.K[i].numpy())
        assert cam["size"] == tuple(rig.sizes[i].tolist())
        assert (layout / "masks" / name / "000000.png").is_file()  # the mask the script reads for frame 0


def test_open3d_side_by_side_runs(tmp_path, capsys):
    pytest.importorskip("open3d")
    load("open3d_side_by_side.py").main([str(render_layout(tmp_path)), "--voxels-mm", "100", "--repeats", "1"])
    (row,) = table_rows(capsys.readouterr().out)
    assert row[0] == "100" and int(row[2]) > 0
