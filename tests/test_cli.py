"""The command line: render layout, carve on it and on a hand-made calibration, and every bad input."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from torchcap.bodies.simple.motions import MOTIONS
from torchcap.cameras.calibration import read_calibration
from torchcap.cameras.presets import PRESETS
from torchcap.carving.carve import carve_reference
from torchcap.carving.grid import VoxelGrid
from torchcap.cli import main
from torchcap.io import read_poses


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def walk_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("walk")
    assert main(["render", "--motion", "walk", "--rig", "P1+top", "--out", str(out), "--frames", "0:4"]) == 0
    return out


def test_help_lists_commands():
    result = subprocess.run([sys.executable, "-m", "torchcap.cli", "--help"], capture_output=True, text=True)
    assert result.returncode == 0
    for command in ("render", "carve", "capture", "mesh", "bench", "sweep", "report", "demo"):
        assert command in result.stdout


@pytest.mark.parametrize("motion", list(MOTIONS))
@pytest.mark.parametrize("preset", list(PRESETS))
def test_render_layout_every_preset_and_motion(tmp_path, capsys, motion, preset):
    rig = preset if preset == "top" else f"{preset}"
    code, out, _ = run(capsys, "render", "--motion", motion, "--rig", rig, "--out", tmp_path, "--frames", "0:2")
    assert code == 0 and "ms per frame" in out
    cal = read_calibration(tmp_path / "calibration.toml")
    for name in cal.names:
        files = sorted((tmp_path / "masks" / name).glob("*.png"))
        assert [f.name for f in files] == ["000000.png", "000001.png"]
        img = np.asarray(Image.open(files[0]))
        assert img.dtype == np.uint8 and set(np.unique(img)) <= {0, 255}
    frames, poses = read_poses(tmp_path / "poses.csv")
    assert frames == [0, 1] and poses.shape == (2, 32)
    assert (tmp_path / "calibration").is_dir() == (preset in ("ORT", "ORT90"))


def test_carve_json_on_render_layout(walk_dir, capsys, tmp_path):
    code, out, _ = run(capsys, "carve", "--calib", walk_dir / "calibration.toml", "--masks", walk_dir / "masks",
                       "--voxel", 50, "--json", "--frames", "1:3", "--out", tmp_path / "hull.ply")
    assert code == 0
    rows = [json.loads(line) for line in out.strip().splitlines()]
    assert [r["frame"] for r in rows] == [1, 2]
    for r in rows:
        assert {"frame", "inner_voxels", "boundary_voxels", "volume_m3"} <= set(r)
        assert 0.06 < r["volume_m3"] < 0.15
    assert (tmp_path / "hull_000001.ply").is_file() and (tmp_path / "hull_000002.ply").is_file()


def test_carve_reads_ahead_in_batches_with_the_same_rows(walk_dir, tmp_path, capsys):
    """Frames carved one per batch (each next batch read while one carves) print what one batch prints; a bad
    mask in a later batch ends with exit status 2 after the earlier frames' rows."""
    rows = {}
    for batch in (1, 3, 16):
        code, out, _ = _carve(capsys, walk_dir, "--json", "--batch", batch)
        assert code == 0
        rows[batch] = [json.loads(line) for line in out.strip().splitlines()]
    assert rows[1] == rows[3] == rows[16] and [r["frame"] for r in rows[1]] == [0, 1, 2, 3]
    d = _copy(walk_dir, tmp_path)
    Image.new("L", (100, 80)).save(d / "masks" / "P1_2" / "000003.png")
    code, out, err = _carve(capsys, d, "--json", "--batch", 2)
    assert code == 2 and "000003.png" in err and "100x80" in err
    assert [json.loads(line) for line in out.strip().splitlines()] == rows[1][:2]


def _modules_loaded(*argv: str) -> set[str]:
    """The modules a fresh interpreter holds after ``torchcap ARGV`` (``--help`` exits; that is caught)."""
    code = ("import sys\nfrom torchcap.cli import main\ntry:\n    main(sys.argv[1:])\nexcept SystemExit:\n    pass\n"
            "print(' '.join(sorted(sys.modules)), file=sys.stderr)")
    result = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True)
    return set(result.stderr.split())


def test_commands_import_only_what_they_use(walk_dir):
    """``torchcap --help`` loads no PyTorch; ``carve`` loads neither the fitting, the mesh dummy, trimesh nor pandas."""
    assert "torch" not in _modules_loaded("--help") and "torchcap.cli" in _modules_loaded("--help")
    carve = _modules_loaded("carve", "--calib", str(walk_dir / "calibration.toml"), "--masks", str(walk_dir / "masks"),
                            "--voxel", "50", "--frames", "0:1")
    assert "torchcap.carving.carve" in carve
    assert not carve & {"torchcap.fitting", "torchcap.bodies.mesh.model", "trimesh", "pandas"}


