"""``render --images``, ``masks`` on folders and videos, and the whole real path on a virtual studio."""

import json

import numpy as np
import pytest

from torchcap.cli import main
from torchcap.imaging.segment import iou
from torchcap.imaging.sources import read_image
from torchcap.io import read_mask


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def shoot(tmp_path_factory):
    out = tmp_path_factory.mktemp("shoot")
    assert main(["render", "--motion", "walk", "--rig", "P1+top", "--size", "256", "256", "--frames", "0:3",
                 "--images", "--quiet", "--out", str(out)]) == 0
    return out


def test_render_images_writes_what_a_shoot_gives(shoot):
    names = sorted(p.name for p in (shoot / "masks").iterdir())
    assert names == sorted(p.name for p in (shoot / "images").iterdir())
    for name in names:
        pictures = sorted((shoot / "images" / name).glob("*.png"))
        assert [p.name for p in pictures] == ["000000.png", "000001.png", "000002.png"]
        image = read_image(pictures[0])
        assert image.shape == (256, 256, 3) and image.dtype == np.uint8 and image.std() > 5
        assert read_image(shoot / "background" / f"{name}.png").shape == (256, 256, 3)
        rows = (shoot / "target" / "pixels" / f"{name}.csv").read_text().splitlines()
        assert rows[0] == "id,u,v" and len(rows) > 100
    assert (shoot / "target" / "world.csv").read_text().splitlines()[0] == "id,x,y,z"


def test_render_images_refuses_a_rig_that_moves(tmp_path, capsys):
    code, _, err = run(capsys, "render", "--motion", "walk", "--rig", "ORT", "--frames", "0:1", "--images",
                       "--out", tmp_path / "x")
    assert code == 2 and "background" in err


def _ious(exact, cut):
    return [iou(read_mask(cut / f.parent.name / f.name)[0], read_mask(f)[0]) for f in sorted(exact.glob("*/*.png"))]


def test_masks_from_pictures_and_plates(shoot, tmp_path, capsys):
    code, out, err = run(capsys, "masks", "--images", shoot / "images", "--background", shoot / "background",
                         "--shadows", "--calib", shoot / "calibration.toml", "--out", tmp_path / "cut", "--quiet")
    assert code == 0, err
    assert "cut 15 picture(s) of 5 camera(s)" in out
    ious = _ious(shoot / "masks", tmp_path / "cut")
    assert len(ious) == 15 and np.median(ious) >= 0.97 and min(ious) >= 0.9, ious
    # the calibrate command reads the image sizes from the same pictures
    t = shoot / "target"
    code, out, err = run(capsys, "calibrate", "--points", t / "world.csv", "--pixels", t / "pixels", "--images",
                         shoot / "images", "--out", tmp_path / "est.toml", "--json")
    assert code == 0, err and all(r["rms_px"] < 0.4 for r in json.loads(out))


def _video(folder, name, frames):
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(folder / f"{name}.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 25, (w, h))
    for f in frames:
        writer.write(np.ascontiguousarray(f[..., ::-1]))
    writer.release()


def test_masks_from_videos_with_a_median_background(tmp_path, capsys):
    """A subject square moving over a textured plate: the median of the frames is the plate, the masks the
    squares (video compression moves edges by a pixel at most)."""
    rng = np.random.default_rng(0)
    plate = (80 + 60 * rng.random((64, 80, 1)) * np.ones(3)).astype(np.uint8)
    frames, truth = [], []
    for k in range(7):
        image, mask = plate.copy(), np.zeros((64, 80), bool)
        mask[20:40, 5 + 9 * k:25 + 9 * k] = True
        image[mask] = (200, 40, 40)
        frames.append(image)
        truth.append(mask)
    _video(tmp_path / "videos", "cam0", frames)
    code, out, err = run(capsys, "masks", "--images", tmp_path / "videos", "--background", "median:7",
                         "--out", tmp_path / "cut", "--quiet")
    assert code == 0, err and "7 frame(s)" in out
    for k in range(7):
        cut = read_mask(tmp_path / "cut" / "cam0" / f"{k:06d}.png")[0]
        assert iou(cut, truth[k]) > 0.9


@pytest.mark.parametrize("case, message", [
    ("no background", "no background plate"), ("size", "calibration says"), ("unreadable", "cannot read image"),
    ("plate size", "its background is"), ("median", "median:N"), ("both", "both a folder"),
])
def test_masks_bad_input_names_the_file(shoot, tmp_path, capsys, case, message):
    import shutil

    images, background = tmp_path / "images", tmp_path / "background"
    shutil.copytree(shoot / "images", images)
    shutil.copytree(shoot / "background", background)
    extra = []
    if case == "no background":
        (background / "top.png").unlink()
    elif case == "size":
        from torchcap.cameras import presets
        from torchcap.cameras.calibration import write_calibration

        write_calibration(presets.preset("P1+top", (320, 240)), tmp_path / "other.toml")
        extra = ["--calib", tmp_path / "other.toml"]
    elif case == "unreadable":
        (images / "P1_0" / "000001.png").write_bytes(b"not a picture")
    elif case == "plate size":
        from PIL import Image

        Image.new("RGB", (100, 100)).save(background / "top.png")
    elif case == "median":
        background = "median:x"
    elif case == "both":
        (images / "top.avi").write_bytes(b"")
    code, _, err = run(capsys, "masks", "--images", images, "--background", background, "--out", tmp_path / "cut",
                       "--quiet", *extra)
    assert code == 2 and message in err and "Traceback" not in err, err


def test_the_whole_real_path_without_the_truth(tmp_path):
    """render --images, calibrate, masks, capture on a few frames, against the ideal path (reports/real-path has
    the whole walk at full size)."""
    from torchcap.report.real_path import main as real_path

    assert real_path([str(tmp_path), "--frames", "0:3", "--size", "384", "384"]) == 0
    results = json.loads((tmp_path / "results.json").read_text())
    assert max(r["centre_mm"] for r in results["calibration"]) < 10
    assert max(r["rotation_deg"] for r in results["calibration"]) < 0.1
    assert results["masks"]["median"] > 0.97
    post = results["posture_mm"]
    assert post["frames"] == 3 and post["above_ideal"] < 3.0 and post["real_mean"] < 15
    report = (tmp_path / "report.md").read_text()
    assert "real path" in report and f"{post['real_mean']:.2f}" in report
