"""The scripts in ``sweeps/``: each imports against the current API, and the diagnostics run end to end when cut
down to a few frames (their full runs take minutes and are quoted in the README)."""

import importlib.util
import re
from pathlib import Path

import pytest
import torch

from torchcap.bodies.simple.motions import motion

SWEEPS = Path(__file__).resolve().parents[1] / "sweeps"
NEEDS = {"open3d_side_by_side.py": "open3d"}  # optional packages a script needs


def load(name: str):
    spec = importlib.util.spec_from_file_location(f"sweeps_{Path(name).stem}", SWEEPS / name)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def short_walk(name, body=None):
    return motion(name, body)[:3]


@pytest.mark.parametrize("name", sorted(p.name for p in SWEEPS.glob("*.py")))
def test_script_imports(name):
    if name in NEEDS:
        pytest.importorskip(NEEDS[name])
    assert callable(load(name).main)


def table_rows(text: str) -> list[list[str]]:
    rows = [line.strip("|").split("|") for line in text.splitlines() if line.startswith("| ")]
    return [[cell.strip() for cell in row] for row in rows[2:]]  # without the header and its rule


def test_limb_widths_runs(monkeypatch, capsys):
    script = load("limb_widths.py")
    monkeypatch.setattr(script, "motion", short_walk)
    monkeypatch.setattr(script, "SCALES", (0.8, 1.0))
    monkeypatch.setattr(script, "RIGS", ("P1+top",))
    monkeypatch.setattr(script, "VOXELS_MM", (100,))
    script.main()
    rows = table_rows(capsys.readouterr().out)
    assert [row[:3] for row in rows] == [["x0.8", "P1+top", "100"], ["x1", "P1+top", "100"]]
    assert all(re.fullmatch(r"\d+\.\d\d / \d+\.\d\d", row[3]) for row in rows)
    assert rows[0][3] != rows[1][3]  # another body, other hulls, another fit


def test_lattice_offsets_runs(monkeypatch, capsys):
    script = load("lattice_offsets.py")
    monkeypatch.setattr(script, "motion", short_walk)
    monkeypatch.setattr(script, "RIGS", ("P1+top",))
    monkeypatch.setattr(script, "VOXELS_MM", (50,))
    monkeypatch.setattr(script, "N_RANDOM", 2)
    offsets = script.offsets()
    assert offsets[0] == (0.0, 0.0, 0.0) and len(offsets) == 3
    assert all(0.0 <= f < 1.0 for row in offsets[1:] for f in row) and offsets == script.offsets()  # seeded
    script.main()
    (row,) = table_rows(capsys.readouterr().out)
    assert row[:2] == ["P1+top", "50"] and row[4] == "10.26"
    mean, low, high = (float(v) for v in row[3].split(","))
    assert low <= mean <= high


def test_weights_floor_runs(monkeypatch, capsys):
    script = load("weights_floor.py")
    monkeypatch.setattr(script, "motion", short_walk)
    monkeypatch.setattr(script, "STEPS", (2.0,))
    monkeypatch.setattr(script, "CONVERGED", dict(max_iterations=20, rel_tol=1e-5, patience=30))
    script.main()
    out = capsys.readouterr().out
    uniform = float(re.search(r"uniform weights: the minimum lies (\d+\.\d\d) mm", out).group(1))
    lowest = float(re.search(r"lowest floor found: .*: (\d+\.\d\d) mm", out).group(1))
    assert lowest <= uniform  # a change is only kept when it lowers the floor
    assert [row[0] for row in table_rows(out)] == ["uniform", "lowest floor"]
    assert len(script.segment_weights([1.0] * 8)) == 14


def dense_body_hull(body, pose, grid):
    """Reference for ``exact_voxelization.body_hull``: every vertex of the whole lattice classified, then every
    voxel by the carver's reference rule (:func:`torchcap.carving.carve.hull_from_vertices`)."""
    from torchcap.carving.carve import hull_from_vertices
    from torchcap.bodies.simple.distances import segment_sdf

    idx = torch.stack(torch.meshgrid(*(torch.arange(n + 1) for n in grid.shape), indexing="ij"), -1).reshape(-1, 3)
    sdf = segment_sdf(body, body(pose[None]), grid.vertices(idx)[None])[0]
    return hull_from_vertices((sdf <= 0).any(-1).reshape(*(n + 1 for n in grid.shape)), grid)


def lattice_order(centres: torch.Tensor) -> torch.Tensor:
    """A permutation sorting ``(N, 3)`` centres by x, then y, then z (rounded to 0.1 mm)."""
    key = (centres * 1e4).round().long()
    return torch.argsort(key @ torch.tensor([10**10, 10**5, 1]))


@pytest.mark.parametrize("voxel_mm, frame", [(100, 0), (70, 11), (120, 30)])
def test_body_hull_matches_dense_reference(voxel_mm, frame):
    from torchcap import SimpleDummy
    from torchcap.carving.grid import VoxelGrid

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


def test_exact_voxelization_runs(monkeypatch, capsys):
    script = load("exact_voxelization.py")
    monkeypatch.setattr(script, "motion", short_walk)
    monkeypatch.setattr(script, "VOXELS_MM", (100,))
    monkeypatch.setattr(script, "CONVERGED", dict(max_iterations=30, rel_tol=1e-5, patience=30))
    script.main()
    rows = table_rows(capsys.readouterr().out)
    assert [row[:2] for row in rows] == [["100", "the body itself"], ["100", "P1+top"]] and rows[0][7] == "-"
    body_ratio, hull_ratio = float(rows[0][2]), float(rows[1][2])
    assert 0.8 < body_ratio < 1.3 and hull_ratio > body_ratio  # the visual hull holds more than the body
    assert all(re.fullmatch(r"\d+\.\d\d / \d+\.\d\d \(arms \d+\.\d, legs \d+\.\d\)", cell) for row in rows
               for cell in row[3:6])