def test_version_from_the_package_metadata():
    """``torchcap --version`` and ``python -m torchcap --version`` print the installed version, which is
    ``torchcap.__version__`` (no second copy of it in the code)."""
    from importlib.metadata import version

    import torchcap

    assert torchcap.__version__ == version("torchcap")
    for module in ("torchcap", "torchcap.cli"):
        result = subprocess.run([sys.executable, "-m", module, "--version"], capture_output=True, text=True)
        assert result.returncode == 0 and result.stdout.strip() == f"torchcap {version('torchcap')}"
    result = subprocess.run([sys.executable, "-m", "torchcap", "--help"], capture_output=True, text=True)
    assert result.returncode == 0 and "carve" in result.stdout


def test_every_command_has_help():
    """Every command's ``--help`` works on its own, shows examples of that command, and every option has a help
    line; ``--rig`` lists the presets and ``--motion`` the motions."""
    import argparse

    from torchcap.cameras.presets import PRESETS
    from torchcap.cli import COMMANDS, build_parser

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    for command, parser in sub.choices.items():
        assert [a.dest for a in parser._actions if not a.help] == [], command
        result = subprocess.run([sys.executable, "-m", "torchcap.cli", command, "--help"], capture_output=True,
                                text=True)
        assert result.returncode == 0 and result.stdout.startswith(f"usage: torchcap {command}")
        examples = result.stdout.split("examples:", 1)[1].split()
        assert examples.count("torchcap") >= 1 and examples[examples.index("torchcap") + 1] == command
    assert len(sub.choices) == len(COMMANDS)
    render = subprocess.run([sys.executable, "-m", "torchcap", "render", "--help"], capture_output=True, text=True)
    flat = " ".join(render.stdout.split())
    assert all(p in flat for p in PRESETS) and "walk" in flat and "gymnastics" in flat


def test_carve_moving_rig_layout(tmp_path, capsys):
    assert main(["render", "--motion", "walk", "--rig", "ORT", "--out", str(tmp_path), "--frames", "0:2"]) == 0
    capsys.readouterr()
    code, out, _ = run(capsys, "carve", "--calib", tmp_path / "calibration", "--masks", tmp_path / "masks",
                       "--voxel", 50, "--json")
    assert code == 0 and len(out.strip().splitlines()) == 2


HAND_MADE = """
[cam_0]
name = "portrait"
size = [240.0, 400.0]
matrix = [[260.0, 0.0, 121.3], [0.0, 262.0, 198.7], [0.0, 0.0, 1.0]]
distortions = [-0.12, 0.03, 0.001, -0.0015, 0.004]
rotation = [1.2092, -1.2092, 1.2092]
translation = [0.0, -0.2, 4.5]

[cam_1]
name = "landscape"
size = [420.0, 260.0]
matrix = [[300.0, 0.0, 209.5], [0.0, 300.0, 129.5], [0.0, 0.0, 1.0]]
distortions = [0.08, -0.01, 0.0, 0.0, 0.0]
rotation = [1.5707963, 0.0, 0.0]
translation = [0.0, -1.0, 4.0]

[cam_2]
name = "high"
size = [320.0, 320.0]
matrix = [[240.0, 0.0, 159.5], [0.0, 240.0, 159.5], [0.0, 0.0, 1.0]]
distortions = [0.0, 0.0, 0.0, 0.0]
rotation = [2.4, 0.0, 0.0]
translation = [0.0, -0.3, 3.5]

[metadata]
note = "made by hand"
"""


def _render_hand_made(tmp_path, formats=("L", "RGB", "1")):
    from torchcap import SimpleDummy
    from torchcap.bodies.simple.silhouettes import render

    calib = tmp_path / "calibration.toml"
    calib.write_text(HAND_MADE)
    rig = read_calibration(calib)
    body = SimpleDummy()
    poses = torch.stack([body.standing_pose((0.1, 0.0)), body.standing_pose((0.2, 0.1), heading=0.5)])
    sil = render(body, poses, rig)
    for c, name in enumerate(rig.names):
        w, h = (int(s) for s in rig.sizes[c])
        (tmp_path / "masks" / name).mkdir(parents=True)
        for f in range(2):
            m = sil[f, c, :h, :w].numpy()
            mode = formats[c % len(formats)]
            if mode == "RGB":
                img = Image.fromarray(np.stack([m * 200, m * 255, m * 240], -1).astype(np.uint8), "RGB")
            elif mode == "1":
                img = Image.fromarray(m).convert("1")
            else:
                img = Image.fromarray(m.astype(np.uint8) * 255, "L")
            img.save(tmp_path / "masks" / name / f"{f:06d}.png")
    return calib, rig, sil


