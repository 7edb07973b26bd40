"""What a rig sees (torchcap.cameras.coverage, torchcap rig-info): viewing directions, fields of view, the point
the optical axes pass nearest, and the common view, against hand-checked cases and a plain reference."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest
import torch

from torchcap.cameras import coverage
from torchcap.cameras.calibration import write_calibration
from torchcap.cameras.presets import preset
from torchcap.cameras.rig import make_rig
from torchcap.testing import random_rig


def _lab(target=(2.5, 1.0, 1.0)):
    """Four cameras in a 10 m hall's corners, all looking at ``target``: a lab whose origin is not where it looks."""
    centres = [[-1.0, -3.0, 2.5], [6.0, -3.0, 2.5], [6.0, 5.0, 2.5], [-1.0, 5.0, 2.5]]
    return make_rig([f"cam{i}" for i in range(4)], centres, [list(target)] * 4, [[0, 0, 1.0]] * 4, [500.0] * 4,
                    size=(640, 480))


def test_axes_meet_where_the_cameras_look():
    point, rms = coverage.axes_meeting_point(_lab())
    assert torch.allclose(point, torch.tensor([2.5, 1.0, 1.0], dtype=torch.float64), atol=1e-9) and rms < 1e-9
    # two skew axes: the midpoint of their common perpendicular, at half their distance
    rig = make_rig(["a", "b"], [[-5.0, 0, 0], [0, -5.0, 1.0]], [[5.0, 0, 0], [0, 5.0, 1.0]], [[0, 0, 1.0]] * 2,
                   [500.0] * 2)
    point, rms = coverage.axes_meeting_point(rig)
    assert torch.allclose(point, torch.tensor([0.0, 0.0, 0.5], dtype=torch.float64), atol=1e-9)
    assert math.isclose(rms, 0.5, rel_tol=1e-9)
    assert coverage.axes_meeting_point(rig[[0]]) is None
    parallel = make_rig(["a", "b"], [[0.0, 0, 0], [1.0, 0, 0]], [[0.0, 5, 0], [1.0, 5, 0]], [[0, 0, 1.0]] * 2,
                        [500.0] * 2)
    assert coverage.axes_meeting_point(parallel) is None


def test_directions_and_fields_of_view_by_hand():
    rig = _lab()
    d = coverage.viewing_directions(rig)
    expected = torch.tensor([2.5, 1.0, 1.0], dtype=torch.float64) - rig.centres
    assert torch.allclose(d, expected / expected.norm(dim=-1, keepdim=True), atol=1e-12)
    fov = coverage.fields_of_view(rig)  # f = 500 px, 640 x 480 centred: 2 atan(320 / 500), 2 atan(240 / 500)
    assert torch.allclose(fov[:, 0], torch.full((4,), 2 * math.degrees(math.atan(320 / 500)), dtype=torch.float64))
    assert torch.allclose(fov[:, 1], torch.full((4,), 2 * math.degrees(math.atan(240 / 500)), dtype=torch.float64))


def _seen_reference(rig, points: np.ndarray) -> np.ndarray:
    """Point by point and camera by camera: in front, pinhole and OpenCV distortion, inside the image."""
    out = np.zeros((len(rig), len(points)), dtype=bool)
    for c, p in itertools.product(range(len(rig)), range(len(points))):
        x = rig.R[c].numpy() @ points[p] + rig.t[c].numpy()
        if x[2] <= 0:
            continue
        a, b = x[0] / x[2], x[1] / x[2]
        k1, k2, p1, p2, k3 = rig.dist[c].numpy()
        r2 = a * a + b * b
        radial = 1 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3
        ad = a * radial + 2 * p1 * a * b + p2 * (r2 + 2 * a * a)
        bd = b * radial + p1 * (r2 + 2 * b * b) + 2 * p2 * a * b
        K = rig.K[c].numpy()
        u, v = K[0, 0] * ad + K[0, 1] * bd + K[0, 2], K[1, 1] * bd + K[1, 2]
        w, h = rig.sizes[c].tolist()
        out[c, p] = -0.5 <= u <= w - 0.5 and -0.5 <= v <= h - 0.5
    return out


@pytest.mark.parametrize("seed, distortion", [(0, False), (1, True), (2, True)])
def test_seen_by_matches_the_reference(seed, distortion):
    gen = torch.Generator().manual_seed(seed)
    rig = random_rig(gen, 4, distortion=distortion)
    near = (torch.rand(300, 3, generator=gen, dtype=torch.float64) - 0.5) * 6 + torch.tensor([0, 0, 1.0])
    behind = rig.centres[:, None] - 3 * coverage.viewing_directions(rig)[:, None] + torch.randn(4, 50, 3, generator=gen,
                                                                                                dtype=torch.float64)
    points = torch.cat([near, behind.reshape(-1, 3)])  # behind a camera: mirrored onto its image by the division
    seen = coverage.seen_by(rig, points)
    assert (seen.numpy() == _seen_reference(rig, points.numpy())).all()
    assert seen.any() and not seen.all()


