"""The 3D viewer: the arrays it shows, the page that carries them, the command, the report's page, a real browser."""

import base64
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from torchcap.bodies import make
from torchcap.cameras import RigBatch
from torchcap.cameras.projection import project
from torchcap.cameras.rig import make_rig
from torchcap.cli import main
from torchcap.io import read_poses, write_poses
from torchcap.testing import page_array as array
from torchcap.testing import page_json
from torchcap.view import build_sequence, render_page
from torchcap.view.scene import frusta, to_mm

ACTIVE = (-2.0, -2.0, 0.0, 2.0, 2.0, 2.2)


# --- the arrays ---------------------------------------------------------------------------------------


def test_frustum_corners_hand_checked():
    # a camera 5 m from its target along -y, up z, f = 500 px, 401 x 301 px: the principal point is (200, 150)
    rig = make_rig(["c"], [[0.0, -5.0, 1.0]], [[0.0, 0.0, 1.0]], [[0.0, 0.0, 1.0]], [500.0], size=(401, 301))
    f = frusta(rig, centre=(0.0, 0.0, 1.0), fraction=0.12)  # depth 0.6 m
    assert f.shape == (1, 5, 3)
    np.testing.assert_allclose(f[0, 0], [0.0, -5.0, 1.0], atol=1e-12)
    # top-left corner (-0.5, -0.5): ray (-200.5 / 500, -150.5 / 500, 1); camera x is world +x, camera y world -z
    np.testing.assert_allclose(f[0, 1], [-0.6 * 0.401, -4.4, 1.0 + 0.6 * 0.301], atol=1e-12)
    np.testing.assert_allclose(f[0, 3], [0.6 * 0.401, -4.4, 1.0 - 0.6 * 0.301], atol=1e-12)


def test_frustum_corners_project_to_the_image_corners():
    from torchcap.cameras.presets import preset

    rig = preset("P1+top", size=(640, 480))
    f = torch.from_numpy(frusta(rig, centre=(0.0, 0.0, 1.1)))
    for c in range(len(rig)):
        uv, depth = project(f[c, 1:][None], RigBatch.stack([rig[c]]))
        corners = [[-0.5, -0.5], [639.5, -0.5], [639.5, 479.5], [-0.5, 479.5]]
        np.testing.assert_allclose(uv[0, 0].numpy(), corners, atol=1e-6)
        assert (depth > 0).all()


def test_millimetres_round_and_saturate():
    out = to_mm(np.array([[0.0004, -0.0006, 1.2346], [40.0, -40.0, 0.0]]))
    assert out.dtype == np.int16
    assert out.tolist() == [[0, -1, 1235], [32767, -32767, 0]]


# --- the page ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def walk():
    from torchcap.testing import rendered_walk

    return rendered_walk(2, (0.05,))


def test_page_carries_every_array_exactly_once(walk):
    body, poses, rig, _, hulls = walk
    fitted = poses.clone()
    fitted[:, 0] += 0.05
    seqs = [build_sequence(f"row {k} </script><b>", body, [0, 1], poses, fitted if k else None, [rig, rig], hulls,
                           ACTIVE, {"posture error mm": [1.5, float("nan")]}) for k in range(2)]
    html = render_page(seqs, "a & b </script>")
    assert html.count("</script>") == 3  # the three script elements; titles cannot close one
    data = page_json(html)
    assert data["title"] == "a & b </script>"
    s0, s1 = data["sequences"]
    assert s0["faces"] == s1["faces"] and s0["true"] == s1["true"]  # stored once
    assert s0["fitted"] is None
    mesh = body.posed_mesh(poses[1])
    np.testing.assert_array_equal(array(data, s1["faces"]), mesh.faces)
    np.testing.assert_array_equal(array(data, s1["true"])[1], np.rint(mesh.vertices * 1000))
    np.testing.assert_array_equal(array(data, s1["fitted"])[1], np.rint(body.posed_mesh(fitted[1]).vertices * 1000))
    voxels = array(data, s1["voxels"])
    counts = s1["voxelCounts"]
    assert counts == [h.boundary_voxels for h in hulls]
    np.testing.assert_array_equal(voxels[counts[0]:], hulls[1].boundary_index.numpy())
    assert s1["figures"]["posture error mm"] == [1.5, None]
    assert s1["voxel"] == 0.05 and s1["origin"] == list(hulls[0].grid.origin)
    np.testing.assert_array_equal(array(data, s1["frusta"])[0], to_mm(frusta(rig, (0.0, 0.0, 1.1))))