def test_carve_hand_made_non_square_distorted_calibration(tmp_path, capsys):
    calib, rig, sil = _render_hand_made(tmp_path)
    assert sil[:, :].flatten(1).any(-1).all()
    bounds = (-1.0, -1.0, 0.0, 1.0, 1.0, 2.0)
    code, out, _ = run(capsys, "carve", "--calib", calib, "--masks", tmp_path / "masks", "--voxel", 40, "--json",
                       "--bounds", *bounds)
    assert code == 0
    rows = [json.loads(line) for line in out.strip().splitlines()]
    grid = VoxelGrid.from_bounds(bounds, 0.04)
    for f, row in enumerate(rows):
        ref = carve_reference(sil[f], rig, grid)
        assert row["inner_voxels"] == ref.inner_voxels and row["boundary_voxels"] == ref.boundary_voxels
        assert row["volume_m3"] == pytest.approx(ref.volume_m3, abs=1e-9)
        assert row["boundary_voxels"] > 50
    code, out, _ = run(capsys, "carve", "--calib", calib, "--masks", tmp_path / "masks", "--voxel", 40,
                       "--bounds", *bounds)
    assert "1-bit" in out and "RGB" in out and "8-bit grey" in out


# --- bad input: a message naming the problem, exit 2, no traceback --------------------------


def _copy(walk_dir, tmp_path):
    dst = tmp_path / "copy"
    shutil.copytree(walk_dir, dst)
    return dst


def _carve(capsys, d, *extra, voxel=50):
    return run(capsys, "carve", "--calib", d / "calibration.toml", "--masks", d / "masks", "--voxel", voxel, *extra)


def test_bad_calibration(walk_dir, tmp_path, capsys):
    d = _copy(walk_dir, tmp_path)
    (d / "calibration.toml").unlink()
    code, _, err = _carve(capsys, d)
    assert code == 2 and "calibration file" in err and "not found" in err
    (d / "calibration.toml").write_text((walk_dir / "calibration.toml").read_text().replace("translation", "transl", 1))
    code, _, err = _carve(capsys, d)
    assert code == 2 and "missing translation" in err and "[cam_0]" in err


def test_mask_folder_missing_or_uncalibrated(walk_dir, tmp_path, capsys):
    d = _copy(walk_dir, tmp_path)
    shutil.rmtree(d / "masks" / "top")
    code, _, err = _carve(capsys, d)
    assert code == 2 and "no mask folder for calibrated camera(s) top" in err
    d = _copy(walk_dir, tmp_path / "b")
    shutil.copytree(d / "masks" / "top", d / "masks" / "extra")
    code, _, err = _carve(capsys, d)
    assert code == 2 and "extra" in err and "no camera in the calibration" in err


def test_mask_size_disagrees(walk_dir, tmp_path, capsys):
    d = _copy(walk_dir, tmp_path)
    Image.new("L", (100, 80)).save(d / "masks" / "P1_2" / "000001.png")
    code, _, err = _carve(capsys, d)
    assert code == 2 and "P1_2" in err and "100x80" in err and "512x512" in err


def test_a_camera_without_a_frame_is_left_out_of_it(walk_dir, tmp_path, capsys):
    """Frame 2 without camera P1_1's mask is carved from the other four (not an empty cone that carves everything
    away), says so, and the other frames are as before; capture fits it too."""
    from torchcap.io import read_masks

    d = _copy(walk_dir, tmp_path)
    (d / "masks" / "P1_1" / "000002.png").unlink()
    code, out, err = _carve(capsys, d, "--json")
    assert code == 0 and "camera P1_1 has no mask of frame(s) 2; those frames are carved from the other" in err
    rows = {r["frame"]: r for r in map(json.loads, out.strip().splitlines())}
    _, full, _ = _carve(capsys, walk_dir, "--json")
    before = {r["frame"]: r for r in map(json.loads, full.strip().splitlines())}
    assert rows[2]["missing_cameras"] == ["P1_1"] and rows[1]["missing_cameras"] == []
    assert rows[1]["volume_m3"] == before[1]["volume_m3"]
    rig = read_calibration(d / "calibration.toml")
    keep = [c for c, n in enumerate(rig.names) if n != "P1_1"]
    masks, _ = read_masks(walk_dir / "masks", rig, [2])
    expect = carve_reference(masks[0, keep], rig[keep], VoxelGrid.from_bounds(voxel_size=0.05))
    assert rows[2]["boundary_voxels"] == expect.boundary_voxels > 0
    assert rows[2]["volume_m3"] >= before[2]["volume_m3"]
    code, table, err = _carve(capsys, d, "--frames", "2:3")
    assert code == 0 and "without P1_1" in table
    code, _, err = run(capsys, "capture", "--calib", d / "calibration.toml", "--masks", d / "masks", "--voxel", 50,
                       "--frames", "1:3", "--heading", 0, "--objective", "improved", "--out", tmp_path / "fit.csv",
                       "--quiet")
    assert code == 0 and "camera P1_1 has no mask of frame(s) 2" in err
    frames, fitted = read_poses(tmp_path / "fit.csv")
    assert frames == [1, 2] and torch.isfinite(fitted).all()
    for name in rig.names:  # a frame no camera has is not a frame of the folder
        (d / "masks" / name / "000003.png").unlink()
    code, _, err = _carve(capsys, d, "--frames", "3:4")
    assert code == 2 and "--frames 3:4 selects none of the frames present" in err


