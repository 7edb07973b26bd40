"""The front door: output paths, mask folders of real cameras, the sweep lock, memory refusals, progress bars and
postures read back from a file. Every bad input ends with ``torchcap: error: ...`` naming it and exit status 2."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from torchcap import outputs, progress
from torchcap.cli import main
from torchcap.io import read_poses


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def walk_dir(tmp_path_factory):
    """Five frames of the walk in P1+top (five cameras)."""
    out = tmp_path_factory.mktemp("walk")
    assert main(["render", "--motion", "walk", "--rig", "P1+top", "--out", str(out), "--frames", "0:5"]) == 0
    return out


def _copy(walk_dir, tmp_path, name="copy"):
    dst = tmp_path / name
    shutil.copytree(walk_dir, dst)
    return dst


def _carve(capsys, d, *extra, voxel=50):
    return run(capsys, "carve", "--calib", d / "calibration.toml", "--masks", d / "masks", "--voxel", voxel, *extra)


def _rows(out):
    return [json.loads(line) for line in out.strip().splitlines()]


def _cameras(d):
    return sorted(p for p in (d / "masks").iterdir() if p.is_dir())


SWEEP = """motions = ["walk"]
rigs = ["P1"]
voxel_mm = [100]
frames = "0:2"
[fit]
max_iterations = 20
max_iterations_first = 40
"""


# --- output paths ------------------------------------------------------------------------------


def _command(command, out, walk_dir, tmp_path):
    """The arguments of a quick run of ``command`` writing to ``out``."""
    layout = ["--calib", walk_dir / "calibration.toml", "--masks", walk_dir / "masks", "--voxel", 50]
    config = tmp_path / "sweep.toml"
    config.write_text(SWEEP)
    plan = tmp_path / "plan.toml"
    plan.write_text('cameras = 3\nroom = [-6, -6, 0, 6, 6, 4]\ngenerations = 1\npopulation = 2\n')
    return {"render": ["render", "--motion", "walk", "--rig", "P1", "--frames", "0:1", "--out", out],
            "mesh": ["mesh", "--motion", "walk", "--out", out],
            "export": ["export", "--motion", "walk", "--out", out],
            "rig-info": ["rig-info", walk_dir / "calibration.toml", "--plot", out],
            "carve": ["carve", *layout, "--frames", "0:1", "--out", out],
            "capture": ["capture", *layout, "--frames", "0:1", "--heading", 0, "--out", out],
            "bench": ["bench", "render", "--repeats", 1, "--out", out],
            "sweep": ["sweep", config, "--out", out],
            "plan": ["plan", plan, "--out", out],
            "demo": ["demo", "--frames", "0:1", "--out", out],
            "view": ["view", walk_dir, "--frames", "0:1", "--out", out],
            "calibrate": ["calibrate", "--points", "w.csv", "--pixels", "p", "--size", 8, 8, "--out", out],
            "masks": ["masks", "--images", "i", "--background", "b", "--out", out]}[command]


FILE_SUFFIX = {"mesh": ".glb", "export": ".bvh", "rig-info": ".png",
               "carve": ".ply", "capture": ".csv", "bench": ".md", "view": ".html", "calibrate": ".toml"}
CASES = ([(c, case) for c in FILE_SUFFIX for case in ("unwritable", "missing folder", "suffix")]
         + [(c, case) for c in ("render", "sweep", "demo", "plan", "masks")
            for case in ("unwritable", "under a file", "a file")])


@pytest.mark.parametrize("command,case", CASES)
def test_bad_output_paths_are_refused_before_work(walk_dir, tmp_path, capsys, monkeypatch, command, case):
    """Every command's --out: an unwritable folder, a missing folder (file outputs) or a path under a file (folder
    outputs), a wrong suffix (file outputs) or a file where a folder goes: exit 2 naming the path, nothing run."""
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    if os.geteuid() == 0:  # root writes anyway: make the check see what a user would
        real = os.access
        monkeypatch.setattr(outputs.os, "access", lambda p, mode: False if Path(p) == locked else real(p, mode))
    (tmp_path / "a_file").write_text("")
    suffix = FILE_SUFFIX.get(command, "")
    out, message = {
        "unwritable": (locked / f"out{suffix}", f"cannot write in folder {locked} (permission denied)"),
        "missing folder": (tmp_path / "missing" / f"out{suffix}", f"folder {tmp_path / 'missing'} does not exist"),
        "suffix": (tmp_path / "out.wrong", "out.wrong: the "),
        "under a file": (tmp_path / "a_file" / "out", f"{tmp_path / 'a_file'} is a file, not a folder"),
        "a file": (tmp_path / "a_file", f"--out {tmp_path / 'a_file'} exists and is not a folder"),
    }[case]
    try:
        code, stdout, err = run(capsys, *_command(command, out, walk_dir, tmp_path))
    finally:
        locked.chmod(0o700)
    assert code == 2 and err.startswith("torchcap: error: ") and message in err and str(out) in err, err
    assert "Traceback" not in err and stdout == ""  # refused before any work
    if case == "suffix":
        assert FILE_SUFFIX[command] in err
    assert not any(locked.iterdir())


def test_every_command_that_writes_is_checked():
    from torchcap.cli import COMMANDS

    covered = {c for c, _ in CASES}
    # report writes into the sweep folder it reads; motion-info writes nothing
    assert covered == set(COMMANDS) - {"report", "motion-info"}


def test_output_checks_without_a_terminal_user(tmp_path):
    """The console script shows the message, no traceback (the paths of the issue)."""
    exe = Path(sys.executable).with_name("torchcap")
    for argv, message in ((["mesh", "--motion", "walk", "--out", str(tmp_path / "missing" / "x.ply")],
                           "does not exist"),
                          (["mesh", "--motion", "walk", "--out", str(tmp_path / "x.foo")], "suffix must be one of"),
                          (["carve", "--calib", "c.toml", "--masks", "m", "--voxel", "20", "--out",
                            str(tmp_path / "missing" / "h.ply")], "does not exist")):
        result = subprocess.run([str(exe), *argv], capture_output=True, text=True)
        assert result.returncode == 2 and message in result.stderr and "Traceback" not in result.stderr


def test_every_mesh_suffix_writes(tmp_path, capsys):
    import trimesh

    for suffix in outputs.MESH_SUFFIXES:
        code, out, err = run(capsys, "mesh", "--motion", "walk", "--out", tmp_path / f"m{suffix}")
        assert code == 0, err
        assert len(trimesh.load(tmp_path / f"m{suffix}", force="mesh").faces) > 0


def test_a_missing_output_folder_is_made_for_folder_outputs(tmp_path, capsys):
    out = tmp_path / "new" / "deeper" / "walk"
    code, _, _ = run(capsys, "render", "--motion", "walk", "--rig", "P1", "--frames", "0:1", "--out", out)
    assert code == 0 and (out / "poses.csv").is_file()


# --- mask folders ------------------------------------------------------------------------------


def test_frame_numbers_with_or_without_zero_padding(walk_dir, tmp_path, capsys):
    """Masks named 0.png, 1.png, ... (or padded to any width) carve as render's 000000.png, ..."""
    _, out, _ = _carve(capsys, walk_dir, "--json")
    expected = _rows(out)
    d = _copy(walk_dir, tmp_path)
    for k, camera in enumerate(_cameras(d)):
        for f in camera.glob("*.png"):
            f.rename(camera / (f"{int(f.stem)}.png" if k % 2 else f"{int(f.stem):03d}.png"))
    code, out, err = _carve(capsys, d, "--json")
    assert code == 0 and _rows(out) == expected and "warning" not in err


