"""Cameras from known points: the linear estimate, the refinement, robustness, and every bad input."""

import math

import numpy as np
import pytest
import torch

from torchcap.cameras import presets
from torchcap.cameras.calibration import read_calibration, write_calibration
from torchcap.cameras.estimate import as_rig, calibrate, decompose, dlt
from torchcap.cameras.rig import Rig
from torchcap.cli import main
from torchcap.imaging.target import detect, studio_object, write_target


def _lens_rig(size=(512, 512)):
    rig = presets.preset("P1+top", size)
    dist = rig.dist.clone()
    dist[:, 0], dist[:, 1] = -0.08, 0.02
    return Rig(rig.names, rig.K, rig.R, rig.t, dist, rig.sizes, None)


def _target():
    return studio_object((0.0, 0.0))


def _as_dicts(points, rig, detections):
    world = {f"m{i:03d}": points[i].numpy() for i in range(len(points))}
    pixels = {n: {f"m{i:03d}": np.asarray(uv) for i, uv in d.items()} for n, d in zip(rig.names, detections)}
    return world, pixels


def _rotation_deg(a, b):
    return math.degrees(math.acos(max(-1.0, min(1.0, (float((a.T @ b).trace()) - 1) / 2))))


@pytest.mark.parametrize("seed", range(8))
def test_dlt_and_decomposition_recover_a_random_camera_exactly(seed):
    rng = np.random.default_rng(seed)
    K = np.array([[rng.uniform(300, 900), 0, rng.uniform(200, 300)], [0, 0, rng.uniform(200, 300)], [0, 0, 1]])
    K[1, 1] = K[0, 0] * rng.uniform(0.95, 1.05)
    axis = rng.normal(size=3)
    import cv2

    R, _ = cv2.Rodrigues(axis / np.linalg.norm(axis) * rng.uniform(0, math.pi))
    t = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(4, 8)])
    world = rng.uniform(-1, 1, size=(20, 3))
    cam = world @ R.T + t
    pixels = (cam @ K.T)[:, :2] / cam[:, 2:]
    K2, R2, t2 = decompose(dlt(world, pixels))
    assert np.allclose(K2, K, atol=1e-6 * K[0, 0]) and np.allclose(R2, R, atol=1e-8) and np.allclose(t2, t, atol=1e-7)
    assert np.linalg.det(R2) > 0


def test_noise_free_target_is_recovered_exactly():
    rig = _lens_rig()
    points = _target()
    world, pixels = _as_dicts(points, rig, detect(points, rig, 0.0))
    fits = calibrate(world, pixels, {n: (512, 512) for n in rig.names}, "k1k2", principal="free")
    est = as_rig(fits)
    assert torch.allclose(est.centres, rig.centres, atol=1e-5)
    assert torch.allclose(est.K, rig.K, rtol=1e-5)
    assert torch.allclose(est.dist[:, :2], rig.dist[:, :2], atol=1e-4)
    assert max(f.rms for f in fits) < 1e-4


def test_noisy_target_within_the_issue_targets():
    rig = _lens_rig()
    points = _target()
    world, pixels = _as_dicts(points, rig, detect(points, rig, 0.2, seed=5))
    fits = calibrate(world, pixels, {n: (512, 512) for n in rig.names}, "k1k2")
    est = as_rig(fits)
    for c, f in enumerate(fits):
        assert f.rms <= 0.32 and not f.dropped
        assert float((est.centres[c] - rig.centres[c]).norm()) <= 0.008
        assert _rotation_deg(est.R[c], rig.R[c]) <= 0.05
        assert abs(float(est.K[c, 0, 0] / rig.K[c, 0, 0]) - 1) <= 0.003


def test_a_mislabelled_point_is_dropped_and_does_not_ruin_the_camera():
    rig = _lens_rig()
    points = _target()
    world, pixels = _as_dicts(points, rig, detect(points, rig, 0.2, seed=2))
    swapped = pixels["P1_2"]
    a, b = list(swapped)[10], list(swapped)[200]
    swapped[a], swapped[b] = swapped[b], swapped[a]
    fit = calibrate(world, {"P1_2": swapped}, {"P1_2": (512, 512)}, "k1k2")[0]
    assert set(fit.dropped) == {a, b}
    assert fit.rms < 0.35
    assert float(np.linalg.norm(fit.centre - rig.centres[2].numpy())) < 0.01


def test_flat_object_needs_known_intrinsics():
    rig = _lens_rig()
    flat = torch.tensor([[x, y, 0.0] for x in np.linspace(-1.5, 1.5, 5) for y in np.linspace(-1.5, 1.5, 5)],
                        dtype=torch.float64)
    world, pixels = _as_dicts(flat, rig, detect(flat, rig, 0.1, seed=1))
    sizes = {n: (512, 512) for n in rig.names}
    from torchcap.errors import TorchcapError

    with pytest.raises(TorchcapError, match="coplanar"):
        calibrate(world, pixels, sizes)
    known = {n: (rig.K[i].numpy(), rig.dist[i].numpy(), False) for i, n in enumerate(rig.names)}
    est = as_rig(calibrate(world, pixels, sizes, intrinsics=known))
    assert float((est.centres - rig.centres).norm(dim=-1).max()) < 0.02