def test_camera_that_sees_none_of_the_bounds_warns(walk_dir, capsys):
    code, out, err = _carve(capsys, walk_dir, "--bounds", 30, 30, 0, 31, 31, 1, "--json")
    assert code == 0 and "warning: camera" in err
    assert "top" in err  # 30 m away the overhead camera sees nothing
    assert all(json.loads(line)["volume_m3"] == 0 for line in out.strip().splitlines())


def test_empty_silhouettes(walk_dir, tmp_path, capsys):
    d = _copy(walk_dir, tmp_path)
    for f in (d / "masks").glob("*/*.png"):
        Image.new("L", (512, 512)).save(f)
    code, out, _ = _carve(capsys, d, "--json", "--out", tmp_path / "h.ply")
    assert code == 0
    rows = [json.loads(line) for line in out.strip().splitlines()]
    assert len(rows) == 4 and all(r["volume_m3"] == 0 and r["boundary_voxels"] == 0 for r in rows)


@pytest.mark.parametrize("extra,voxel,message", [
    (["--bounds", 1, 0, 0, 0, 1, 1], 50, "inverted"),
    ([], 0, "positive"),
    ([], -5, "positive"),
    ([], 0.1, "more than half of this machine"),
    (["--frames", "50:60"], 50, "selects none"),
    (["--frames", "0:4:0"], 50, "step must be positive"),
    (["--frames", "a:b"], 50, "--frames must look like"),
])
def test_bad_grid_options(walk_dir, capsys, extra, voxel, message):
    code, _, err = _carve(capsys, walk_dir, *extra, voxel=voxel)
    assert code == 2 and message in err


def test_error_mid_run_keeps_earlier_frames(walk_dir, tmp_path, capsys):
    d = _copy(walk_dir, tmp_path)
    (d / "masks" / "P1_0" / "000003.png").write_bytes(b"not a png")
    code, out, err = _carve(capsys, d, "--json", "--batch", 2)
    assert code == 2 and "000003.png" in err
    assert [json.loads(line)["frame"] for line in out.strip().splitlines()] == [0, 1]


def test_console_script_has_no_traceback(tmp_path):
    exe = Path(sys.executable).with_name("torchcap")
    result = subprocess.run([str(exe), "carve", "--calib", str(tmp_path / "none.toml"), "--masks", str(tmp_path),
                             "--voxel", "20"], capture_output=True, text=True)
    assert result.returncode == 2
    assert "Traceback" not in result.stderr and "not found" in result.stderr


def test_bench_report_replaces_a_benchmark_written_on_another_host(tmp_path):
    """``torchcap bench X --out`` replaces X's section in place, whatever host wrote it, and keeps the others."""
    from torchcap.bench import _machine, write_report

    path = tmp_path / "bench.md"
    write_report({"render (hostA)": "r", "fit (hostA)": "old fit", "mesh (hostA)": "m"}, path)
    write_report({f"fit ({_machine()})": "new fit"}, path)
    text = path.read_text()
    headers = [line for line in text.splitlines() if line.startswith("## ")]
    assert headers == ["## render (hostA)", f"## fit ({_machine()})", "## mesh (hostA)"]
    assert "new fit" in text and "old fit" not in text
    write_report({"kernels (hostB)": "k"}, path)
    assert path.read_text().splitlines().count("## kernels (hostB)") == 1 and "new fit" in path.read_text()


def test_commands_benchmark_runs():
    from torchcap.bench import bench_commands

    table = bench_commands(repeats=1, frames=2, objectives=("paper",))
    assert "| carve, 20 mm |" in table and "| capture, 35 mm, paper objective |" in table and "--help" in table