def test_two_files_of_one_frame_are_an_error(walk_dir, tmp_path, capsys):
    d = _copy(walk_dir, tmp_path)
    camera = d / "masks" / "P1_1"
    for f in camera.glob("*.png"):
        f.rename(camera / f"{int(f.stem)}.png")
    shutil.copy(camera / "1.png", camera / "01.png")
    code, _, err = _carve(capsys, d)
    assert code == 2 and str(camera / "01.png") in err and str(camera / "1.png") in err and "frame 1" in err
    (camera / "01.png").unlink()
    Image.open(camera / "3.png").save(camera / "3.jpg")  # one frame in two formats
    code, _, err = _carve(capsys, d)
    assert code == 2 and str(camera / "3.png") in err and str(camera / "3.jpg") in err and "frame 3" in err


def test_gaps_in_the_frame_numbers_warn(walk_dir, tmp_path, capsys):
    d = _copy(walk_dir, tmp_path)
    for camera in _cameras(d):
        for f in (2, 3):
            (camera / f"{f:06d}.png").unlink()
    code, out, err = _carve(capsys, d, "--json")
    assert code == 0 and [r["frame"] for r in _rows(out)] == [0, 1, 4]
    assert f"torchcap: warning: frames 2..3 are missing from {d / 'masks'}" in err
    code, out, err = _carve(capsys, d, "--json", "--frames", "0:2")  # no gap inside the frames chosen
    assert code == 0 and "warning" not in err
    code, out, err = run(capsys, "capture", "--calib", d / "calibration.toml", "--masks", d / "masks", "--voxel", 100,
                         "--heading", 0, "--frames", "1:5", "--out", tmp_path / "p.csv", "--quiet")
    assert code == 0 and "warning: frames 2..3 are missing" in err
    assert read_poses(tmp_path / "p.csv")[0] == [1, 4]


