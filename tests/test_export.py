"""Motion export (torchcap.motions.points, torchcap.motions.export): every file read back by other means than its
writer (pandas, a TRC parser written here, ezc3d, a GLB parser and skinning written here, trimesh) and compared
with the body's own joints and surface."""

import json
import struct
import sys
import types

import ezc3d
import numpy as np
import pandas as pd
import pytest
import torch
import trimesh

from torchcap import bodies
from torchcap.bodies.simple.meshes import posture_mesh
from torchcap.bodies.simple.model import SimpleDummy
from torchcap.errors import TorchcapError
from torchcap.motions import export
from torchcap.motions.points import MERGE_DISTANCE_M, POINT_NAMES, candidate_key, joint_centres, point_layout

FPS = 29.97  # not a whole number: the rate must be written as given
# z up to y up written out independently of the module: a -90 degree turn about x
Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


class Renamed(SimpleDummy):
    """A body the export tables do not know (the simple dummy's kinematics under another name)."""

    name = "renamed-for-export"


@pytest.fixture(scope="module", params=["simple", "mesh"])
def body(request):
    return bodies.make(request.param)


@pytest.fixture(scope="module")
def walk(body):
    return body.motion("walk")[::8]  # a few frames spread over the motion


def candidates(body, poses):
    """``(T, 2J, 3)`` every segment's start then end, in segment order."""
    sk = body(poses)
    return torch.stack([sk.starts, sk.ends], 2).flatten(1, 2)


# --- joint centres ------------------------------------------------------------------------------------------
def test_joint_centres_are_the_merged_segment_ends(body, walk):
    names, points = joint_centres(body, walk)
    assert len(set(names)) == len(names) == points.shape[1] == {"simple": 15, "mesh": 20}[body.name]
    assert all(name.isidentifier() for name in names)  # no spaces, fit for TRC columns and C3D labels
    keys = {candidate_key(s, end) for s in body.segment_names for end in (False, True)}
    assert set(POINT_NAMES[body.name]) <= keys and set(names) == set(POINT_NAMES[body.name].values())
    # every segment end is one of the points in every frame (merged ones coincide through the motion), and no two
    # points coincide standing
    every = candidates(body, walk)
    gaps = (every[:, :, None] - points[:, None]).norm(dim=-1)  # (T, 2J, K)
    assert gaps.amin(-1).max() < 1e-9
    standing = joint_centres(body, body.standing_pose()[None])[1][0]
    apart = (standing[:, None] - standing[None]).norm(dim=-1) + torch.eye(len(names)) * 1.0
    assert apart.min() > MERGE_DISTANCE_M


def test_named_points_are_where_their_names_say():
    simple = bodies.make("simple")
    names, points = joint_centres(simple, simple.motion("run")[:3])
    sk = simple(simple.motion("run")[:3])
    seg = simple.segment_names.index
    for name, where in [("RKnee", sk.ends[:, seg("right thigh")]), ("RKnee", sk.starts[:, seg("right shank")]),
                        ("LElbow", sk.ends[:, seg("left upper arm")]), ("Hip", sk.starts[:, seg("left pelvis")]),
                        ("Neck", sk.starts[:, seg("right shoulder")]), ("RAnkle", sk.ends[:, seg("right shank")])]:
        torch.testing.assert_close(points[:, names.index(name)], where, rtol=0, atol=1e-12)
    mesh = bodies.make("mesh")
    names, points = joint_centres(mesh, mesh.standing_pose()[None])
    assert points[0, names.index("Head"), 2] == pytest.approx(1.80)
    assert points[0, names.index("RToe"), 0] == pytest.approx(0.20)
    assert points[0, names.index("RShoulder"), 1] < 0  # right is -y


def test_unknown_body_gets_generic_names():
    body = Renamed()
    names, points = joint_centres(body, body.motion("walk")[:2])
    assert names[:4] == ["breast_start", "breast_end", "neck_end", "right_shoulder_end"]
    assert len(set(names)) == len(names) == 15 == points.shape[1]
    assert point_layout(body)[1] == point_layout(bodies.make("simple"))[1]


def test_bad_postures_and_rates_are_user_errors(tmp_path):
    body = bodies.make("simple")
    with pytest.raises(TorchcapError, match=r"\(T, 32\)"):
        joint_centres(body, torch.zeros(3, 31, dtype=torch.float64))
    with pytest.raises(TorchcapError, match="frame rate"):
        export.write_trc(body, body.motion("walk")[:2], 0.0, tmp_path / "a.trc")


