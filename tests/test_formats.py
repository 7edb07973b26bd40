"""Calibration formats: EasyMocap's OpenCV YAML beside the anipose TOML, one reader for --calib and sweep rigs, and
translations in millimetres refused by both."""

import json
import math
import re
import tomllib

import pytest
import torch

from torchcap.cameras.calibration import read_calibration, write_calibration
from torchcap.cameras.easymocap import read_easymocap, write_easymocap
from torchcap.cameras.formats import read_rig_file
from torchcap.cameras.presets import preset
from torchcap.cli import main
from torchcap.errors import TorchcapError
from torchcap.io import first_rig, read_rigs
from torchcap.sweep.config import _is_path, fixed_rig
from torchcap.testing import random_rig

# EasyMocap's layout as write_camera writes it (CRLF lines, %YAML:1.0, quoted names, six decimals); camera 02 gives
# its distortion as D_02, which read_camera also takes
INTRI = """%YAML:1.0
---
names:
  - "01"
  - "02"
K_01: !!opencv-matrix
  rows: 3
  cols: 3
  dt: d
  data: [1500.000000, 0.000000, 959.500000, 0.000000, 1510.000000, 539.500000, 0.000000, 0.000000, 1.000000]
dist_01: !!opencv-matrix
  rows: 1
  cols: 5
  dt: d
  data: [0.010000, -0.002000, 0.000100, 0.000200, 0.000300]
H_01: 1080
W_01: 1920
K_02: !!opencv-matrix
  rows: 3
  cols: 3
  dt: d
  data: [1400.000000, 0.000000, 539.500000, 0.000000, 1400.000000, 959.500000, 0.000000, 0.000000, 1.000000]
D_02: !!opencv-matrix
  rows: 1
  cols: 5
  dt: d
  data: [0.000000, 0.000000, 0.000000, 0.000000, 0.000000]
H_02: 1920
W_02: 1080
"""

EXTRI = """%YAML:1.0
---
names:
  - "01"
  - "02"
R_01: !!opencv-matrix
  rows: 3
  cols: 1
  dt: d
  data: [0.000000, 0.000000, 0.000000]
Rot_01: !!opencv-matrix
  rows: 3
  cols: 3
  dt: d
  data: [1.000000, 0.000000, 0.000000, 0.000000, 1.000000, 0.000000, 0.000000, 0.000000, 1.000000]
T_01: !!opencv-matrix
  rows: 3
  cols: 1
  dt: d
  data: [0.500000, -0.250000, 4.000000]
R_02: !!opencv-matrix
  rows: 3
  cols: 1
  dt: d
  data: [0.000000, 1.570796, 0.000000]
Rot_02: !!opencv-matrix
  rows: 3
  cols: 3
  dt: d
  data: [0.000000, 0.000000, 1.000000, 0.000000, 1.000000, 0.000000, -1.000000, 0.000000, 0.000000]
T_02: !!opencv-matrix
  rows: 3
  cols: 1
  dt: d
  data: [0.000000, 1.000000, 5.000000]
"""


def _folder(tmp_path, intri=INTRI, extri=EXTRI, name="easymocap"):
    folder = tmp_path / name
    folder.mkdir(exist_ok=True)
    (folder / "intri.yml").write_bytes(intri.replace("\n", "\r\n").encode())
    (folder / "extri.yml").write_bytes(extri.replace("\n", "\r\n").encode())
    return folder


def _assert_same(a, b, atol=1e-12):
    assert a.names == b.names
    assert torch.equal(a.sizes, b.sizes)
    for name in ("K", "R", "t", "dist"):
        assert torch.allclose(getattr(a, name), getattr(b, name), atol=atol, rtol=0), name


def test_hand_written_easymocap_files_read_to_their_values(tmp_path):
    rig = read_easymocap(_folder(tmp_path))
    assert rig.names == ["01", "02"]
    assert rig.sizes.tolist() == [[1920, 1080], [1080, 1920]]  # (width, height) from W_, H_
    assert rig.K[0].tolist() == [[1500.0, 0.0, 959.5], [0.0, 1510.0, 539.5], [0.0, 0.0, 1.0]]
    assert rig.K[1, 1, 2] == 959.5
    assert rig.dist.tolist() == [[0.01, -0.002, 0.0001, 0.0002, 0.0003], [0.0] * 5]
    assert rig.t.tolist() == [[0.5, -0.25, 4.0], [0.0, 1.0, 5.0]]
    assert torch.equal(rig.R[0], torch.eye(3, dtype=torch.float64))
    quarter = torch.tensor([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]], dtype=torch.float64)
    assert torch.allclose(rig.R[1], quarter, atol=1e-6)  # a quarter turn about y, to six decimals
    assert rig.rotation_vectors()[1].tolist() == [0.0, 1.570796, 0.0]
    assert torch.allclose(rig.centres[1], -quarter.T @ torch.tensor([0.0, 1.0, 5.0], dtype=torch.float64), atol=1e-5)