# --- the command -------------------------------------------------------------------------------


@pytest.fixture
def target_dir(tmp_path):
    rig = _lens_rig()
    points = _target()
    write_target(tmp_path / "target", points, rig, detect(points, rig, 0.2, seed=1))
    write_calibration(rig, tmp_path / "true.toml")
    return tmp_path


def _run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_calibrate_command_writes_a_calibration_carve_reads(target_dir, capsys):
    t = target_dir / "target"
    code, out, err = _run(capsys, "calibrate", "--points", t / "world.csv", "--pixels", t / "pixels", "--size", 512,
                          512, "--distortion", "k1k2", "--out", target_dir / "est.toml")
    assert code == 0, err
    assert "rms_px" in out and "P1_0" in out and "wrote" in out
    est, truth = read_calibration(target_dir / "est.toml"), read_calibration(target_dir / "true.toml")
    assert est.names == truth.names
    assert float((est.centres - truth.centres).norm(dim=-1).max()) < 0.01
    code, out, _ = _run(capsys, "calibrate", "--points", t / "world.csv", "--pixels", t / "pixels", "--size", 512,
                        512, "--out", target_dir / "est2.toml", "--json")
    import json

    rows = json.loads(out)
    assert code == 0 and [r["camera"] for r in rows] == truth.names and all(r["points"] >= 6 for r in rows)


def _write(path, text):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


@pytest.mark.parametrize("case, message", [
    ("few", "at least 6"), ("duplicate", "appears twice"), ("unknown", "not in the world points"),
    ("nan", "non-finite"), ("header", "header must be"), ("rms", "above --max-rms"),
    ("behind", "behind"), ("size", "image size"), ("mirrored-known", "disagree"),
])
def test_calibrate_bad_input_is_refused_with_the_problem_named(target_dir, capsys, case, message):
    t = target_dir / "target"
    world, pixels = t / "world.csv", t / "pixels"
    extra = ["--size", 512, 512]
    camera = pixels / "P1_0.csv"
    lines = camera.read_text().splitlines()
    if case == "few":
        camera.write_text("\n".join(lines[:6]) + "\n")
    elif case == "duplicate":
        camera.write_text("\n".join(lines + [lines[3]]) + "\n")
    elif case == "unknown":
        camera.write_text("\n".join(lines + ["zz9,10,10"]) + "\n")
    elif case == "nan":
        rows = world.read_text().splitlines()
        world.write_text("\n".join([rows[0], "m000,nan,0,0"] + rows[2:]) + "\n")
    elif case == "header":
        camera.write_text("name,x,y\n" + "\n".join(lines[1:]) + "\n")
    elif case == "rms":
        extra += ["--max-rms", 0.1]
    elif case == "behind":  # pixels mirrored top to bottom: only a camera looking away from the points has them
        rows = [lines[0]] + [f"{i},{u},{511 - float(v)}" for i, u, v in (r.split(",") for r in lines[1:])]
        camera.write_text("\n".join(rows) + "\n")
    elif case == "size":
        extra = []
    elif case == "mirrored-known":  # with the intrinsics known the pose fits a chance subset: refused
        rows = [lines[0]] + [f"{i},{u},{511 - float(v)}" for i, u, v in (r.split(",") for r in lines[1:])]
        camera.write_text("\n".join(rows) + "\n")
        extra += ["--intrinsics", target_dir / "true.toml"]
    code, _, err = _run(capsys, "calibrate", "--points", world, "--pixels", pixels, "--out", target_dir / "x.toml",
                        *extra)
    assert code == 2, err
    assert message in err and "Traceback" not in err
    if case in ("few", "duplicate", "unknown", "header"):
        assert "P1_0" in err
    assert not (target_dir / "x.toml").exists()


def test_a_point_a_few_pixels_off_is_dropped_by_the_refit():
    """4 px off passes RANSAC's loose threshold (the linear model has no lens); the refit's residuals catch it."""
    rig = _lens_rig()
    points = _target()
    world, pixels = _as_dicts(points, rig, detect(points, rig, 0.2, seed=4))
    seen = pixels["P1_0"]
    moved = list(seen)[50]
    seen[moved] = seen[moved] + np.array([4.0, 0.0])
    fit = calibrate(world, {"P1_0": seen}, {"P1_0": (512, 512)}, "k1k2")[0]
    assert fit.dropped == [moved] and fit.max_px < 1.0