# --- marker files -------------------------------------------------------------------------------------------
def test_points_csv_reads_back_with_pandas(body, walk, tmp_path):
    path = tmp_path / "points.csv"
    export.write_points_csv(body, walk, FPS, path)
    table = pd.read_csv(path)
    names, points = joint_centres(body, walk)
    assert list(table.columns) == ["frame", "time"] + [f"{n}_{a}" for n in names for a in "xyz"]
    assert table["frame"].tolist() == list(range(len(walk)))
    np.testing.assert_allclose(table["time"], np.arange(len(walk)) / FPS, rtol=1e-8)
    np.testing.assert_allclose(table.iloc[:, 2:].to_numpy().reshape(points.shape), points.numpy(), rtol=0, atol=1e-8)


def read_trc(path):
    """The TRC file's header fields, marker names and ``(T, K, 3)`` coordinates, as OpenSim's reader takes them."""
    lines = path.read_text().split("\n")
    assert lines[-1] == ""  # one newline after the last row
    kind = lines[0].split("\t")
    keys, values = lines[1].split("\t"), lines[2].split("\t")
    labels = [c for c in lines[3].split("\t") if c]
    xyz = [c for c in lines[4].split("\t") if c]
    rows = np.array([[float(c) for c in line.split("\t")] for line in lines[5:-1]])
    return kind, dict(zip(keys, values)), labels, xyz, rows


def test_trc_reads_back_y_up_in_mm(body, walk, tmp_path):
    path = tmp_path / "markers.trc"
    export.write_trc(body, walk, FPS, path)
    kind, header, labels, xyz, rows = read_trc(path)
    names, points = joint_centres(body, walk)
    n, k = points.shape[:2]
    assert kind == ["PathFileType", "4", "(X/Y/Z)", "markers.trc"]
    assert list(header) == ["DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units", "OrigDataRate",
                            "OrigDataStartFrame", "OrigNumFrames"]
    assert header == {"DataRate": "29.97", "CameraRate": "29.97", "NumFrames": str(n), "NumMarkers": str(k),
                      "Units": "mm", "OrigDataRate": "29.97", "OrigDataStartFrame": "1", "OrigNumFrames": str(n)}
    assert labels == ["Frame#", "Time", *names]
    assert xyz == [f"{a}{i}" for i in range(1, k + 1) for a in "XYZ"]
    assert rows.shape == (n, 2 + 3 * k)
    assert rows[:, 0].tolist() == list(range(1, n + 1))
    np.testing.assert_allclose(rows[:, 1], np.arange(n) / FPS, rtol=1e-8)
    expected = 1000.0 * points.numpy() @ Y_UP.T
    np.testing.assert_allclose(rows[:, 2:].reshape(n, k, 3), expected, rtol=0, atol=5.01e-7)  # printed to 1e-6 mm
    # y is up: the standing head's top at the body's height
    standing = tmp_path / "standing.trc"
    export.write_trc(body, body.standing_pose()[None], FPS, standing)
    top = read_trc(standing)[4][0, 2:].reshape(k, 3)[names.index("Head")]
    assert top[1] == pytest.approx({"simple": 1502.0, "mesh": 1800.0}[body.name]) and abs(top[2]) < 1e-6


def test_c3d_reads_back_with_ezc3d(body, walk, tmp_path):
    path = tmp_path / "markers.c3d"
    export.write_c3d(body, walk, FPS, path)
    c3d = ezc3d.c3d(str(path))
    names, points = joint_centres(body, walk)
    point = c3d["parameters"]["POINT"]
    assert point["LABELS"]["value"] == names
    assert point["RATE"]["value"][0] == pytest.approx(FPS, rel=1e-7)  # stored as float32
    assert point["UNITS"]["value"] == ["mm"]
    assert c3d["header"]["points"]["size"] == len(names)
    data = c3d["data"]["points"]  # (4, K, T)
    assert data.shape == (4, len(names), len(walk))
    assert (c3d["data"]["meta_points"]["residuals"] >= 0).all()  # every point valid
    np.testing.assert_allclose(data[:3].transpose(2, 1, 0), 1000.0 * points.numpy(), rtol=0, atol=1e-3)