def test_toml_to_yaml_to_toml_gives_the_same_values(tmp_path):
    gen = torch.Generator().manual_seed(3)
    for k, rig in enumerate((preset("P1+top"), random_rig(gen, 4, distortion=True))):
        write_calibration(rig, tmp_path / f"a{k}.toml")
        first = read_calibration(tmp_path / f"a{k}.toml")
        write_easymocap(first, tmp_path / f"yaml{k}")
        middle = read_easymocap(tmp_path / f"yaml{k}")
        _assert_same(middle, first)
        _assert_same(middle, rig)
        write_calibration(middle, tmp_path / f"b{k}.toml")
        # every number equal (OpenCV writes -0.0 as 0., so the texts may differ in a zero's sign)
        a, b = (tomllib.loads((tmp_path / f"{x}{k}.toml").read_text()) for x in "ab")
        assert a == b


def test_yaml_to_toml_to_yaml_gives_the_same_files(tmp_path):
    first = read_easymocap(_folder(tmp_path))
    write_calibration(first, tmp_path / "c.toml")
    middle = read_calibration(tmp_path / "c.toml")
    _assert_same(middle, first)
    write_easymocap(middle, tmp_path / "again")
    write_easymocap(first, tmp_path / "direct")
    _assert_same(read_easymocap(tmp_path / "again"), first)
    for name in ("intri.yml", "extri.yml"):
        assert (tmp_path / "again" / name).read_text() == (tmp_path / "direct" / name).read_text()


def test_image_size_from_the_file_or_the_caller(tmp_path):
    intri = "".join(line + "\n" for line in INTRI.splitlines() if not line.startswith(("H_", "W_")))
    folder = _folder(tmp_path, intri=intri)
    with pytest.raises(TorchcapError, match=r"intri.yml: camera 01: the image size is missing: add H_01: <height> "
                                            r"and W_01: <width>.*size=\(width, height\)"):
        read_easymocap(folder)
    assert read_easymocap(folder, size=(640, 480)).sizes.tolist() == [[640, 480], [640, 480]]
    full = _folder(tmp_path, name="full")
    assert read_easymocap(full, size=(640, 480)).sizes.tolist()[0] == [1920, 1080]  # the file's own size wins
    with pytest.raises(TorchcapError, match="size must be two positive whole numbers"):
        read_easymocap(folder, size=(640, 0))


def test_every_path_form_reads_the_same_rig(tmp_path):
    folder = _folder(tmp_path)
    rig = read_easymocap(folder)
    write_calibration(rig, tmp_path / "c.toml")
    for path in (folder, folder / "intri.yml", folder / "extri.yml", tmp_path / "c.toml"):
        _assert_same(read_rig_file(path), rig)
        _assert_same(first_rig(path), rig)
        rigs = read_rigs(path, [0, 1])
        assert len(rigs) == 2
        _assert_same(rigs[1], rig)
    for spec in ("easymocap/", "easymocap/intri.yml", "c.toml"):
        assert _is_path(spec)
        _assert_same(fixed_rig(spec, base=tmp_path), rig)
    assert _is_path("studio.yml") and _is_path("studio.yaml") and not _is_path("P1+top")
    (tmp_path / "empty").mkdir()
    with pytest.raises(TorchcapError, match="holds no <frame>.toml files"):
        first_rig(tmp_path / "empty")
    with pytest.raises(TorchcapError, match="without intri.yml"):
        read_rig_file(tmp_path / "empty")


def test_sweep_rigs_may_be_easymocap_folders(tmp_path):
    from torchcap.sweep import load_config
    from torchcap.sweep.run import _rigs_for

    write_easymocap(preset("P1+top"), tmp_path / "studio")
    (tmp_path / "sweep.toml").write_text('motions = ["walk"]\nrigs = ["studio/", "studio/intri.yml", "P1"]\n'
                                         "voxel_mm = [50]\n")
    config = load_config(tmp_path / "sweep.toml")  # reads every rig path to check it
    for spec in ("studio/", "studio/intri.yml"):
        rigs = _rigs_for(config, spec, torch.zeros(2, 32, dtype=torch.float64), [0, 1])
        assert len(rigs) == 2
        _assert_same(rigs[0], preset("P1+top"))
    (tmp_path / "sweep.toml").write_text('motions = ["walk"]\nrigs = ["nowhere/"]\nvoxel_mm = [50]\n')
    with pytest.raises(TorchcapError, match="key 'rigs'.*not found"):
        load_config(tmp_path / "sweep.toml")


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    out = tmp_path_factory.mktemp("render")
    assert main(["render", "--motion", "walk", "--rig", "P1+top", "--size", "64", "64", "--frames", "0:1", "--out",
                 str(out), "--quiet"]) == 0
    return out