def test_masks_in_every_format_pillow_reads(walk_dir, tmp_path, capsys):
    """TIFF, BMP, PNG and lossless WebP masks carve exactly as PNG; JPEG within its lossy edges."""
    _, out, _ = _carve(capsys, walk_dir, "--json")
    expected = _rows(out)
    d = _copy(walk_dir, tmp_path)
    for camera, suffix in zip(_cameras(d), (".tif", ".bmp", ".tiff", ".png", ".webp")):
        for f in camera.glob("*.png"):
            with Image.open(f) as img:
                img.save(f.with_suffix(suffix), **({"lossless": True} if suffix == ".webp" else {}))
            if suffix != ".png":
                f.unlink()
    code, out, err = _carve(capsys, d, "--json")
    assert code == 0 and _rows(out) == expected, err
    code, out, _ = _carve(capsys, d)
    assert "TIFF" in out and "BMP" in out and "WEBP" in out
    for camera in _cameras(d):  # JPEG, some of them in colour
        for f in camera.iterdir():
            with Image.open(f) as img:
                (img.convert("RGB") if camera.name.endswith("0") else img).save(f.with_suffix(".jpg"), quality=75)
            f.unlink()
    code, out, err = _carve(capsys, d, "--json")
    assert code == 0, err
    for row, ref in zip(_rows(out), expected, strict=True):
        assert row["volume_m3"] == pytest.approx(ref["volume_m3"], rel=0.03)


def test_files_that_are_not_masks_are_skipped_and_named(walk_dir, tmp_path, capsys):
    _, out, _ = _carve(capsys, walk_dir, "--json")
    expected = _rows(out)
    d = _copy(walk_dir, tmp_path)
    camera = d / "masks" / "top"
    (camera / "notes.txt").write_text("calibrated on Monday")
    (camera / "thumbnails").mkdir()
    code, out, err = _carve(capsys, d, "--json")
    assert code == 0 and _rows(out) == expected
    assert "torchcap: warning: skipped 2 file(s)" in err
    assert "top/notes.txt: not an image format pillow reads" in err and "top/thumbnails: a folder" in err
    for k in range(20):
        (camera / f"log{k:02d}.txt").write_text("")
    code, out, err = _carve(capsys, d, "--json")
    assert code == 0 and "skipped 22 file(s)" in err and "and 17 more" in err


# --- the sweep lock ----------------------------------------------------------------------------


@pytest.fixture
def finished_sweep(tmp_path):
    config = tmp_path / "sweep.toml"
    config.write_text(SWEEP)
    out = tmp_path / "out"
    assert main(["sweep", str(config), "--out", str(out), "--quiet", "--no-report"]) == 0
    return config, out