def test_page_fetches_nothing(walk):
    body, poses, rig, _, hulls = walk
    html = render_page([build_sequence("w", body, [0], poses[:1], None, [rig], hulls[:1], ACTIVE)], "w")
    assert not re.search(r"<(script|link|img|iframe)[^>]*\b(src|href)=", html)
    viewer = (Path(__file__).parents[1] / "torchcap/view/static/viewer.js").read_text()
    assert "fetch(" not in viewer and "import(" not in viewer and "XMLHttpRequest" not in viewer


# --- the command on a render folder ---------------------------------------------------------------


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """A render folder of 3 walk frames, a fitted file (the truth with the right upper arm swung 0.5 rad further
    and the body lifted 8 cm at frames 1 and 2), and the page of both at 35 mm."""
    out = tmp_path_factory.mktemp("view")
    folder = out / "walk"
    assert main(["render", "--motion", "walk", "--rig", "P1+top", "--out", str(folder), "--frames", "0:3"]) == 0
    frames, poses = read_poses(folder / "poses.csv", "simple")
    body = make("simple")
    fitted = poses.clone()
    arm = body.parameter_names().index("right_upper_arm_x")
    fitted[1:, arm] += 0.5
    fitted[1:, 2] += 0.08  # and lifted 8 cm: red shows above the truth from any camera above the floor
    write_poses(fitted, out / "fitted.csv", frames)
    page = out / "view.html"
    assert main(["view", str(folder), "--fitted", str(out / "fitted.csv"), "--out", str(page)]) == 0
    return folder, out / "fitted.csv", page, poses, fitted


def test_view_of_a_render_folder(rendered):
    from torchcap.cameras.presets import preset
    from torchcap.carving.carve import carve
    from torchcap.carving.grid import VoxelGrid

    folder, _, page, poses, fitted = rendered
    data = page_json(page.read_text())
    (seq,) = data["sequences"]
    assert seq["frames"] == [0, 1, 2]
    body = make("simple")
    errors = body.posture_error(poses, fitted).tolist()
    assert errors[0] == 0 and errors[1] > 5
    np.testing.assert_allclose(seq["figures"]["posture error mm"], errors, atol=1e-3)
    hulls = carve(body.render(poses, preset("P1+top")), RigBatch.stack([preset("P1+top")] * 3),
                  [VoxelGrid.from_bounds(voxel_size=0.035)])
    ratios = [h.volume_m3 / float(v) for h, v in zip(hulls, body.true_volume(poses))]
    np.testing.assert_allclose(seq["figures"]["volume ratio"], ratios, atol=1e-3)
    assert seq["voxelCounts"] == [h.boundary_voxels for h in hulls]
    assert seq["cameras"] == preset("P1+top").names


def test_view_frames_and_no_fit(rendered, tmp_path, capsys):
    folder = rendered[0]
    assert main(["view", str(folder), "--frames", "1:3", "--out", str(tmp_path / "v.html")]) == 0
    (seq,) = page_json((tmp_path / "v.html").read_text())["sequences"]
    assert seq["frames"] == [1, 2] and seq["fitted"] is None and "posture error mm" not in seq["figures"]


def test_page_of_a_42_frame_walk_stays_small(rendered, tmp_path):
    """Bytes per frame measured on 1 and 3 frames at 20 mm, extrapolated to the 42-frame walk (the full
    page is built in test_page_of_the_whole_walk, a slow test)."""
    folder, fitted = rendered[0], rendered[1]
    sizes = []
    for frames in ("0:1", "0:3"):
        out = tmp_path / f"{frames.replace(':', '_')}.html"
        assert main(["view", str(folder), "--fitted", str(fitted), "--voxel", "20", "--frames", frames,
                     "--out", str(out)]) == 0
        sizes.append(out.stat().st_size)
    per_frame = (sizes[1] - sizes[0]) / 2
    assert per_frame > 0
    assert sizes[0] + 41 * per_frame < 5e6, (sizes, per_frame)