# --- the animated surface -----------------------------------------------------------------------------------
def read_glb(path):
    """The GLB container read by hand: its JSON document, and a function giving any accessor as an array."""
    raw = path.read_bytes()
    magic, version, total = struct.unpack_from("<III", raw, 0)
    assert (magic, version, total) == (0x46546C67, 2, len(raw))
    json_length, json_type = struct.unpack_from("<II", raw, 12)
    assert json_type == 0x4E4F534A and json_length % 4 == 0
    document = json.loads(raw[20:20 + json_length])
    bin_length, bin_type = struct.unpack_from("<II", raw, 20 + json_length)
    assert bin_type == 0x004E4942 and 28 + json_length + bin_length == len(raw)
    blob = raw[28 + json_length:]
    assert document["buffers"] == [{"byteLength": document["buffers"][0]["byteLength"]}]
    assert document["buffers"][0]["byteLength"] <= bin_length

    dtypes = {5126: np.float32, 5125: np.uint32, 5123: np.uint16, 5121: np.uint8}
    widths = {"SCALAR": 1, "VEC3": 3, "VEC4": 4, "MAT4": 16}

    def accessor(index):
        acc = document["accessors"][index]
        view = document["bufferViews"][acc["bufferView"]]
        assert "byteStride" not in view
        dtype, width = dtypes[acc["componentType"]], widths[acc["type"]]
        start = view["byteOffset"] + acc.get("byteOffset", 0)
        assert start % np.dtype(dtype).itemsize == 0
        array = np.frombuffer(blob, dtype, acc["count"] * width, start).reshape(acc["count"], width)
        if "min" in acc:
            assert np.array_equal(array.min(0), np.array(acc["min"], dtype)) and np.array_equal(
                array.max(0), np.array(acc["max"], dtype))
        return array.astype(np.float64) if dtype == np.float32 else array.astype(np.int64)

    return document, accessor


def quaternion_matrix(q):
    """``(4,)`` glTF ``(x, y, z, w)`` to a rotation matrix (normalised first)."""
    x, y, z, w = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def transform(translation, rotation):
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = quaternion_matrix(np.asarray(rotation)), translation
    return m


def skinned_vertices(document, accessor, frame=None):
    """``(V, 3)`` the skinned surface (glTF's world, y up) at animation sample ``frame``, or with the nodes' own
    transforms if None: joint matrix = node world matrix @ inverse bind matrix, vertex = sum of weight * that."""
    nodes = document["nodes"]
    locals_ = [transform(n.get("translation", [0, 0, 0]), n.get("rotation", [0, 0, 0, 1])) for n in nodes]
    assert all("matrix" not in n and "scale" not in n for n in nodes)
    if frame is not None:
        (animation,) = document["animations"]
        sampled = {}
        for channel in animation["channels"]:
            sampler = animation["samplers"][channel["sampler"]]
            assert sampler["interpolation"] == "LINEAR"
            sampled[channel["target"]["node"], channel["target"]["path"]] = accessor(sampler["output"])[frame]
        for i in {node for node, _ in sampled}:
            locals_[i] = transform(sampled[i, "translation"], sampled[i, "rotation"])
    parents = {child: i for i, n in enumerate(nodes) for child in n.get("children", [])}

    def world(i):
        return locals_[i] if i not in parents else world(parents[i]) @ locals_[i]

    (skin,) = document["skins"]
    inverse_bind = accessor(skin["inverseBindMatrices"]).reshape(-1, 4, 4).transpose(0, 2, 1)  # stored by column
    joint_matrices = np.stack([world(i) for i in skin["joints"]]) @ inverse_bind  # (J, 4, 4)
    (primitive,) = document["meshes"][0]["primitives"]
    positions = accessor(primitive["attributes"]["POSITION"])
    joints, weights = accessor(primitive["attributes"]["JOINTS_0"]), accessor(primitive["attributes"]["WEIGHTS_0"])
    homogeneous = np.c_[positions, np.ones(len(positions))]
    out = sum(weights[:, i, None] * np.einsum("vij,vj->vi", joint_matrices[joints[:, i]], homogeneous)
              for i in range(4))
    return out[:, :3]


def posed_surface(body, poses):
    """``(T, V, 3)`` the body's own posed surface in torchcap's world (z up)."""
    if body.name == "mesh":
        return body.vertices(poses).numpy()
    return np.stack([posture_mesh(body, pose).vertices for pose in poses])


