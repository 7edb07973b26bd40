"""Motions placed where the cameras look (``render --place rig``) and carving bounds from the rig's common view
(``carve``, ``capture``: the default, ``--place origin`` / ``--place rig`` the sweep's), on a lab that is a preset
moved away from the origin."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from PIL import Image

from torchcap.bodies import make
from torchcap.cameras import coverage
from torchcap.cameras.calibration import read_calibration, write_calibration
from torchcap.cameras.presets import STUDIO_BOUNDS, preset
from torchcap.cameras.rig import Rig, make_rig
from torchcap.cli import main
from torchcap.io import read_poses

SHIFT = (2.5, 1.0, 0.0)  # whole 50 mm voxels: the moved lab's lattice falls on the subject as the preset's does
WALK_X = (-1.0 + 0.9523809523809523) / 2  # the centre of the walk's path, where it was made


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def moved(rig: Rig, shift=SHIFT) -> Rig:
    """The same cameras with the world moved by ``shift``: every centre ``shift`` further (``t = -R c``)."""
    d = torch.tensor(shift, dtype=rig.t.dtype)
    return Rig(list(rig.names), rig.K, rig.R, rig.t - rig.R @ d, rig.dist, rig.sizes, rig.rvec)


@pytest.fixture(scope="module")
def studio(tmp_path_factory):
    """The walk's frames 30 and 31 (x = 0.45 to 0.5 m: moved, outside the active area) rendered by P1 at the
    origin; ``lab.toml`` is that calibration moved by :data:`SHIFT`, which the same masks fit."""
    out = tmp_path_factory.mktemp("studio")
    assert main(["render", "--motion", "walk", "--rig", "P1", "--size", "127", "127", "--frames", "30:32", "--out",
                 str(out / "walk"), "--quiet"]) == 0
    write_calibration(moved(read_calibration(out / "walk" / "calibration.toml")), out / "lab.toml")
    return out


def _masks(folder) -> dict[str, np.ndarray]:
    return {str(p.relative_to(folder)): np.asarray(Image.open(p)) for p in sorted(folder.glob("masks/*/*.png"))}


def _same(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


# --- render --place rig -------------------------------------------------------------------------------------------


def test_render_place_rig_puts_the_path_under_the_meeting_point(tmp_path, capsys):
    """The walk rendered by the moved lab with --place rig: its whole path centred under the lab's meeting point
    (2.5, 1) (frames 30 and 31 of it), heights and joints as made; the masks are the preset's of the walk placed
    under its own point (the origin), so the rendered motion is the one written to poses.csv."""
    p1 = preset("P1", (128, 128))
    write_calibration(p1, tmp_path / "p1.toml")
    write_calibration(moved(p1), tmp_path / "lab.toml")
    for rig in ("p1", "lab"):
        code, _, err = run(capsys, "render", "--motion", "walk", "--rig", tmp_path / f"{rig}.toml", "--place", "rig",
                           "--frames", "30:32", "--out", tmp_path / rig, "--quiet")
        assert code == 0, err
    walk = make("simple").motion("walk")
    for rig, point in (("p1", (0.0, 0.0)), ("lab", (2.5, 1.0))):
        frames, poses = read_poses(tmp_path / rig / "poses.csv")
        offset = torch.tensor([point[0] - WALK_X, point[1]], dtype=poses.dtype)
        assert frames == [30, 31] and torch.allclose(poses[:, :2] - walk[30:32, :2], offset.expand(2, 2), atol=1e-6)
        assert torch.allclose(poses[:, 2:], walk[30:32, 2:], atol=1e-6)
    assert _same(_masks(tmp_path / "lab"), _masks(tmp_path / "p1"))


def test_render_place_rig_with_frames_moves_the_whole_motion(tmp_path, capsys):
    """With --frames the whole motion's path is centred (as a sweep's truth), and the masks are those of the
    frames written: rendering the written poses.csv again gives the same masks, different from the walk where it
    was made."""
    common = ["--rig", "P1", "--size", "128", "128", "--quiet"]
    assert run(capsys, "render", "--motion", "walk", "--frames", "30:32", "--place", "rig", "--out",
               tmp_path / "placed", *common)[0] == 0
    assert run(capsys, "render", "--poses", tmp_path / "placed" / "poses.csv", "--out", tmp_path / "again",
               *common)[0] == 0
    assert run(capsys, "render", "--motion", "walk", "--frames", "30:32", "--out", tmp_path / "made", *common)[0] == 0
    frames, placed = read_poses(tmp_path / "placed" / "poses.csv")
    _, made = read_poses(tmp_path / "made" / "poses.csv")
    assert frames == [30, 31] and torch.allclose(placed[:, 0] - made[:, 0],
                                                 torch.full((2,), -WALK_X, dtype=made.dtype), atol=1e-6)
    masks = _masks(tmp_path / "placed")
    assert _same(masks, _masks(tmp_path / "again"))
    assert any((masks[k] != m).any() for k, m in _masks(tmp_path / "made").items())


@pytest.mark.parametrize(("argv", "message"), [
    (["--motion", "walk", "--rig", "ORT"], "--place rig: rig ORT follows the subject"),
    (["--motion", "walk", "--rig", "top"], "--place rig: rig top: its optical axes do not meet"),
    (["--poses", "POSES", "--rig", "P1"], "the postures of --poses"),
])
def test_render_place_rig_refused(studio, tmp_path, capsys, argv, message):
    argv = [str(studio / "walk" / "poses.csv") if a == "POSES" else a for a in argv]
    code, _, err = run(capsys, "render", *argv, "--place", "rig", "--size", "64", "64", "--frames", "0:1", "--out",
                       tmp_path / "out", "--quiet")
    assert code == 2 and message in err and "Traceback" not in err
    assert not (tmp_path / "out" / "poses.csv").exists()
    code, _, err = run(capsys, "mesh", "--motion", "walk", "--place", "rig", "--out", tmp_path / "m.ply")
    assert code == 2 and "--place rig moves a motion under a rig's cameras: it is for render" in err


# --- carving bounds -----------------------------------------------------------------------------------------------


def _carve(capsys, calib, masks, *extra, voxel=50):
    code, out, err = run(capsys, "carve", "--calib", calib, "--masks", masks, "--voxel", voxel, "--quiet", *extra)
    assert code == 0, err
    return out


def _rows(out: str) -> list[dict]:
    return [json.loads(line) for line in out.strip().splitlines()]


def test_carve_default_bounds_follow_a_moved_lab(studio, capsys):
    """Carved with default bounds, the lab moved by (2.5, 1, 0) gives the preset's hulls (the box its cameras see
    moved with it), where the active area at the origin cuts the subject; on the preset the default gives the
    active area's hulls, voxel for voxel (the sweep's numbers), and says which bounds it used."""
    walk, lab = studio / "walk", studio / "lab.toml"
    here = _rows(_carve(capsys, walk / "calibration.toml", walk / "masks", "--json"))
    there = _rows(_carve(capsys, lab, walk / "masks", "--json"))
    assert [r["frame"] for r in here] == [30, 31] and here == there
    assert all(r["volume_m3"] > 0.05 for r in here)
    cut = _rows(_carve(capsys, lab, walk / "masks", "--json", "--place", "origin"))
    assert all(c["volume_m3"] < 0.8 * r["volume_m3"] for c, r in zip(cut, here))
    assert _rows(_carve(capsys, walk / "calibration.toml", walk / "masks", "--json", "--place", "origin")) == here
    assert _rows(_carve(capsys, lab, walk / "masks", "--json", "--place", "rig")) == here  # the area moved too
    boxes = {}
    for calib in (walk / "calibration.toml", lab):
        header = _carve(capsys, calib, walk / "masks").splitlines()[0]
        assert header.endswith("m (the rig's common view)"), header
        boxes[calib] = np.array([float(v) for v in header.split("within [")[1].split("]")[0].split(",")])
    assert np.allclose(boxes[lab] - boxes[walk / "calibration.toml"], SHIFT * 2)  # printed as used, moved with the lab
    assert boxes[lab][2] == 0.0 and boxes[lab][5] > STUDIO_BOUNDS[5]
    header = _carve(capsys, lab, walk / "masks", "--place", "rig").splitlines()[0]
    assert header.endswith("within [0.50, -1.00, 0.00, 4.50, 3.00, 2.20] m (the active area under the rig's axes)")


def test_capture_default_bounds_follow_a_moved_lab(studio, tmp_path, capsys):
    """capture on the moved lab (whose hulls are the preset's, moved: above) fits the walk where the lab sees it,
    near the truth moved by (2.5, 1); with the active area at the origin nothing is left to fit (one frame, 100 mm
    voxels: a fit takes seconds)."""
    walk = studio / "walk"
    argv = ["capture", "--calib", studio / "lab.toml", "--masks", walk / "masks", "--voxel", 100, "--frames", "30:31",
            "--heading", 0, "--tracking", "paper", "--quiet", "--out", tmp_path / "fit.csv"]
    code, out, err = run(capsys, *argv)
    assert code == 0, err
    assert out.startswith("capturing 1 frame(s), 4 cameras, 100 mm voxels") and "(the rig's common view)" in out
    _, truth = read_poses(walk / "poses.csv")
    frames, fitted = read_poses(tmp_path / "fit.csv")
    shift = torch.tensor(SHIFT, dtype=truth.dtype)
    assert frames == [30] and (fitted[0, :3] - truth[0, :3] - shift).norm() < 0.05
    code, _, err = run(capsys, *argv, "--place", "origin")
    assert code == 2 and "frame 30: the carved hull is empty" in err


def test_carve_and_capture_refusals(studio, tmp_path, capsys):
    """--place rig without a meeting point, or with a per-frame calibration folder, and an empty common view:
    exit 2, naming the rig and what to do."""
    walk = studio / "walk"
    rig = read_calibration(walk / "calibration.toml")
    write_calibration(rig[[0]], tmp_path / "one.toml")
    (tmp_path / "frames").mkdir()
    write_calibration(rig, tmp_path / "frames" / "000030.toml")
    apart = make_rig(["a", "b"], [[0.0, 0, 1], [0.0, 0, 1]], [[5.0, 0, 1], [0, 5.0, 1]], [[0, 0, 1.0]] * 2,
                     [500.0] * 2, size=(128, 128))  # looking 90 degrees apart through 15-degree fields of view
    write_calibration(apart, tmp_path / "apart.toml")
    cases = [("capture", tmp_path / "one.toml", ["--place", "rig"], f"--place rig: rig {tmp_path / 'one.toml'}: its "
              "optical axes do not meet"),
             ("carve", tmp_path / "frames", ["--place", "rig"], "(a per-frame calibration folder) follows the subject"),
             ("carve", tmp_path / "apart.toml", [], f"no point is seen by every camera of {tmp_path / 'apart.toml'}")]
    for command, calib, extra, message in cases:
        tail = ["--heading", 0, "--out", tmp_path / "fit.csv"] if command == "capture" else []
        code, _, err = run(capsys, command, "--calib", calib, "--masks", walk / "masks", "--voxel", 50, *extra,
                           *tail)
        assert code == 2 and message in err and "Traceback" not in err, err
    assert "give --bounds" in err
    with pytest.raises(SystemExit) as stop:
        main(["carve", "--calib", str(walk / "calibration.toml"), "--masks", str(walk / "masks"), "--voxel", "50",
              "--place", "rig", "--bounds", *map(str, STUDIO_BOUNDS)])
    assert stop.value.code == 2 and "not allowed with argument" in capsys.readouterr().err


def test_carving_bounds_hold_the_common_view():
    """The default box holds what rig-info reports every camera sees, from the floor, in whole voxels from the
    active area's corner; for cameras standing on one side it reaches the point they look at."""
    rig = preset("P1+top")
    view = coverage.common_view(rig)
    for voxel in (0.05, 0.035):
        bounds = coverage.carving_bounds(rig, voxel)
        assert bounds is not None and bounds[2] == 0.0
        assert all(bounds[k] <= float(view.box[k]) and bounds[k + 3] >= float(view.box[k + 3]) for k in range(3))
        steps = [(b - STUDIO_BOUNDS[k % 3]) / voxel for k, b in enumerate(bounds)]
        assert np.allclose(steps, np.round(steps), atol=1e-9)
    wall = make_rig(["a", "b", "c"], [[-1.0, -3, 1.5], [0.0, -3, 1.5], [1.0, -3, 1.5]], [[0.0, 1, 1]] * 3,
                    [[0, 0, 1.0]] * 3, [400.0] * 3, size=(640, 480))
    bounds = coverage.carving_bounds(wall, 0.05)
    assert bounds is not None and bounds[1] < 1.0 < bounds[4] and bounds[3] - bounds[0] > 1.5
    assert coverage.seen_by(wall, torch.tensor([[0.0, 1.0, 1.0]], dtype=torch.float64)).all()


def test_view_of_a_render_folder_carves_where_its_cameras_look(studio, tmp_path, capsys):
    """``torchcap view`` of a lab's render folder takes carve's default bounds: the subject under the lab's
    cameras is inside them, where the old default (the active area at the origin) left it out."""
    import argparse

    from torchcap.cli import _view_bounds

    code, _, err = run(capsys, "render", "--motion", "walk", "--rig", studio / "lab.toml", "--place", "rig",
                       "--frames", "36:38", "--out", tmp_path / "lab", "--quiet")
    assert code == 0, err
    _, poses = read_poses(tmp_path / "lab" / "poses.csv")
    bounds = _view_bounds(argparse.Namespace(bounds=None, voxel=50.0), tmp_path / "lab")
    root = poses[:, :2]
    assert bool(((root >= torch.tensor(bounds[:2])) & (root <= torch.tensor(bounds[3:5]))).all())
    assert not bool(((root >= torch.tensor(STUDIO_BOUNDS[:2])) & (root <= torch.tensor(STUDIO_BOUNDS[3:5]))).all())
    given = _view_bounds(argparse.Namespace(bounds=[0, 0, 0, 1, 1, 1], voxel=50.0), tmp_path / "lab")
    assert tuple(given) == (0, 0, 0, 1, 1, 1)