def _carve_rows(capsys, calib, masks):
    capsys.readouterr()
    assert main(["carve", "--calib", str(calib), "--masks", str(masks), "--voxel", "60", "--json", "--quiet"]) == 0
    return [json.loads(line) for line in capsys.readouterr().out.strip().splitlines()]


def test_carve_reads_an_easymocap_folder_as_the_toml(rendered, tmp_path, capsys):
    write_easymocap(read_calibration(rendered / "calibration.toml"), tmp_path / "studio")
    rows = _carve_rows(capsys, rendered / "calibration.toml", rendered / "masks")
    assert len(rows) == 1 and all(r["inner_voxels"] + r["boundary_voxels"] > 0 for r in rows)
    assert _carve_rows(capsys, tmp_path / "studio", rendered / "masks") == rows  # its files: read_rig_file's test


def _millimetres(rig):
    return type(rig)(rig.names, rig.K, rig.R, rig.t * 1000.0, rig.dist, rig.sizes)


@pytest.mark.parametrize("kind", ["toml", "easymocap"])
def test_translations_in_millimetres_are_refused(tmp_path, kind, capsys):
    write = write_calibration if kind == "toml" else write_easymocap
    path = tmp_path / ("c.toml" if kind == "toml" else "studio")
    rig = preset("P1+top")
    write(rig, path)
    _assert_same(read_rig_file(path), rig)  # in metres: read
    far = rig[:]
    far.t = far.t * 15.0  # about 90 m away: an outdoor arena, still metres
    write(far, path)
    assert float(read_rig_file(path).centres.norm(dim=-1).max()) > 80
    write(_millimetres(rig), path)
    shown = path if kind == "toml" else path / "extri.yml"
    message = rf"{re.escape(str(shown))}: camera {rig.names[0]}'s centre is .* m from the origin"
    with pytest.raises(TorchcapError, match=message + ".*translations must be in metres.*divide them by 1000"):
        read_rig_file(path)
    assert main(["rig-info", str(path)]) == 2
    assert "divide them by 1000" in capsys.readouterr().err


def _edit(text, old, new):
    assert old in text, old
    return text.replace(old, new, 1)


K_02 = INTRI[INTRI.index("K_02"):INTRI.index("D_02")]