def test_glb_skins_the_posed_surface(body, walk, tmp_path):
    path = tmp_path / "motion.glb"
    export.write_glb(body, walk, FPS, path)
    document, accessor = read_glb(path)
    (animation,) = document["animations"]
    times = accessor(animation["samplers"][0]["input"])[:, 0]
    np.testing.assert_allclose(times, np.arange(len(walk)) / FPS, rtol=1e-6)
    # the faces are the body's
    faces = accessor(document["meshes"][0]["primitives"][0]["indices"]).reshape(-1, 3)
    if body.name == "mesh":
        assert np.array_equal(faces, body.faces.numpy())
    expected = posed_surface(body, walk)
    for k in (0, len(walk) // 2, len(walk) - 1):
        got = skinned_vertices(document, accessor, k) @ Y_UP  # back to z up
        np.testing.assert_allclose(got, expected[k], rtol=0, atol=1e-5)
    # without the animation it stands, as it does in the vertex positions themselves
    standing = posed_surface(body, body.standing_pose()[None])[0]
    np.testing.assert_allclose(skinned_vertices(document, accessor) @ Y_UP, standing, rtol=0, atol=1e-5)
    positions = accessor(document["meshes"][0]["primitives"][0]["attributes"]["POSITION"])
    np.testing.assert_allclose(positions @ Y_UP, standing, rtol=0, atol=1e-6)


def test_glb_rotations_take_the_short_way(tmp_path):
    """glTF interpolates rotations by slerp between the stored quaternions: consecutive ones must not change sign
    (the circular walk turns the dummy round more than once)."""
    body = bodies.make("simple")
    poses = body.motion("circular-walk")
    path = tmp_path / "turning.glb"
    export.write_glb(body, poses, FPS, path)
    document, accessor = read_glb(path)
    (animation,) = document["animations"]
    rotations = [accessor(animation["samplers"][c["sampler"]]["output"]) for c in animation["channels"]
                 if c["target"]["path"] == "rotation"]
    assert len(rotations) == body.n_segments
    for q in rotations:
        assert (q.shape == (len(poses), 4)) and ((q[1:] * q[:-1]).sum(-1) > 0).all()
        np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-6)


def test_glb_loads_in_trimesh_standing_y_up(body, walk, tmp_path):
    path = tmp_path / "motion.glb"
    export.write_glb(body, walk, FPS, path)
    scene = trimesh.load(path)
    (mesh,) = scene.geometry.values()
    standing = posed_surface(body, body.standing_pose()[None])[0]
    assert len(mesh.vertices) == len(standing)
    height = {"simple": 1.502, "mesh": 1.80}[body.name]
    assert scene.bounds[1, 1] == pytest.approx(height, abs=1e-6)  # y up


def test_glb_of_an_unknown_body_animates_a_stick_figure(tmp_path):
    body = Renamed()
    poses = body.motion("gymnastics")[::10]
    path = tmp_path / "stick.glb"
    export.write_glb(body, poses, FPS, path)
    document, accessor = read_glb(path)
    surface = export.skinned_surface(body)
    sk = body(poses)
    segments = surface.vertex_segments
    for k in (0, len(poses) - 1):
        got = skinned_vertices(document, accessor, k) @ Y_UP
        expected = np.einsum("vij,vj->vi", sk.frames[k, segments].numpy(), surface.local_vertices) + \
            sk.starts[k, segments].numpy()
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-5)
        # each tube runs along its segment's axis, from start to end
        for j in range(body.n_segments):
            a, b = sk.starts[k, j].numpy(), sk.ends[k, j].numpy()
            along = (got[segments == j] - a) @ (b - a) / np.dot(b - a, b - a)
            assert along.min() == pytest.approx(0, abs=1e-5) and along.max() == pytest.approx(1, abs=1e-5)


# --- by suffix ----------------------------------------------------------------------------------------------
def test_write_dispatches_by_suffix(tmp_path, monkeypatch):
    body = bodies.make("simple")
    one = body.standing_pose()[None]  # a single frame is a motion too
    for suffix in (".csv", ".trc", ".c3d", ".glb", ".GLB"):
        export.write(body, one, 25.0, tmp_path / f"a{suffix}")
        assert (tmp_path / f"a{suffix}").stat().st_size > 0
    assert (tmp_path / "a.glb").read_bytes() == (tmp_path / "a.GLB").read_bytes()
    calls = []
    fake = types.ModuleType("torchcap.motions.bvh")
    fake.write_bvh = lambda *args: calls.append(args)  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "torchcap.motions.bvh", fake)
    export.write(body, one, 25.0, tmp_path / "a.bvh")
    assert len(calls) == 1 and calls[0][0] is body and calls[0][2] == 25.0 and calls[0][3] == tmp_path / "a.bvh"


def test_unknown_suffix_is_a_user_error(tmp_path):
    body = bodies.make("simple")
    with pytest.raises(TorchcapError) as err:
        export.write(body, body.standing_pose()[None], 25.0, tmp_path / "motion.obj")
    for suffix in (".csv", ".trc", ".c3d", ".glb", ".bvh"):
        assert suffix in str(err.value)
    assert not (tmp_path / "motion.obj").exists()