def _write_lock(out, pid, host=None):
    import socket

    (out / "sweep.lock").write_text(json.dumps({"pid": pid, "host": host or socket.gethostname(),
                                                "started": "2025-01-01T10:00:00+00:00"}))


def test_a_running_sweep_holds_its_folder(finished_sweep, capsys):
    """A lock of a live process refuses a second sweep, not a report; a dead process's lock is taken over; the
    lock is gone when a run ends."""
    config, out = finished_sweep
    assert not (out / "sweep.lock").exists()
    sleeper = subprocess.Popen(["sleep", "30"])
    try:
        _write_lock(out, sleeper.pid)
        code, _, err = run(capsys, "sweep", config, "--out", out, "--quiet", "--no-report")
        assert code == 2 and f"{out} is in use by a running sweep (process {sleeper.pid}" in err
        assert "Traceback" not in err and (out / "sweep.lock").exists()
        code, stdout, err = run(capsys, "report", out)  # reading needs no lock
        assert code == 0 and (out / "report.md").is_file(), err
    finally:
        sleeper.kill()
        sleeper.wait()
    code, out_text, err = run(capsys, "sweep", config, "--out", out, "--quiet", "--no-report")
    assert code == 0 and "1 finished, 0 to run" in out_text
    assert f"torchcap: warning: {out / 'sweep.lock'} was left by process {sleeper.pid}" in err
    assert "no longer running; taking it over" in err
    assert not (out / "sweep.lock").exists()
    _write_lock(out, 1, host="elsewhere")  # another host: cannot tell, refused
    code, _, err = run(capsys, "sweep", config, "--out", out, "--quiet", "--no-report")
    assert code == 2 and "in use by a sweep on host elsewhere" in err and "sweep.lock" in err


@pytest.mark.parametrize("failure", [KeyboardInterrupt, RuntimeError])
def test_the_lock_is_released_on_interrupt_and_error(finished_sweep, capsys, monkeypatch, failure):
    import torchcap.sweep

    config, out = finished_sweep
    seen = []

    def failing(*args, **kwargs):
        seen.append(json.loads((out / "sweep.lock").read_text())["pid"])
        raise failure("stop")

    monkeypatch.setattr(torchcap.sweep, "run", failing)
    if failure is KeyboardInterrupt:
        assert main(["sweep", str(config), "--out", str(out), "--quiet"]) == 130
    else:
        with pytest.raises(RuntimeError):
            main(["sweep", str(config), "--out", str(out), "--quiet"])
    assert seen == [os.getpid()] and not (out / "sweep.lock").exists()


def test_the_library_run_takes_and_releases_the_lock(finished_sweep, monkeypatch):
    from torchcap.errors import TorchcapError
    from torchcap.sweep import run as run_sweep

    config, out = finished_sweep
    module = sys.modules["torchcap.sweep.run"]
    held = []
    real = module._run

    def spy(*args):
        held.append((out / "sweep.lock").is_file())
        return real(*args)

    monkeypatch.setattr(module, "_run", spy)
    run_sweep(config, out)
    assert held == [True] and not (out / "sweep.lock").exists()
    sleeper = subprocess.Popen(["sleep", "30"])
    try:
        _write_lock(out, sleeper.pid)
        with pytest.raises(TorchcapError, match="in use by a running sweep"):
            run_sweep(config, out)
    finally:
        sleeper.kill()
        sleeper.wait()


# --- memory --------------------------------------------------------------------------------------


@pytest.fixture
def machine_24gib(monkeypatch):
    """This project's machines: 24 GiB."""
    import torchcap.carving.grid as grid

    monkeypatch.setattr(grid, "machine_memory_bytes", lambda: 24 * 2**30)