def test_common_view_of_the_presets_holds_the_active_area():
    view = coverage.common_view(preset("P1+top"), spacing=0.1)
    x0, y0, z0, x1, y1, z1 = view.box.tolist()
    assert x0 < -2 and y0 < -2 and x1 > 2 and y1 > 2 and z0 == 0.0 and z1 > 2.2  # the 4 m x 4 m area, 2.2 m high
    fx0, fy0, fx1, fy1 = view.floor_box.tolist()
    assert -2.6 < fx0 < -2 and fx1 > 2
    # a lab looking 2.7 m from the origin: its floor area is around where it looks, not around the origin
    lab = coverage.common_view(_lab(), spacing=0.1)
    centre = (lab.floor_box[:2] + lab.floor_box[2:]) / 2
    assert (centre - torch.tensor([2.5, 1.0], dtype=torch.float64)).norm() < 0.5
    assert not bool(coverage.seen_by(_lab(), torch.tensor([[-1.5, -2.0, 1.0]], dtype=torch.float64)).all())


def test_rig_info_command(tmp_path, capsys):
    from torchcap.cli import main

    write_calibration(_lab(), tmp_path / "lab.toml")
    assert main(["rig-info", str(tmp_path / "lab.toml"), "--plot", str(tmp_path / "rig.png"), "--spacing", "10"]) == 0
    out = capsys.readouterr().out
    assert "| cam0 | -1.000, -3.000, 2.500 |" in out and "The optical axes pass nearest (2.500, 1.000, 1.000) m" in out
    assert "place = \"rig\"" in out  # 2.7 m from the origin: the hint
    assert (tmp_path / "rig.png").stat().st_size > 1000
    assert main(["rig-info", "P1+top", "--json", "--spacing", "10"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert len(data["cameras"]) == 5 and data["axes_meet"]["rms_m"] < 1e-9 and data["common_view"]["volume_m3"] > 30
    assert main(["rig-info", "ORT"]) == 2
    assert "follows the subject" in capsys.readouterr().err
    assert main(["rig-info", "P1", "--spacing", "0"]) == 2
    assert "--spacing must be positive" in capsys.readouterr().err
    assert main(["rig-info", "P1", "--spacing", "0.1"]) == 2  # 12 m x 12 m x 2 m at 1 mm: refused, not run
    assert "lattice points over the region" in capsys.readouterr().err
    assert main(["rig-info", "P1", "--region", "0", "0", "0", "-1", "1", "1"]) == 2
    assert "--region needs X0 < X1" in capsys.readouterr().err


def test_touching_edge_by_camera_size():
    masks = torch.zeros(3, 2, 8, 10, dtype=torch.bool)
    masks[0, 0, 3:5, 4:6] = True  # inside
    masks[1, 0, 0, 5] = True  # top row
    masks[2, 1, 5, 5] = True  # the last column of camera 1's own 6 x 6 image (the rest is padding)
    masks[2, 0, 4, 9] = True  # the last column of camera 0's 10 x 8 image
    sizes = torch.tensor([[10, 8], [6, 6]])
    assert coverage.touching_edge(masks, sizes).tolist() == [[False, False], [True, False], [True, True]]
    lines = coverage.edge_warnings(["a", "b"], coverage.touching_edge(masks, sizes))
    assert len(lines) == 2 and "camera a's image in 2 of 3 frames" in lines[0]


def test_capture_warns_where_the_subject_leaves_a_view(tmp_path, capsys):
    from PIL import Image

    from torchcap.cli import main

    assert main(["render", "--motion", "walk", "--rig", "P1", "--size", "96", "96", "--frames", "0:2", "--out",
                 str(tmp_path / "walk"), "--quiet"]) == 0
    assert "warning" not in capsys.readouterr().out
    path = tmp_path / "walk" / "masks" / "P1_2" / "000001.png"
    mask = np.asarray(Image.open(path)).copy()
    mask[40:50, 0] = 255  # the subject's arm out of the left edge
    Image.fromarray(mask).save(path)
    assert main(["capture", "--calib", str(tmp_path / "walk" / "calibration.toml"), "--masks",
                 str(tmp_path / "walk" / "masks"), "--voxel", "80", "--heading", "0", "--quiet", "--tracking", "paper",
                 "--out", str(tmp_path / "fit.csv")]) == 0
    out = capsys.readouterr().out
    assert "warning: the silhouette reaches the edge of camera P1_2's image in 1 of 2 frames" in out
    assert "P1_0's" not in out


# --- motions placed where a rig looks (place = "rig") -----------------------------------------------------------


@pytest.fixture
def lab_config(tmp_path):
    write_calibration(_lab(), tmp_path / "lab.toml")
    return tmp_path


def test_place_rig_config(lab_config):
    from torchcap import bodies
    from torchcap.errors import TorchcapError
    from torchcap.sweep.config import parse_config
    from torchcap.sweep.plan import plan

    raw = {"motions": [{"name": "walk", "place": "rig"}, "run"], "rigs": ["lab.toml", "P1"], "voxel_mm": [50]}
    config = parse_config(raw, base=lab_config)
    assert config.at_rig == ("walk",) and config.settings()["placement"] == {"walk": "rig", "run": "origin"}
    body = bodies.make("simple")
    moved, made = config.truth(body, "walk", "lab.toml"), body.motion("walk")
    centre = (moved[:, :2].amax(0) + moved[:, :2].amin(0)) / 2
    assert torch.allclose(centre, torch.tensor([2.5, 1.0], dtype=torch.float64), atol=1e-12)
    assert torch.equal(moved[:, 2:], made[:, 2:]) and torch.equal(config.truth(body, "run", "lab.toml"),
                                                                  body.motion("run"))
    assert config.bounds_for("walk", "lab.toml") == pytest.approx((0.5, -1.0, 0.0, 4.5, 3.0, 2.2))  # the area, moved
    assert config.bounds_for("run", "lab.toml") == config.carve_bounds
    tasks = plan(config)
    assert sorted({g[0] for g in t.groups} == {"lab.toml"} or {g[0] for g in t.groups} == {"P1"}
                  for t in tasks if t.motion == "walk") == [True, True]  # one rig per task: one truth per task
    again = parse_config({k: v for k, v in config.to_toml().items() if k != "base"}, base=lab_config)
    assert again.at_rig == ("walk",) and again.bounds is None
    assert parse_config({**raw, "place": "rig"}, base=lab_config).at_rig == ("walk", "run")
    from torchcap.motions.bvh import write_bvh

    write_bvh(body, made, 25.0, lab_config / "walk.bvh")  # a clip placed likewise
    clip = parse_config({**raw, "motions": [{"file": "walk.bvh", "place": "rig"}]}, base=lab_config)
    moved = clip.truth(body, "walk.bvh", "lab.toml")
    centre = (moved[:, :2].amax(0) + moved[:, :2].amin(0)) / 2
    assert clip.at_rig == ("walk.bvh",) and torch.allclose(centre, torch.tensor([2.5, 1.0], dtype=torch.float64))
    with pytest.raises(TorchcapError, match="follows the subject"):
        parse_config({**raw, "rigs": ["ORT"]}, base=lab_config)
    with pytest.raises(TorchcapError, match="key 'place'"):
        parse_config({**raw, "place": "there"}, base=lab_config)


def test_a_lab_looking_away_from_the_origin(lab_config):
    """The lab of ``_lab`` looks 2.7 m from the origin: the walk made at the origin leaves its views and is lost;
    placed where the cameras look, it is captured."""
    from torchcap.errors import TorchcapError
    from torchcap.sweep import run
    from torchcap.sweep.config import parse_config

    raw = {"motions": ["walk"], "rigs": ["lab.toml"], "voxel_mm": [50], "frames": "0:3",
           "fit": {"objective": "paper"}}
    errors = {}
    for place in ("origin", "rig"):
        table = run(parse_config({**raw, "place": place}, base=lab_config), lab_config / place, progress=False)
        errors[place] = table["posture_error_mm"].mean()
    assert errors["rig"] < 25 and errors["origin"] > 60, errors
    with pytest.raises(TorchcapError, match="different settings.*placement.walk"):
        run(parse_config({**raw, "place": "rig"}, base=lab_config), lab_config / "origin", progress=False)


def test_sweeps_say_where_the_subject_leaves_a_view(lab_config):
    """The lab's walk made at the origin leaves two cameras' views: the results count the cameras per frame, the
    report and the command say so; placed at the rig, nothing is said."""
    from torchcap.report import write_report
    from torchcap.report.summary import edge_notes
    from torchcap.sweep import run
    from torchcap.sweep.config import parse_config

    raw = {"motions": ["walk"], "rigs": ["lab.toml"], "voxel_mm": [80], "frames": "0:2",
           "fit": {"objective": "paper", "max_iterations": 10}}
    away = run(parse_config(raw, base=lab_config), lab_config / "away", progress=False)
    assert (away["edge_cameras"] > 0).all()
    notes = edge_notes(away)
    assert len(notes) == 1 and notes[0].startswith("walk, lab.toml: silhouettes reach an image's edge in 2 of 2")
    assert "## Subjects leaving the views" in write_report(lab_config / "away", views=False).read_text()
    placed = run(parse_config({**raw, "place": "rig"}, base=lab_config), progress=False)
    assert (placed["edge_cameras"] == 0).all() and edge_notes(placed) == []
    assert edge_notes(away.drop(columns="edge_cameras")) == []  # an older sweep's results: nothing to say
