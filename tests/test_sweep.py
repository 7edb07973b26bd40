"""Sweeps: config validation, results and their columns, determinism, resume after a kill, Dask, reports."""

import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from PIL import Image

from torchcap.bodies.simple.model import SEGMENT_NAMES, parameter_names
from torchcap.cameras.calibration import write_calibration
from torchcap.cameras.presets import preset
from torchcap.cli import main
from torchcap.errors import TorchcapError
from torchcap.fingerprint import code_fingerprint, code_text, package_fingerprint
from torchcap.report import write_report
from torchcap.sweep import RESULT_COLUMNS, Store, load_config, parse_config, plan, run
from torchcap.sweep.run import _camera_subset

SMALL = """
title = "small"
motions = ["walk"]
rigs = ["P1+top", "P1"]
voxel_mm = [50]
frames = "0:3"
[fit]
objective = ["paper", "improved"]
max_iterations = 40
max_iterations_first = 120
"""
NUMBERS = ["volume_ratio", "posture_error_mm", "objective_D", "iterations", "inner_voxels", "boundary_voxels",
           "hull_volume_m3", "true_volume_m3"]


def write(tmp_path, text, name="sweep.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """The small sweep, run once into a folder."""
    d = tmp_path_factory.mktemp("small")
    config = write(d, SMALL)
    table = run(config, d / "out")
    return config, d / "out", table


def test_results_columns_and_rows(small):
    config, out, table = small
    results = pd.read_csv(out / "results.csv")
    assert list(results.columns) == RESULT_COLUMNS
    assert len(results) == 2 * 2 * 3  # rigs x objectives x frames
    assert set(results["rig"]) == {"P1+top", "P1"}
    assert dict(zip(results["rig"], results["n_cameras"])) == {"P1+top": 5, "P1": 4}
    assert set(results["objective"]) == {"paper", "improved"}
    assert (results["volume_ratio"] > 1).all()  # a visual hull is never smaller than the body
    assert (results["posture_error_mm"] > 0).all() and (results["iterations"] > 0).all()
    parts = pd.read_csv(out / "parts.csv")
    assert list(parts.columns[-14:]) == list(SEGMENT_NAMES) and len(parts) == len(results)
    poses = pd.read_csv(out / "poses.csv")
    assert list(poses.columns[-32:]) == parameter_names()
    # the API returns the same numbers as the files
    assert np.allclose(table["posture_error_mm"].to_numpy(), results["posture_error_mm"].to_numpy(), rtol=1e-9)


def test_same_config_same_numbers(small):
    config, out, table = small
    again = run(config)  # in memory, no folder
    assert (again[NUMBERS].to_numpy() == table[NUMBERS].to_numpy()).all()
    # the files keep 10 significant digits
    before = pd.read_csv(out / "results.csv")
    assert np.allclose(again[NUMBERS].to_numpy(float), before[NUMBERS].to_numpy(float), rtol=1e-9, atol=0)


def test_rerun_skips_finished_work(small, capsys):
    config, out, _ = small
    before = (out / "results.csv").read_text()
    assert plan(load_config(config), Store(out, load_config(config)).done()) == []
    assert main(["sweep", str(config), "--out", str(out), "--quiet", "--no-report"]) == 0
    text = capsys.readouterr().out
    assert "4 finished, 0 to run" in text
    assert (out / "results.csv").read_text() == before


def test_rig_inside_another_reuses_its_silhouettes(small):
    """P1's cameras are P1+top's first four: the sweep takes P1's silhouettes from P1+top's render."""
    from torchcap.bodies.simple.model import SimpleDummy
    from torchcap.bodies.simple.motions import motion
    from torchcap.bodies.simple.silhouettes import render
    from torchcap.cameras.presets import preset_rigs

    poses = motion("walk")[:2]
    small_rig, big_rig, other = (preset_rigs(r, poses) for r in ("P1", "P1+top", "P2"))
    assert _camera_subset(small_rig, big_rig) == [0, 1, 2, 3]
    assert _camera_subset(big_rig, small_rig) is None and _camera_subset(other, big_rig) is None
    body = SimpleDummy()
    assert torch.equal(render(body, poses, small_rig), render(body, poses, big_rig)[:, :4])
    _, out, table = small
    assert (table.loc[table["rig"] == "P1", "render_ms"] == 0).all()
    assert (table.loc[table["rig"] == "P1+top", "render_ms"] > 0).all()


def test_calibration_file_rig_equals_preset(tmp_path):
    write_calibration(preset("P1"), tmp_path / "p1.toml")
    config = write(tmp_path, SMALL.replace('["P1+top", "P1"]', '["P1", "p1.toml"]').replace(
        '["paper", "improved"]', '"paper"'))
    table = run(config)
    assert set(table["rig"]) == {"P1", "p1.toml"}  # the rig as written in the config
    a, b = (table[table["rig"] == r].reset_index() for r in ("P1", "p1.toml"))
    assert (b["n_cameras"] == 4).all()
    # the file stores Rodrigues vectors: R differs from the preset's by rounding, which flips the few
    # lattice vertices that project exactly onto pixel edges, so the hulls agree closely, not bit for bit
    assert np.allclose(a["hull_volume_m3"], b["hull_volume_m3"], rtol=0.01)
    assert np.allclose(a["posture_error_mm"], b["posture_error_mm"], atol=3.0)


@pytest.mark.parametrize("edit, message", [
    (lambda s: "colour = 3\n" + s, "unknown key 'colour'"),
    (lambda s: s.replace("max_iterations = 40", "max_iteratons = 40"), "unknown key 'fit.max_iteratons'"),
    (lambda s: s.replace('voxel_mm = [50]', 'voxel_mm = [50, -3]'), "key 'voxel_mm'"),
    (lambda s: s.replace('voxel_mm = [50]', 'voxel_mm = []'), "key 'voxel_mm'"),
    (lambda s: s.replace('voxel_mm = [50]', 'voxel_mm = [0.2]'), "key 'voxel_mm'"),
    (lambda s: s.replace('["walk"]', '["walz"]'), "key 'motions'"),
    (lambda s: s.replace('"P1"]', '"P9"]'), "key 'rigs'"),
    (lambda s: s.replace('"P1"]', '"missing/cams.toml"]'), "key 'rigs'"),
    (lambda s: s.replace('["paper", "improved"]', '["best"]'), "key 'fit.objective'"),
    (lambda s: s.replace("max_iterations = 40", "max_iterations = 4.5"), "key 'fit.max_iterations'"),
    (lambda s: s.replace("max_iterations = 40", "rel_tol = -1"), "rel_tol"),
    (lambda s: s.replace("max_iterations = 40", "predict = 1"), "key 'fit.predict'"),
    (lambda s: 'components = "largest"\n' + s, "key 'components'"),
    (lambda s: s.replace('frames = "0:3"', 'frames = 3'), "key 'frames'"),
    (lambda s: s.replace('title = "small"', 'body = "smpl"'), "key 'body'"),
    (lambda s: 'bounds = [0, 0, 0, 1, 1]\n' + s, "key 'bounds'"),
    (lambda s: s.replace("[fit]", "[run]\nrows_per_task = -1\n[fit]"), "key 'run.rows_per_task'"),
    (lambda s: s.replace('motions = ["walk"]', ""), "missing key 'motions'"),
    (lambda s: s.replace("[fit]", "[fit"), "not valid TOML"),
])
def test_bad_config_names_the_key(tmp_path, capsys, edit, message):
    config = write(tmp_path, edit(SMALL))
    with pytest.raises(TorchcapError, match=message.replace("[", r"\[")):
        load_config(config)
    assert main(["sweep", str(config), "--out", str(tmp_path / "out")]) == 2
    assert message in capsys.readouterr().err


def test_components_and_predict_in_configs(tmp_path):
    config = load_config(write(tmp_path, SMALL))
    assert config.components == "connected" and "predict" not in config.fit
    edited = 'components = "all"\n' + SMALL.replace("max_iterations = 40", "predict = true")
    config = load_config(write(tmp_path, edited))
    assert config.components == "all" and config.fit["predict"] is True
    assert config.fit_config("paper").resolved().predict is True
    assert parse_config({k: v for k, v in config.to_toml().items() if k != "base"}).components == "all"
    assert config.settings()["components"] == "all"  # a resumed sweep must have the same


def test_other_settings_in_the_same_folder_are_refused(small, tmp_path, capsys):
    config, out, _ = small
    other = write(tmp_path, SMALL.replace("max_iterations = 40", "max_iterations = 41"))
    assert main(["sweep", str(other), "--out", str(out), "--quiet"]) == 2
    assert "different settings (fit)" in capsys.readouterr().err


def test_rows_of_other_code_are_not_resumed(small, tmp_path, capsys):
    """A folder whose rows were computed by other torchcap code (another fingerprint, or none recorded by an older
    version) is refused with a message and left as it was; without rows to reuse it is simply taken over."""
    import shutil

    import tomli_w

    config, out, _ = small
    for stale in ("0123456789abcdef", None):
        copy = tmp_path / f"copy-{stale}"
        shutil.copytree(out, copy)
        stored = tomllib.loads((copy / "sweep.toml").read_text())
        assert stored["code"] == code_fingerprint()
        if stale is None:
            del stored["code"]
        else:
            stored["code"] = stale
        (copy / "sweep.toml").write_text(tomli_w.dumps(stored))
        before = {p.name: p.read_bytes() for p in copy.rglob("*") if p.is_file()}
        assert main(["sweep", str(config), "--out", str(copy), "--quiet"]) == 2
        err = capsys.readouterr().err
        assert "other torchcap code" in err and (stale or "not recorded") in err and code_fingerprint() in err
        assert "Traceback" not in err
        assert {p.name: p.read_bytes() for p in copy.rglob("*") if p.is_file()} == before  # nothing lost
    shutil.rmtree(copy / "groups")
    Store(copy, load_config(config)).open()  # nothing to reuse: the folder is taken over
    assert tomllib.loads((copy / "sweep.toml").read_text())["code"] == code_fingerprint()


def test_code_fingerprint_covers_the_code_that_computes_rows(tmp_path):
    """The fingerprint changes with any computing module's code or data file, not with the report's or benchmarks'
    code, Python's caches, or a module's comments and docstrings."""
    import shutil

    import torchcap.fingerprint as fingerprint

    root = tmp_path / "torchcap"
    shutil.copytree(Path(fingerprint.__file__).resolve().parent, root)
    first = package_fingerprint(root)
    assert first == code_fingerprint() and len(first) == 16
    for name in fingerprint.PRESENTATION_MODULES:  # a module, or a folder of them
        for path in [root / name] if (root / name).is_file() else sorted((root / name).rglob("*.py")):
            path.write_text(path.read_text() + "\nx = 1  # presentation only\n")
    (root / "__pycache__").mkdir(exist_ok=True)
    (root / "__pycache__" / "fit.cpython-311.pyc").write_bytes(b"stale")
    assert package_fingerprint(root) == first
    fit_name = next(p.relative_to(root).as_posix() for p in sorted(root.rglob("*.py"))
                    if "huber_m: float = 0.025" in p.read_text())  # the module of FitConfig
    fit_py = (root / fit_name).read_text()
    documented = fit_py.replace('"""Options of a fit;', '"""Options of a fit (edited);', 1).replace(
        "\ndef ", "\n# a new comment\n\ndef ", 1)
    assert documented != fit_py
    (root / fit_name).write_text(documented)
    assert package_fingerprint(root) == first  # documentation only
    (root / fit_name).write_text(fit_py)
    for name, edit in ((fit_name, lambda b: b.replace(b"huber_m: float = 0.025", b"huber_m: float = 0.026", 1)),
                       (fit_name, lambda b: b + b"\nX = 1\n"),
                       ("bodies/mesh/data/mesh_dummy_surface.npz", lambda b: b + b"\n")):
        saved = (root / name).read_bytes()
        assert edit(saved) != saved
        (root / name).write_bytes(edit(saved))
        assert package_fingerprint(root) != first
        (root / name).write_bytes(saved)
    assert package_fingerprint(root) == first
    (root / fit_name).rename(root / fit_name.replace(".py", "2.py"))  # a file's name counts too
    assert package_fingerprint(root) != first


def test_code_text_ignores_documentation_only(tmp_path):
    """Hand-written modules: comments, docstrings, bare strings and layout do not count; names, operators and
    literals (strings in expressions among them) do; a module that does not parse counts by its bytes."""

    def text(source: str, name: str = "m.py") -> bytes:
        path = tmp_path / name
        path.write_text(source)
        return code_text(path)

    base = text('"""Module."""\nimport math\n\n\ndef f(a, b):\n    """Doc."""\n    return a - b * math.pi\n')
    same = ('import math  # why\ndef f(a, b):\n    "other doc"\n    # note\n'
            '    return (a -\n            b * math.pi)\n',
            'import math\n\n\ndef f(a, b):\n    return a - b * math.pi\n    """trailing note"""\n')
    for source in same:
        assert text(source) == base
    different = ('import math\ndef f(a, b):\n    return b - a * math.pi\n',
                 'import math\ndef f(a, c):\n    return a - c * math.pi\n',
                 'import math\ndef f(a, b):\n    return a - b * math.e\n',
                 'import math\ndef f(a, b):\n    return a + b * math.pi\n',
                 'import math\ndef f(a, b=1):\n    return a - b * math.pi\n')
    for source in different:
        assert text(source) != base
    assert text('x = "paper"\n') != text('x = "axis"\n')
    constants = [text(f"x = {value}\n") for value in ("None", "0", "False", "''", "()")]
    assert len(set(constants)) == len(constants)
    broken = "def f(:\n    pass\n"
    assert text(broken) == broken.encode()
    assert text("a,b\n1,2\n", "t.csv") == b"a,b\n1,2\n"


def test_missing_config_and_report_folder(tmp_path, capsys):
    assert main(["sweep", str(tmp_path / "none.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "not found" in capsys.readouterr().err
    assert main(["report", str(tmp_path)]) == 2
    assert "not a sweep folder" in capsys.readouterr().err


def test_plan_batches_rows_of_a_motion():
    config = parse_config({"motions": ["walk", "run"], "rigs": ["P1", "P1+top"], "voxel_mm": [50, 35],
                           "fit": {"objective": ["paper", "improved"]}})
    tasks = plan(config)
    assert [(t.motion, len(t.groups), t.objectives) for t in tasks] == [
        ("walk", 4, ("paper", "improved")), ("run", 4, ("paper", "improved"))]
    done = {("walk", "nominal", "P1", 50.0, "ideal", "paper")}
    assert [(t.motion, len(t.groups), t.objectives) for t in plan(config, done)] == [
        ("walk", 3, ("paper",)), ("walk", 4, ("improved",)), ("run", 4, ("paper", "improved"))]
    one = parse_config({"motions": ["walk"], "rigs": ["P1", "P1+top"], "voxel_mm": [50, 35],
                        "run": {"rows_per_task": 3}})
    assert [len(t.groups) for t in plan(one)] == [3, 1]


RESUME = """
motions = ["walk", "gymnastics"]
rigs = ["P1+top"]
voxel_mm = [50]
frames = "0:9"
[fit]
max_iterations = 40
max_iterations_first = 120
window = 3  # the gymnastics' checkpoints come every three frames
[run]
rows_per_task = 1  # one fit per motion (no joint batch): the walk is written before the gymnastics starts
"""


def test_killed_sweep_resumes_and_loses_nothing(tmp_path):
    config = write(tmp_path, RESUME)
    out = tmp_path / "out"
    exe = Path(sys.executable).with_name("torchcap")
    proc = subprocess.Popen([str(exe), "sweep", str(config), "--out", str(out), "--quiet", "--no-report"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    # kill once the walk is written and the gymnastics batch has a checkpoint (mid-task)
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        written = list((out / "groups").glob("walk-*.csv")) if (out / "groups").is_dir() else []
        mid = list((out / "checkpoints").glob("gymnastics-*.pt")) if (out / "checkpoints").is_dir() else []
        if written and mid:
            break
        time.sleep(0.01)
    assert proc.poll() is None, "the sweep finished before it could be interrupted"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    partial = pd.read_csv(out / "results.csv")
    assert set(partial["motion"]) == {"walk"} and len(partial) == 9
    # rerun the same command: the walk is skipped, gymnastics continues from its checkpoint
    result = subprocess.run([str(exe), "sweep", str(config), "--out", str(out), "--quiet", "--no-report"],
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert "1 finished, 1 to run" in result.stdout
    resumed = pd.read_csv(out / "results.csv")
    run(config, tmp_path / "fresh")  # uninterrupted
    fresh = pd.read_csv(tmp_path / "fresh" / "results.csv")
    assert len(resumed) == len(fresh) == 18
    assert (resumed[NUMBERS].to_numpy() == fresh[NUMBERS].to_numpy()).all()
    for name in ("parts.csv", "poses.csv"):
        assert (out / name).read_text() == (tmp_path / "fresh" / name).read_text()
    assert not list((out / "checkpoints").glob("*.pt"))


JOINT = """
motions = ["walk", "gymnastics", "run"]
rigs = ["P1+top"]
voxel_mm = [50]
frames = "0:4"
[fit]
objective = ["paper", "axis"]
max_iterations = 40
max_iterations_first = 120
"""


@pytest.mark.parametrize("body", ["simple", "mesh"])
def test_joint_batches_give_each_motion_its_own_numbers(tmp_path, body):
    """The paper's and the axis objective fit every motion's rows in one batch (their ``batch_independent``): to
    the last bit what each motion's fit gives alone. Motions of different lengths: the run's rows leave after 2
    frames."""
    from torchcap.fitting import objective, objective_names
    from torchcap.sweep import Unit, fit_unit, plan, prepare_task, units_of

    assert {o for o in objective_names() if objective(o).batch_independent} == {"paper", "axis"}
    text = JOINT.replace('motions = [', f'body = "{body}"\nmotions = [')
    if body == "mesh":
        text = text.replace('voxel_mm = [50]', 'voxel_mm = [45]').replace('"paper", "axis"', '"paper"')
    config = load_config(write(tmp_path, text))
    tasks = plan(config)
    prepared = [prepare_task(config, t) for t in tasks]
    run_ = prepared[2]  # the run: 2 frames
    run_.masks, run_.poses, run_.volumes, run_.frame_ids = run_.masks[:2], run_.poses[:2], run_.volumes[:2], [0, 1]
    run_.missing = run_.missing[:2]
    run_.hulls, run_.fit_hulls = ({g: hs[:2] for g, hs in d.items()} for d in (run_.hulls, run_.fit_hulls))
    for unit in units_of(config, tasks):
        assert len(unit.tasks) == 3
        joint = fit_unit(config, unit, prepared)
        for task, p, table in zip(tasks, prepared, joint):
            alone = fit_unit(config, Unit((task,), unit.objective), [p])[0]
            assert len(table) == len(p.frame_ids) and table["frame"].tolist() == p.frame_ids
            cols = [c for c in table.columns if c != "fit_ms"]
            assert table[cols].equals(alone[cols]), (body, unit.objective, task.motion)


@pytest.mark.parametrize("tracking", ['tracking = "paper"', 'window = 2'])
def test_joint_unit_resumes_from_its_checkpoint(tmp_path, tracking):
    """A joint unit cut short after two frames continues from its checkpoint with the numbers of a run that was
    not interrupted: with the paper's tracker every frame is final, with the multi-hypothesis tracker every
    decision (``window``) is."""
    from torchcap.sweep import fit_unit, plan, prepare_task, units_of

    config = load_config(write(tmp_path, JOINT.replace('"paper", "axis"', '"paper"') + tracking + "\n"))
    tasks = plan(config)
    prepared = [prepare_task(config, t) for t in tasks]
    unit = units_of(config, tasks)[0]
    fresh = fit_unit(config, unit, prepared)
    (tmp_path / "ck").mkdir()
    frames = []

    def stop(n):
        frames.append(n)
        if len(frames) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        fit_unit(config, unit, prepared, tmp_path / "ck", progress=stop)
    assert frames == [3, 3] and len(list((tmp_path / "ck").glob("joint-paper-*.pt"))) == 1
    counted = []
    resumed = fit_unit(config, unit, prepared, tmp_path / "ck", progress=counted.append)
    assert counted == [6, 3, 3]  # the two frames done (three motions each), then the two left
    for a, b in zip(resumed, fresh):
        cols = [c for c in a.columns if c != "fit_ms"]
        assert a[cols].equals(b[cols])


def test_dask_cluster_gives_the_single_process_numbers(tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    # two motions: the paper's objective fits both in one unit, the improved objective one motion per unit
    config = write(tmp_path, SMALL.replace('motions = ["walk"]', 'motions = ["walk", "gymnastics"]'))
    single = run(config, tmp_path / "single")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        spread = run(config, tmp_path / "dask", scheduler=cluster.scheduler_address)
    assert len(spread) == len(single) == 24
    from torchcap.sweep import units_of

    loaded = load_config(config)
    assert [len(u.tasks) for u in units_of(loaded, plan(loaded))] == [2, 1, 1]  # paper: one unit of both motions
    assert (spread[NUMBERS].to_numpy() == single[NUMBERS].to_numpy()).all()
    a, b = (pd.read_csv(tmp_path / d / "poses.csv") for d in ("single", "dask"))
    assert a.equals(b)


def test_dask_hands_out_prepares_then_the_costliest_ready_fit():
    from torchcap.sweep import Task, Unit, next_unit

    walk = Task("walk", (("P1+top", 50.0, "ideal"),), ("paper", "improved"))
    run_ = Task("run", (("P1+top", 50.0, "ideal"),), ("paper",))
    to_prepare, ready = [run_, walk], set()
    joint, walk_improved, run_paper = Unit((walk, run_), "paper"), Unit((walk,), "improved"), Unit((run_,), "paper")
    units = [joint, walk_improved, run_paper]  # costliest first
    assert next_unit(to_prepare, units, ready) == run_
    assert next_unit(to_prepare, units, ready) == walk and to_prepare == []
    assert next_unit(to_prepare, units, ready) is None  # nothing prepared yet: the thread waits
    ready.add(run_)  # run's prepare finished first: its own fit starts, the joint one needs walk too
    assert next_unit(to_prepare, units, ready) == run_paper
    assert next_unit(to_prepare, units, ready) is None
    ready.add(walk)
    assert [next_unit(to_prepare, units, ready) for _ in range(3)] == [joint, walk_improved, None]
    assert units == []


def test_units_batch_the_motions_of_the_joint_objectives():
    from torchcap.sweep import Unit, parse_config, plan, units_of

    raw = {"motions": ["walk", "run", "gymnastics"], "rigs": ["P1+top"], "voxel_mm": [50, 35],
           "fit": {"objective": ["paper", "improved", "axis"]}}
    config = parse_config(raw)
    tasks = plan(config)
    assert [t.motion for t in tasks] == ["walk", "run", "gymnastics"]
    assert units_of(config, tasks) == [Unit(tuple(tasks), "paper")] + [Unit((t,), "improved") for t in tasks] \
        + [Unit(tuple(tasks), "axis")]
    config = parse_config({**raw, "run": {"rows_per_task": 4}})  # 2 rows per task: two tasks per batch at most
    tasks = plan(config)
    assert [u.tasks for u in units_of(config, tasks) if u.objective == "paper"] == [tuple(tasks[:2]), (tasks[2],)]
    keys = {u.key(config) for u in units_of(config, tasks)}
    assert len(keys) == 7 and tasks[2].key("paper", config) in keys  # a one-task unit keeps its task's checkpoint


def _malloc_trim():
    import os

    return os.environ.get("MALLOC_TRIM_THRESHOLD_")


def _tick_interval():
    import dask

    return dask.config.get("distributed.admin.tick.interval")


def test_local_cluster_workers_keep_glibc_adaptive_trimming():
    distributed = pytest.importorskip("dask.distributed")
    import os

    from torchcap.sweep import QUIET_CLUSTER, local_cluster

    before = os.environ.get("MALLOC_TRIM_THRESHOLD_")
    os.environ["MALLOC_TRIM_THRESHOLD_"] = "65536"  # as an earlier cluster's nannies leave it in this process
    try:
        with local_cluster(1) as cluster, distributed.Client(cluster) as client:
            assert set(client.run(_malloc_trim).values()) == {None}
            # ... and the quieter upkeep reaches the workers too
            assert set(client.run(_tick_interval).values()) == {QUIET_CLUSTER["distributed.admin.tick.interval"]}
        assert os.environ["MALLOC_TRIM_THRESHOLD_"] == "65536"  # this process's own setting is kept
    finally:
        if before is None:
            del os.environ["MALLOC_TRIM_THRESHOLD_"]
        else:
            os.environ["MALLOC_TRIM_THRESHOLD_"] = before


def test_report_has_tables_curves_and_overlays(small):
    _, out, table = small
    path = write_report(out)
    text = path.read_text()
    for heading in ("## walk", "### walk, objective `paper`", "### walk, objective `improved`",
                    "## Objectives compared", "## Times", "| Standard deviation |", "| Variance |"):
        assert heading in text
    # 3 frames only: the paper's whole-sequence statistics are not set beside ours
    assert "(10.26)" not in text and "No configuration of this sweep matches" in text
    for name in ("volume-walk.png", "error-walk-paper.png", "D-walk-improved.png", "parts-walk-paper.png",
                 "overlay-walk-improved.png"):
        assert f"]({name})" in text
        with Image.open(out / name) as img:
            assert img.format == "PNG" and img.size[0] > 300
    paper = table[table["objective"] == "paper"]
    means = [paper.loc[paper["rig"] == r, "posture_error_mm"].mean() for r in ("P1+top", "P1")]
    assert f"| Mean | {means[0]:.2f} | {means[1]:.2f} |" in text


def test_report_statistics_and_paper_values_on_a_hand_made_table(tmp_path):
    """Known per-frame errors 1..42 for walk, P1+top, 50 mm: the paper's form and Table 1 beside it."""
    out = tmp_path / "hand"
    config = parse_config({"motions": ["walk"], "rigs": ["P1+top"], "voxel_mm": [50]})
    store = Store(out, config)
    store.open()
    n = 42
    frame = np.arange(n)
    table = pd.DataFrame({"motion": "walk", "rig": "P1+top", "n_cameras": 5, "voxel_mm": 50.0, "objective": "paper",
                          "frame": frame, "volume_ratio": 1.2, "posture_error_mm": frame + 1.0, "objective_D": 0.5,
                          "iterations": 50, "inner_voxels": 200, "boundary_voxels": 900, "hull_volume_m3": 0.072,
                          "true_volume_m3": 0.06, "render_ms": 40.0, "carve_ms": 4.0, "fit_ms": 100.0})
    for name in SEGMENT_NAMES:
        table[name] = 10.0
    from torchcap.bodies.simple.motions import motion

    truth = motion("walk").numpy()
    for k, name in enumerate(parameter_names()):
        table[name] = truth[:, k]
    store.save(plan(config)[0], "paper", table)
    text = write_report(out).read_text()
    # mean of 1..42 = 21.5, population variance (n^2 - 1) / 12 = 146.9167, std 12.1209
    assert "| Mean | 21.50 (10.26) |" in text
    assert "| Variance | 146.92 (2.96) |" in text
    assert "| Standard deviation | 12.12 (1.72) |" in text
    assert "| Minimum | 1.00 (7.16) |" in text and "| Maximum | 42.00 (15.30) |" in text
    assert "11.24 mm worse than the paper's mean" in text
    assert "paper (Table 2), P1+top, 50 mm" in text
    assert "in brackets the paper's published value (Table 1)." in text


def test_demo_writes_a_report(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--frames", "0:2", "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "paper (Table 1, 42 frames)" in text and "torchcap, improved" in text
    assert (out / "report.md").is_file() and (out / "results.csv").is_file()


def test_workers_option_runs_a_local_cluster(tmp_path, capsys):
    pytest.importorskip("dask.distributed")
    config = write(tmp_path, SMALL.replace('frames = "0:3"', 'frames = "0:2"')
                   .replace('["paper", "improved"]', '"paper"'))
    assert main(["sweep", str(config), "--out", str(tmp_path / "one"), "--quiet", "--no-report"]) == 0
    assert main(["sweep", str(config), "--out", str(tmp_path / "two"), "--workers", "1", "--quiet", "--no-report"]) == 0
    a, b = (pd.read_csv(tmp_path / d / "results.csv") for d in ("one", "two"))
    assert len(a) == 4 and (a[NUMBERS].to_numpy() == b[NUMBERS].to_numpy()).all()


def test_every_committed_config_loads_and_has_its_report_target():
    """The configs of sweeps/ are valid sweeps or plans (a plan has a camera budget), and `make reports` regenerates
    each (the Makefile's REPORTS and PLANS lists, and CLIPS for sweeps of clips not in the repository: refused,
    naming the clip, until it is downloaded)."""
    import tomllib

    from torchcap.planner import load_plan

    root = Path(__file__).parents[1]
    makefile = (root / "Makefile").read_text()

    def listed(name):
        return next(line for line in makefile.splitlines() if line.startswith(f"{name} :=")).split(":=")[1].split()

    paths = sorted((root / "sweeps").glob("*.toml"))
    plans = sorted(p.stem for p in paths if "cameras" in tomllib.loads(p.read_text()))
    clips = dict(entry.split(":") for entry in listed("CLIPS"))
    sweeps = sorted(p.stem for p in paths if p.stem not in plans and p.stem not in clips)
    assert sweeps and sorted(listed("REPORTS")) == sweeps
    for name, clip in clips.items():
        assert (root / "sweeps" / f"{name}.toml").is_file() and (root / "reports" / name / "report.md").is_file()
        if (root / clip).is_file():
            load_config(root / "sweeps" / f"{name}.toml")
        else:
            with pytest.raises(TorchcapError, match=f"no such file {root / clip}"):
                load_config(root / "sweeps" / f"{name}.toml")
    assert plans and sorted(listed("PLANS")) == plans
    for name in sweeps:
        load_config(root / "sweeps" / f"{name}.toml")
    for name in plans:
        load_plan(root / "sweeps" / f"{name}.toml")


def test_export_names_keep_rigs_of_one_file_name_apart():
    from torchcap.sweep.run import rig_labels

    labels = rig_labels(["P1+top", "a/calibration.toml", "b/calibration.toml", "lab/studio.toml", "P1", "x/P1.toml"])
    assert labels["P1+top"] == "P1+top" and labels["lab/studio.toml"] == "studio"
    assert labels["a/calibration.toml"] == "a_calibration" and labels["b/calibration.toml"] == "b_calibration"
    assert labels["P1"] == "P1" and labels["x/P1.toml"] == "x_P1"
    assert len(set(labels.values())) == len(labels)