def test_one_millimetre_voxels_are_refused_before_work(walk_dir, tmp_path, capsys, machine_24gib):
    """4000 x 4000 x 2200 voxels: up to 16 GiB of boundary, over half of 24 GiB; named with the estimate and the
    limit, before anything is read or printed."""
    expected = ("a 1 mm voxel over these bounds (4000 x 4000 x 2200 voxels) could need 16.0 GiB for the hull's "
                "boundary, more than half of this machine's 24.0 GiB (the limit: 12.0 GiB)")
    code, out, err = _carve(capsys, walk_dir, voxel=1)
    assert code == 2 and expected in err and out == ""
    code, out, err = run(capsys, "capture", "--calib", walk_dir / "calibration.toml", "--masks", walk_dir / "masks",
                         "--voxel", 1, "--heading", 0, "--out", tmp_path / "p.csv")
    assert code == 2 and expected in err and out == "" and not (tmp_path / "p.csv").exists()
    config = tmp_path / "fine.toml"
    config.write_text(SWEEP.replace("voxel_mm = [100]", "voxel_mm = [50, 1]"))
    code, out, err = run(capsys, "sweep", config, "--out", tmp_path / "o")
    assert code == 2 and "voxel_mm" in err and "1 mm: " + expected in err and not (tmp_path / "o").exists()


# --- progress bars -------------------------------------------------------------------------------


def _bar_text(err: str) -> bool:
    return "it/s" in err or "frame/s" in err or "s/frame" in err or "%|" in err


def test_no_bar_without_a_terminal(walk_dir, tmp_path, capsys):
    code, _, err = run(capsys, "render", "--motion", "walk", "--rig", "P1", "--frames", "0:3", "--out", tmp_path / "r")
    assert code == 0 and not _bar_text(err)
    code, _, err = _carve(capsys, walk_dir)
    assert code == 0 and not _bar_text(err)


def test_bars_on_a_terminal_leave_stdout_alone(walk_dir, tmp_path, capsys, monkeypatch):
    _, plain_render, _ = run(capsys, "render", "--motion", "walk", "--rig", "P1", "--frames", "0:3",
                             "--out", tmp_path / "a")
    _, plain_carve, _ = _carve(capsys, walk_dir, "--frames", "0:3")
    monkeypatch.setattr(progress, "_terminal", lambda: True)
    code, out, err = run(capsys, "render", "--motion", "walk", "--rig", "P1", "--frames", "0:3",
                         "--out", tmp_path / "b")
    assert code == 0 and "render" in err and "/3 [" in err and _bar_text(err)
    assert out.splitlines()[2:] == plain_render.splitlines()[2:]  # the timing lines differ, the rest does not
    code, out, err = _carve(capsys, walk_dir, "--frames", "0:3")
    assert code == 0 and "carve" in err and "/3 [" in err
    assert out == plain_carve
    for argv in (["render", "--motion", "walk", "--rig", "P1", "--frames", "0:3", "--out", tmp_path / "c"],
                 ["carve", "--calib", walk_dir / "calibration.toml", "--masks", walk_dir / "masks", "--voxel", 50]):
        code, _, err = run(capsys, *argv, "--quiet")
        assert code == 0 and err == ""