@pytest.mark.parametrize("file,old,new,message", [
    ("intri", K_02, "", r"intri.yml: camera 02: no K_02 \(its 3x3 intrinsics\)"),
    ("intri", "  rows: 3\n  cols: 3\n  dt: d\n  data: [1500.000000, 0.000000, 959.500000, 0.000000, 1510.000000, "
              "539.500000, 0.000000, 0.000000, 1.000000]",
     "  rows: 2\n  cols: 3\n  dt: d\n  data: [1500.0, 0.0, 959.5, 0.0, 1510.0, 539.5]",
     "intri.yml: camera 01: K_01 must be 3x3, got 2x3"),
    ("intri", "0.010000, -0.002000", ".nan, -0.002000", "intri.yml: camera 01: dist_01 has a non-finite number"),
    ("extri", "data: [0.500000, -0.250000, 4.000000]", "data: [0.5, -.Inf, 4.0]",
     "extri.yml: camera 01: T_01 has a non-finite number"),
    ("extri", "data: [0.500000, -0.250000, 4.000000]", "data: [0.5, -0.25, 4.0", r"extri.yml is not OpenCV YAML: line"),
    ("intri", "names:\n  - \"01\"\n  - \"02\"\n", "", "intri.yml has no names list"),
    ("intri", "names:\n  - \"01\"\n  - \"02\"\n", "names: 01\n", "intri.yml: names must be a list"),
    ("intri", "  - \"02\"\n", "  - \"01\"\n", "intri.yml: camera names must be unique, repeated: 01"),
    ("intri", "D_02", "E_02", r"intri.yml: camera 02: no dist_02 \(or D_02\)"),
    ("intri", "H_01: 1080", "H_01: -1080", "intri.yml: camera 01: H_01 must be a positive whole number"),
    ("intri", "W_02: 1080\n", "", "intri.yml: camera 02: has H_02 but no W_02"),
    ("intri", "cols: 5\n  dt: d\n  data: [0.010000, -0.002000, 0.000100, 0.000200, 0.000300]",
     "cols: 3\n  dt: d\n  data: [0.01, -0.002, 0.0001]", "dist_01 must be 1x5 or 5x1 or 1x4 or 4x1, got 1x3"),
    ("intri", "1500.000000, 0.000000, 959.500000, 0.000000, 1510.000000",
     "1500.0, 0.0, 959.5, 0.0, 1510.0, 0.0", "intri.yml: camera 01: K_01 is not a readable !!opencv-matrix"),
    ("intri", "W_02: 1080", "W_02: 1080\nK_03: 1", None),  # a key of no listed camera: ignored
    ("intri", "0.000000, 0.000000, 1.000000]\ndist_01", "0.000000, 0.000000, 2.000000]\ndist_01",
     r"K_01 must be \[\[fx, s, cx\], \[0, fy, cy\], \[0, 0, 1\]\]"),
    ("extri", "R_02", "X_02", None),  # Rot_02 alone gives the rotation
    ("extri", "data: [0.000000, 1.570796, 0.000000]", "data: [0.000000, 1.4, 0.000000]",
     "extri.yml: camera 02: R_02 and Rot_02 are different rotations"),
    ("extri", "data: [0.000000, 0.000000, 1.000000, 0.000000, 1.000000, 0.000000, -1.000000",
     "data: [0.000000, 0.000000, 1.000000, 0.000000, 2.000000, 0.000000, -1.000000",
     "extri.yml: camera 02: Rot_02 is not a rotation matrix"),
    ("extri", "T_02: !!opencv-matrix", "T_02x: !!opencv-matrix", r"extri.yml: camera 02: no T_02"),
    ("extri", "T_02: !!opencv-matrix\n  rows: 3\n  cols: 1\n  dt: d\n  data: [0.000000, 1.000000, 5.000000]",
     "T_02: [0.0, 1.0, 5.0]", "extri.yml: camera 02: T_02 must be an !!opencv-matrix .* got a list"),
    ("extri", "R_01", "Q_01", None),
    ("extri", "R_01: !!opencv-matrix", "R_01: !!opencv-matrix\n  rows: 3\n  cols: 1\nQ_01: !!opencv-matrix",
     "extri.yml: camera 01: R_01 is not a readable"),
    ("extri", "Rot_01: !!opencv-matrix", "Rot_01x: !!opencv-matrix", None),
    ("extri", "  data: [0.500000, -0.250000, 4.000000]", "\tdata: [0.5, -0.25, 4.0]", "extri.yml is not OpenCV YAML"),
])
def test_bad_easymocap_files_name_the_problem(tmp_path, file, old, new, message):
    intri = _edit(INTRI, old, new) if file == "intri" else INTRI
    extri = _edit(EXTRI, old, new) if file == "extri" else EXTRI
    folder = _folder(tmp_path, intri, extri)
    if message is None:
        _assert_same(read_easymocap(folder), read_easymocap(_folder(tmp_path, name="reference")), atol=1e-5)
        return
    with pytest.raises(TorchcapError, match=message):
        read_easymocap(folder)


def test_broken_and_missing_files_are_errors_not_tracebacks(tmp_path, capsys):
    folder = _folder(tmp_path)
    (folder / "extri.yml").unlink()
    with pytest.raises(TorchcapError, match=r"extri.yml not found"):
        read_easymocap(folder / "intri.yml")
    (folder / "extri.yml").write_bytes(b"\xff\xfe\x00 not text")
    with pytest.raises(TorchcapError, match="extri.yml is not OpenCV YAML: not UTF-8"):
        read_easymocap(folder)
    for text, message in (("", "extri.yml is empty"), ("hello", "extri.yml is not OpenCV YAML: line 1"),
                          ("%YAML:1.0\n- 1\n- 2\n", "extri.yml is not OpenCV YAML of keys")):
        (folder / "extri.yml").write_text(text)
        with pytest.raises(TorchcapError, match=message):
            read_easymocap(folder)
    with pytest.raises(TorchcapError, match="not an EasyMocap calibration"):
        read_easymocap(folder / "cameras.yml")
    assert main(["carve", "--calib", str(folder), "--masks", str(tmp_path), "--voxel", "50"]) == 2
    assert "extri.yml is not OpenCV YAML of keys" in capsys.readouterr().err


def test_names_that_do_not_survive_the_format_are_refused_on_writing(tmp_path):
    rig = preset("P1")[:2]
    for names, message in ((["cam.0", "b"], "OpenCV keys"), (["true", "b"], "read back from OpenCV YAML as"),
                           (["none", "b"], "read back")):
        rig.names = names
        with pytest.raises(TorchcapError, match=message):
            write_easymocap(rig, tmp_path / "out")
    assert not (tmp_path / "out").exists()
    rig.names = ["07", "cam 1"]  # a number-like name and a space survive
    write_easymocap(rig, tmp_path / "out")
    assert read_easymocap(tmp_path / "out").names == ["07", "cam 1"]
    bad = preset("P1")[:1]
    bad.K = bad.K.clone()
    bad.K[0, 0, 0] = math.inf
    with pytest.raises(TorchcapError, match="non-finite"):
        write_easymocap(bad, tmp_path / "inf")