@pytest.mark.slow
def test_page_of_the_whole_walk(tmp_path):
    folder = tmp_path / "walk"
    assert main(["render", "--motion", "walk", "--rig", "P1+top", "--out", str(folder)]) == 0
    page = tmp_path / "walk.html"
    assert main(["view", str(folder), "--fitted", str(folder / "poses.csv"), "--voxel", "20", "--out", str(page)]) == 0
    assert len(page_json(page.read_text())["sequences"][0]["frames"]) == 42
    assert page.stat().st_size < 5e6


@pytest.mark.parametrize("args, message", [
    (["nowhere"], "nowhere not found"),
    (["{empty}"], "neither a sweep folder"),
    (["{folder}", "--row", "1"], "--row picks a row of a sweep folder"),
    (["{folder}", "--fitted", "{missing}"], "not found"),
    (["{folder}", "--fitted", "{folder}/calibration.toml"], "is not a poses CSV"),
    (["{folder}", "--fitted", "{folder}/../view.html"], "is not a poses CSV"),
    (["{folder}", "--frames", "7:9"], "--frames 7:9 selects none"),
    (["{folder}", "--out", "{missing}/v.html"], "does not exist"),
    (["{folder}", "--out", "v.png"], "the suffix must be one of .html, .htm"),
])
def test_view_bad_input(rendered, tmp_path, capsys, args, message):
    (tmp_path / "empty").mkdir()
    names = {"folder": str(rendered[0]), "empty": str(tmp_path / "empty"), "missing": str(tmp_path / "missing")}
    assert main(["view"] + [a.format(**names) for a in args] + ([] if "--out" in args else
                                                                ["--out", str(tmp_path / "v.html")])) == 2
    err = capsys.readouterr().err
    assert err.startswith("torchcap: error:") and message in err and "Traceback" not in err


# --- a sweep folder and its report -------------------------------------------------------------------


@pytest.fixture(scope="module")
def sweep_dir(tmp_path_factory):
    from torchcap.report import write_report
    from torchcap.sweep import run

    out = tmp_path_factory.mktemp("sweep")
    config = out / "s.toml"
    config.write_text('motions = ["walk"]\nrigs = ["P1+top", "P1"]\nvoxel_mm = [50]\nframes = "0:3"\n'
                      '[fit]\nobjective = ["paper"]\ntracking = "paper"\n')
    run(config, out / "run")
    write_report(out / "run")
    return out / "run"


def test_report_links_the_best_and_worst_frames_of_every_row(sweep_dir):
    import pandas as pd

    from torchcap.cameras.presets import preset
    from torchcap.carving.carve import carve
    from torchcap.carving.grid import VoxelGrid

    report = (sweep_dir / "report.md").read_text()
    links = re.findall(r"\[(P1\+top|P1), 50 mm\]\(views\.html#seq=(\d+)\)", report)
    assert sorted(links) == [("P1", "1"), ("P1+top", "0")]
    data = page_json((sweep_dir / "views.html").read_text())
    results = pd.read_csv(sweep_dir / "results.csv")
    poses = pd.read_csv(sweep_dir / "poses.csv")
    body = make("simple")
    for rig, k in links:
        seq = data["sequences"][int(k)]
        rows = results[results["rig"] == rig].set_index("frame")["posture_error_mm"]
        best, worst = int(rows.idxmin()), int(rows.idxmax())
        assert seq["title"].startswith(f"walk, {rig}, 50 mm, paper")
        assert seq["frames"] == list(dict.fromkeys([best, worst]))
        np.testing.assert_allclose(seq["figures"]["posture error mm"], rows.loc[seq["frames"]], atol=1e-3)
        stored = poses[poses["rig"] == rig].set_index("frame").loc[seq["frames"], body.parameter_names()]
        expect = to_mm(body.posed_mesh(torch.tensor(stored.to_numpy()[-1])).vertices)
        np.testing.assert_array_equal(array(data, seq["fitted"])[-1], expect)
        assert seq["cameras"] == preset(rig).names
        # P1's silhouettes were cut from P1+top's (its cameras are a subset): its hulls are still P1's own
        hulls = carve(body.render(body.motion("walk")[seq["frames"]], preset(rig)),
                      RigBatch.stack([preset(rig)] * len(seq["frames"])), [VoxelGrid.from_bounds(voxel_size=0.05)])
        assert seq["voxelCounts"] == [h.boundary_voxels for h in hulls]