def test_lattice_build_shows_a_bar_only_when_switched_on(capsys, monkeypatch):
    from torchcap.bodies.mesh.distances import build_fields

    vertices = torch.tensor([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0, 0, 0.1]], dtype=torch.float64)
    vertices = torch.cat([vertices, vertices + torch.tensor([0.0, 0.0, 0.3], dtype=torch.float64)])
    faces = torch.tensor([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    faces = torch.cat([faces, faces + 4])
    segments = torch.tensor([0] * 4 + [1] * 4)
    joints = torch.tensor([[0, 0, 0], [0, 0, 0.3]], dtype=torch.float64)
    monkeypatch.setattr(progress, "_terminal", lambda: True)
    build_fields(vertices, faces, segments, joints, spacing=0.05, margin=0.05)
    assert capsys.readouterr().err == ""  # a library user is not shown bars
    with progress.show_library_bars(True):
        build_fields(vertices, faces, segments, joints, spacing=0.05, margin=0.05)
    err = capsys.readouterr().err
    assert "distance lattices" in err and "/2 [" in err
    assert not progress.library_bars


# --- postures from a file ------------------------------------------------------------------------


def test_render_from_a_poses_file_round_trip(walk_dir, tmp_path, capsys):
    """The masks of a walk rendered again from its poses.csv are the same; the file's frame numbers name them."""
    src = tmp_path / "src"
    assert run(capsys, "render", "--motion", "walk", "--rig", "P1+top", "--frames", "0:3", "--out", src)[0] == 0
    again = tmp_path / "again"
    code, out, _ = run(capsys, "render", "--poses", src / "poses.csv", "--rig", "P1+top", "--out", again)
    assert code == 0 and f"rendered {src / 'poses.csv'} (simple body): 3 frames" in out
    for camera in _cameras(src):
        files = sorted(camera.glob("*.png"))
        assert [f.name for f in files] == [f.name for f in sorted((again / "masks" / camera.name).glob("*.png"))]
        for f in files:
            copy = again / "masks" / camera.name / f.name
            assert np.array_equal(np.asarray(Image.open(f)), np.asarray(Image.open(copy)))
    assert read_poses(again / "poses.csv")[0] == [0, 1, 2]
    table = (src / "poses.csv").read_text().splitlines()
    shifted = tmp_path / "shifted.csv"
    shifted.write_text("\n".join([table[0]] + [f"{10 + k}," + line.split(",", 1)[1] for k, line in
                                                enumerate(table[1:])]) + "\n")
    code, _, _ = run(capsys, "render", "--poses", shifted, "--rig", "P1", "--frames", "11:13", "--out", tmp_path / "s")
    assert code == 0 and sorted(p.name for p in (tmp_path / "s" / "masks" / "P1_0").iterdir()) == ["000011.png",
                                                                                                    "000012.png"]
    assert read_poses(tmp_path / "s" / "poses.csv")[0] == [11, 12]


def test_mesh_from_a_poses_file_equals_the_motion(walk_dir, tmp_path, capsys):
    import trimesh

    assert run(capsys, "mesh", "--motion", "walk", "--frame", 2, "--out", tmp_path / "motion.ply")[0] == 0
    assert run(capsys, "mesh", "--poses", walk_dir / "poses.csv", "--frame", 2, "--out", tmp_path / "file.ply")[0] == 0
    a, b = trimesh.load(tmp_path / "motion.ply"), trimesh.load(tmp_path / "file.ply")
    assert np.array_equal(a.faces, b.faces) and np.allclose(a.vertices, b.vertices, atol=1e-6)
    code, _, err = run(capsys, "mesh", "--poses", walk_dir / "poses.csv", "--frame", 7, "--out", tmp_path / "x.ply")
    assert code == 2 and f"--frame 7 is not in {walk_dir / 'poses.csv'}, whose frames are 0..4" in err
    code, _, err = run(capsys, "mesh", "--body", "mesh", "--poses", walk_dir / "poses.csv", "--out", tmp_path / "x.ply")
    assert code == 2 and "posture parameters of the mesh body" in err


def test_motion_or_poses_exactly_one_and_the_body_s_motions(walk_dir, tmp_path, capsys):
    from torchcap import bodies

    for body in bodies.names():
        code, _, err = run(capsys, "render", "--body", body, "--motion", "nonsense", "--rig", "P1", "--out",
                           tmp_path / "r")
        assert code == 2 and f"unknown motion 'nonsense' for the {body} body; choose from " in err
        assert all(m in err for m in bodies.motion_names(body)) and not (tmp_path / "r").exists()
    for argv in (["mesh", "--out", tmp_path / "x.ply"],
                 ["mesh", "--motion", "walk", "--poses", walk_dir / "poses.csv", "--out", tmp_path / "x.ply"]):
        with pytest.raises(SystemExit) as exit_:
            main([str(a) for a in argv])
        assert exit_.value.code == 2
        assert "--motion" in capsys.readouterr().err


def test_a_closed_pipe_ends_quietly(walk_dir):
    """``torchcap carve ... | head -1``: no BrokenPipeError traceback when the reader leaves early."""
    exe = Path(sys.executable).with_name("torchcap")
    cmd = (f"'{exe}' carve --calib '{walk_dir / 'calibration.toml'}' --masks '{walk_dir / 'masks'}' --voxel 50 "
           "--quiet | head -1")
    result = subprocess.run(["bash", "-c", cmd], capture_output=True, text=True)
    assert result.stdout.startswith("carving") and "Traceback" not in result.stderr, result.stderr
