import math

import pytest
import torch

from torchcap.cameras.calibration import read_calibration, write_calibration
from torchcap.cameras.presets import preset
from torchcap.errors import TorchcapError
from torchcap.testing import random_rig

GOOD = """
[cam_0]
name = "cam0"
size = [1920.0, 1080.0]
matrix = [[1500.0, 0.0, 959.5], [0.0, 1500.0, 539.5], [0.0, 0.0, 1.0]]
distortions = [0.01, -0.002, 0.0, 0.0, 0.0]
rotation = [0.1, -0.2, 0.3]
translation = [0.5, -0.25, 4.0]
fisheye = false

[cam_1]
name = "portrait"
size = [1080.0, 1920.0]
matrix = [[1400.0, 0.0, 539.5], [0.0, 1410.0, 959.5], [0.0, 0.0, 1.0]]
distortions = [0.0, 0.0, 0.0, 0.0, 0.0]
rotation = [0.0, 1.5, 0.0]
translation = [0.0, 0.0, 5.0]

[metadata]
adjusted = false
"""


def test_read_then_write_gives_same_values(tmp_path):
    import tomllib

    path = tmp_path / "calibration.toml"
    path.write_text(GOOD)
    rig = read_calibration(path)
    assert rig.names == ["cam0", "portrait"]
    assert rig.sizes.tolist() == [[1920, 1080], [1080, 1920]]
    out = tmp_path / "again.toml"
    write_calibration(rig, out)
    a, b = tomllib.loads(GOOD), tomllib.loads(out.read_text())
    for key in ("cam_0", "cam_1"):
        for field in ("name", "size", "matrix", "distortions", "rotation", "translation"):
            assert a[key][field] == b[key][field], (key, field)


def test_round_trip_of_generated_rigs_float64(tmp_path):
    gen = torch.Generator().manual_seed(0)
    for rig in (preset("P1+top"), random_rig(gen, 4, distortion=True)):
        write_calibration(rig, tmp_path / "c.toml")
        back = read_calibration(tmp_path / "c.toml")
        for name in ("K", "R", "t", "dist"):
            assert torch.allclose(getattr(back, name), getattr(rig, name), atol=1e-12, rtol=0), name
        write_calibration(back, tmp_path / "d.toml")
        assert (tmp_path / "c.toml").read_text() == (tmp_path / "d.toml").read_text()


def _broken(tmp_path, old, new):
    path = tmp_path / "bad.toml"
    assert old in GOOD
    path.write_text(GOOD.replace(old, new, 1))
    return path


@pytest.mark.parametrize("old,new,message", [
    ('translation = [0.5, -0.25, 4.0]\n', "", "missing translation"),
    ("matrix = [[1500.0, 0.0, 959.5], [0.0, 1500.0, 539.5], [0.0, 0.0, 1.0]]",
     "matrix = [[1500.0, 0.0], [0.0, 1500.0]]",
     "matrix must have shape"),
    ("rotation = [0.1, -0.2, 0.3]", "rotation = [0.1, nan, 0.3]", "non-finite"),
    ("rotation = [0.1, -0.2, 0.3]", "rotation = [[1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 1.0]]", "not a rotation"),
    ("rotation = [0.1, -0.2, 0.3]", "rotation = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]",
     "not a rotation"),
    ("size = [1920.0, 1080.0]", "size = [1920.0]", "size must have shape"),
    ("size = [1920.0, 1080.0]", "size = [1920.0, -5.0]", "positive whole numbers"),
    ("distortions = [0.01, -0.002, 0.0, 0.0, 0.0]", "distortions = [0.01]", "distortions must be 4 or 5"),
    ("translation = [0.5, -0.25, 4.0]", 'translation = ["a", 1, 2]', "translation must be numbers"),
    ('name = "portrait"', 'name = "cam0"', "unique"),
    ("fisheye = false", "fisheye = true", "fisheye"),
    ("[cam_0]", "[cam_0", "not valid TOML"),
])
def test_malformed_files_name_the_problem(tmp_path, old, new, message):
    with pytest.raises(TorchcapError, match=message):
        read_calibration(_broken(tmp_path, old, new))


def test_missing_file_and_no_cameras(tmp_path):
    with pytest.raises(TorchcapError, match="not found"):
        read_calibration(tmp_path / "nope.toml")
    (tmp_path / "empty.toml").write_text("[metadata]\nx = 1\n")
    with pytest.raises(TorchcapError, match="no \\[cam_N\\] tables"):
        read_calibration(tmp_path / "empty.toml")


def test_rotation_matrix_form_accepted(tmp_path):
    c, s = math.cos(0.3), math.sin(0.3)
    matrix = f"rotation = [[{c}, {-s}, 0.0], [{s}, {c}, 0.0], [0.0, 0.0, 1.0]]"
    path = _broken(tmp_path, "rotation = [0.1, -0.2, 0.3]", matrix)
    rig = read_calibration(path)
    assert torch.allclose(rig.rotation_vectors()[0], torch.tensor([0.0, 0.0, 0.3], dtype=torch.float64), atol=1e-12)