def test_view_of_a_sweep_row(sweep_dir, tmp_path, capsys):
    out = tmp_path / "row.html"
    assert main(["view", str(sweep_dir), "--row", "walk,P1", "--frames", "1:3", "--out", str(out)]) == 0
    (seq,) = page_json(out.read_text())["sequences"]
    assert seq["title"] == "walk, P1, 50 mm, paper" and seq["frames"] == [1, 2]
    assert main(["view", str(sweep_dir), "--row", "1", "--out", str(out)]) == 0
    assert page_json(out.read_text())["sequences"][0]["title"] == "walk, P1, 50 mm, paper"
    for bad, message in ((["--row", "5"], "the sweep has 2 row(s): 0: walk,P1+top,50,paper"),
                         (["--row", "run"], "matches no row"), (["--fitted", "x.csv"], "--fitted is for render")):
        assert main(["view", str(sweep_dir), *bad, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert message in err, err


# --- a real browser ------------------------------------------------------------------------------------------

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
BROWSER_FLAGS = ["--headless=new", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
                 "--enable-unsafe-swiftshader", "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--no-first-run"]


def _colour_pixels(png: bytes) -> tuple[int, int]:
    """Pixels of the true dummy's blue and the fitted dummy's red (any shade the lighting gives) in a screenshot."""
    import io

    from PIL import Image

    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    return int(((b > r + 60) & (b > g + 30)).sum()), int(((r > g + 70) & (r > b + 70)).sum())


def test_viewer_in_a_real_browser(rendered, tmp_path):
    """Headless Chromium opens the page (software WebGL), shows both dummies, and the slider changes the picture."""
    if CHROMIUM is None:
        if os.environ.get("TORCHCAP_NO_BROWSER"):
            pytest.skip("TORCHCAP_NO_BROWSER is set and no chromium is installed")
        pytest.fail("chromium not found: `make test` installs it (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    page_path = rendered[2]
    errors: list[str] = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=BROWSER_FLAGS)
        page = browser.new_page(viewport={"width": 900, "height": 650})
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(page_path.as_uri() + "#frame=2")
        page.wait_for_function("document.body.dataset.ready", timeout=60_000)
        assert page.evaluate("document.body.dataset.ready") == "true", errors
        # the canvas's own pixels (the panel's colour swatches lie over it in a screenshot of the page)
        def canvas():
            url = page.evaluate("document.querySelector('canvas').toDataURL('image/png')")
            return base64.b64decode(url.split(",", 1)[1])

        at_2 = canvas()
        blue, red = _colour_pixels(at_2)
        assert blue > 300 and red > 300, (blue, red)  # frame 2's fitted arm is swung away from the truth's
        assert "frame 2 (3 of 3)" in page.locator("#readout").text_content()
        page.locator("#slider").fill("0")
        at_0 = canvas()
        assert "frame 0 (1 of 3)" in page.locator("#readout").text_content()
        changed = np.abs(np.asarray(_decode(at_0), int) - np.asarray(_decode(at_2), int)).sum(-1) > 30
        assert changed.sum() > 200, changed.sum()
        (tmp_path / "viewer.png").write_bytes(page.screenshot())
        browser.close()
    assert not errors, errors


def _decode(png: bytes):
    import io

    from PIL import Image

    return Image.open(io.BytesIO(png)).convert("RGB")


def test_view_command_help_and_console_script():
    result = subprocess.run([sys.executable, "-m", "torchcap", "view", "--help"], capture_output=True, text=True)
    assert result.returncode == 0 and "--fitted" in result.stdout and "examples:" in result.stdout


def test_the_bundle_exports_every_three_name_the_viewer_uses():
    static = Path(__file__).parents[1] / "torchcap/view/static"
    used = set(re.findall(r"THREE\.([A-Za-z0-9]+)", (static / "viewer.js").read_text()))
    exported = set(re.findall(r"\b([A-Z][A-Za-z0-9]+)\b", (static / "three-entry.js").read_text()))
    assert used <= exported, used - exported
    bundle = (static / "three.min.js").read_text()
    assert bundle.startswith("var THREE=") and all(f"{name}:()=>" in bundle for name in used)
