"""Sweeps: the cross product of a TOML config, carved and fitted in batches, resumable.

A config (all keys but ``motions``, ``rigs`` and ``voxel_mm`` optional)::

    title = "Table 1"                 # report title
    notes = "..."                     # markdown added to the report (discussion)
    body = "simple"                   # or "mesh" (torchcap.bodies); mesh rows add vertex_error_mm
    motions = ["walk"]                # built-in motions
    rigs = ["P1", "P1+top"]           # presets joined by '+', or paths to calibration TOML files
    voxel_mm = [50, 35, 20]
    bounds = [-2, -2, 0, 2, 2, 2.2]   # carving bounds, metres (default: the 4 m x 4 m active area)
    image_size = [512, 512]           # width, height of the presets' cameras
    frames = "0:42"                   # a frame range of every motion (default: all frames)
    components = "connected"          # fit each hull's largest component, as the paper's tracker (or "all")

    [fit]                             # FitConfig fields; objective may be a list
    objective = ["paper", "improved"]

    [run]
    rows_per_task = 0                 # (rig, voxel) rows per batch; 0: all rows of a motion

Work is planned as *tasks*: one motion, a batch of (rig, voxel) groups (all of
the motion's by default) and the objectives still to run for them. A task
renders each rig once and carves every (rig, voxel) group. Its rows are then
fitted frame by frame in *units* (:func:`units_of`), one objective each: with
the paper's and the axis objective the rows of every task, all motions, in one
batch (up to ``rows_per_task`` rows), since their fits do not depend on the
rows batched with them (:data:`JOINT_OBJECTIVES`); with the improved objective
the rows of one task. When a unit finishes, its rows are written atomically to
``DIR/groups/``; ``results.csv``, ``parts.csv`` and ``poses.csv`` are rebuilt
from those files. A unit in progress also keeps a per-frame checkpoint in
``DIR/checkpoints/``, so an interrupted sweep, rerun with the same command,
skips what is done and continues the unit from its last finished frame.

Determinism: a row's float32 rounding may depend on the rows it is batched
with, so the plan is a pure function of the config and of what is already
done, and the same tasks run on one process or on Dask workers. The same
config gives the same numbers, bit for bit, on the same kind of processor
(PyTorch's kernels round differently with different vector instructions, and
the tracker amplifies that; see the README). A folder records the code that
computed its rows (:func:`torchcap.fingerprint.code_fingerprint`): a rerun with
other code refuses to mix its rows with them.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
import tomllib
import warnings
from dataclasses import dataclass, field, fields
from pathlib import Path

import pandas as pd
import torch

from torchcap.bodies import BODIES, motion_length, motion_names, parameter_names, segment_names
from torchcap.errors import TorchcapError
from torchcap.fingerprint import code_fingerprint
from torchcap.fitting import OBJECTIVES, FitConfig


#: Columns of results.csv, in order (``objective`` names the fitting objective).
RESULT_COLUMNS = ["motion", "rig", "n_cameras", "voxel_mm", "objective", "frame", "volume_ratio", "posture_error_mm",
                  "objective_D", "iterations", "inner_voxels", "boundary_voxels", "hull_volume_m3", "true_volume_m3",
                  "render_ms", "carve_ms", "fit_ms"]
#: The mesh dummy's results add its vertex error (section 4.4).
MESH_RESULT_COLUMNS = RESULT_COLUMNS + ["vertex_error_mm"]
#: What a fit sees of each hull: its largest component (the paper's tracker) or all of it.
COMPONENTS = ("connected", "all")
_FIT_FIELDS = {f.name: f for f in fields(FitConfig) if f.name not in ("dtype", "objective")}


@dataclass(frozen=True)
class SweepConfig:
    """A validated sweep; build it with :func:`load_config` or :func:`parse_config`."""

    motions: tuple[str, ...]
    rigs: tuple[str, ...]
    voxel_mm: tuple[float, ...]
    body: str = "simple"
    bounds: tuple[float, ...] | None = None
    image_size: tuple[int, int] = (512, 512)
    frames: str | None = None
    components: str = "connected"
    """``"connected"``: fit each hull's component of largest volume (the paper's tracker); ``"all"``: every
    component."""
    objectives: tuple[str, ...] = ("paper",)
    fit: dict = field(default_factory=dict)
    """FitConfig options other than the objective."""
    rows_per_task: int = 0
    title: str = ""
    notes: str = ""
    base: str = "."
    """Folder that relative rig paths are resolved against (the config file's)."""

    def fit_config(self, objective: str) -> FitConfig:
        values = dict(self.fit)
        if "weights" in values:
            values["weights"] = tuple(values["weights"])
        return FitConfig(objective=objective, **values)

    @property
    def carve_bounds(self) -> tuple[float, ...]:
        from torchcap.cameras.presets import STUDIO_BOUNDS

        return STUDIO_BOUNDS if self.bounds is None else self.bounds

    def settings(self) -> dict:
        """Everything that changes a row's numbers except the lists swept over (compared on resume)."""
        return {"body": self.body, "bounds": list(self.carve_bounds), "image_size": list(self.image_size),
                "frames": self.frames, "components": self.components, "fit": {k: self.fit[k] for k in sorted(self.fit)},
                "rows_per_task": self.rows_per_task}

    def to_toml(self) -> dict:
        out = {"title": self.title, "body": self.body, "motions": list(self.motions), "rigs": list(self.rigs),
               "voxel_mm": list(self.voxel_mm), "bounds": list(self.carve_bounds), "image_size": list(self.image_size),
               "components": self.components, "fit": {"objective": list(self.objectives), **self.fit},
               "run": {"rows_per_task": self.rows_per_task},
               "notes": self.notes, "base": self.base}
        if self.frames is not None:
            out["frames"] = self.frames
        return out


# --- config ---------------------------------------------------------------------------------------


def load_config(path: str | Path) -> SweepConfig:
    """Read and validate a sweep TOML file; every problem names the key."""
    path = Path(path)
    if not path.is_file():
        raise TorchcapError(f"sweep config {path} not found")
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise TorchcapError(f"sweep config {path} is not valid TOML: {err}") from None
    except UnicodeDecodeError:
        raise TorchcapError(f"sweep config {path} is not a text file") from None
    return parse_config(raw, base=path.resolve().parent, where=str(path))


def _fail(where: str, key: str, message: str):
    raise TorchcapError(f"{where}: key '{key}': {message}")


def _list(raw: dict, key: str, where: str, kind, check=None, message="", label: str | None = None) -> tuple:
    value = raw[key]
    key = label or key
    if isinstance(value, (str, int, float)) and not isinstance(value, bool):
        value = [value]
    if not isinstance(value, list) or not value:
        _fail(where, key, "must be a non-empty list")
    out = []
    for item in value:
        ok = isinstance(item, kind) and not isinstance(item, bool)
        if not ok or (check is not None and not check(item)):
            _fail(where, key, f"{message}, got {item!r}")
        out.append(item)
    if len(set(out)) != len(out):
        _fail(where, key, "lists a value twice")
    return tuple(out)


def parse_config(raw: dict, base: str | Path = ".", where: str = "sweep config") -> SweepConfig:
    """Validate a config given as a dict (the parsed TOML)."""
    known = {"title", "notes", "body", "motions", "rigs", "voxel_mm", "bounds", "image_size", "frames", "components",
             "fit", "run"}
    for key in raw:
        if key not in known:
            raise TorchcapError(f"{where}: unknown key '{key}' (known: {', '.join(sorted(known))})")
    for key in ("motions", "rigs", "voxel_mm"):
        if key not in raw:
            raise TorchcapError(f"{where}: missing key '{key}'")
    body = raw.get("body", "simple")
    if body not in BODIES:
        _fail(where, "body", f"must be one of {', '.join(BODIES)}, got {body!r}")
    names = motion_names(body)
    motions = _list(raw, "motions", where, str, lambda m: m in names, f"must name built-in motions ({', '.join(names)})")
    rigs = _list(raw, "rigs", where, str, None, "must be rig names or calibration paths")
    voxels = _list(raw, "voxel_mm", where, (int, float), lambda v: 1 <= v <= 500, "must be voxel sizes in mm (1 to 500)")
    voxels = tuple(float(v) for v in voxels)
    bounds = raw.get("bounds")
    if bounds is not None:
        if (not isinstance(bounds, list) or len(bounds) != 6
                or not all(isinstance(b, (int, float)) and not isinstance(b, bool) for b in bounds)):
            _fail(where, "bounds", f"must be 6 numbers [x0, y0, z0, x1, y1, z1] in metres, got {bounds!r}")
        bounds = tuple(float(b) for b in bounds)
        if not all(bounds[i] < bounds[i + 3] for i in range(3)):
            _fail(where, "bounds", f"needs x0 < x1, y0 < y1 and z0 < z1, got {list(bounds)}")
    size = raw.get("image_size", [512, 512])
    if (not isinstance(size, list) or len(size) != 2
            or not all(isinstance(s, int) and not isinstance(s, bool) and 16 <= s <= 8192 for s in size)):
        _fail(where, "image_size", f"must be [width, height] in pixels (16 to 8192), got {size!r}")
    frames = raw.get("frames")
    if frames is not None:
        from torchcap.io import parse_frames

        if not isinstance(frames, str):
            _fail(where, "frames", f"must be a range string like \"0:10\", got {frames!r}")
        try:
            parse_frames(frames)
        except TorchcapError as err:
            _fail(where, "frames", str(err))
    for key in ("title", "notes"):
        if not isinstance(raw.get(key, ""), str):
            _fail(where, key, "must be a string")
    components = raw.get("components", "connected")
    if components not in COMPONENTS:
        _fail(where, "components", f"must be one of {', '.join(repr(c) for c in COMPONENTS)}, got {components!r}")
    for name in motions:
        if not _frame_ids(frames, motion_length(body, name)):
            _fail(where, "frames", f"{frames!r} selects no frame of {name} ({motion_length(body, name)} frames)")
    from torchcap.cameras.presets import STUDIO_BOUNDS

    for spec in rigs:
        _check_rig(spec, Path(base), bounds or STUDIO_BOUNDS, where)
    objectives, fit = _parse_fit(raw.get("fit", {}), where, len(segment_names(body)))
    run = raw.get("run", {})
    if not isinstance(run, dict):
        _fail(where, "run", "must be a table")
    for key in run:
        if key != "rows_per_task":
            raise TorchcapError(f"{where}: unknown key 'run.{key}' (known: rows_per_task)")
    rows = run.get("rows_per_task", 0)
    if not isinstance(rows, int) or isinstance(rows, bool) or rows < 0:
        _fail(where, "run.rows_per_task", f"must be a whole number >= 0 (0: all rows of a motion), got {rows!r}")
    config = SweepConfig(motions=motions, rigs=rigs, voxel_mm=voxels, body=body, bounds=bounds,
                         image_size=(size[0], size[1]), frames=frames, components=components, objectives=objectives,
                         fit=fit, rows_per_task=rows, title=raw.get("title", ""), notes=raw.get("notes", ""), base=str(base))
    _check_grids(config, where)
    return config


def _parse_fit(fit: dict, where: str, n_segments: int = 14) -> tuple[tuple[str, ...], dict]:
    if not isinstance(fit, dict):
        _fail(where, "fit", "must be a table")
    options = {}
    objectives = ("paper",)
    for key, value in fit.items():
        if key == "objective":
            objectives = _list(fit, key, where, str, lambda o: o in OBJECTIVES, f"must be among {', '.join(OBJECTIVES)}",
                               label="fit.objective")
            continue
        if key not in _FIT_FIELDS:
            raise TorchcapError(f"{where}: unknown key 'fit.{key}' (known: objective, {', '.join(sorted(_FIT_FIELDS))})")
        if key == "weights":
            if (not isinstance(value, list) or len(value) != n_segments
                    or not all(isinstance(w, (int, float)) and not isinstance(w, bool) for w in value)):
                _fail(where, "fit.weights", f"must be {n_segments} numbers, one per segment of the body, got {value!r}")
            value = [float(w) for w in value]
        elif key in ("max_iterations", "max_iterations_first", "patience", "samples_per_segment"):
            if not isinstance(value, int) or isinstance(value, bool):
                _fail(where, f"fit.{key}", f"must be a whole number, got {value!r}")
        elif key == "predict":
            if not isinstance(value, bool):
                _fail(where, "fit.predict", f"must be true or false, got {value!r}")
        elif not isinstance(value, (int, float)) or isinstance(value, bool):
            _fail(where, f"fit.{key}", f"must be a number, got {value!r}")
        else:
            value = float(value)
        options[key] = value
    for objective in objectives:
        try:
            FitConfig(objective=objective, **{k: tuple(v) if k == "weights" else v for k, v in options.items()}).validate()
        except TorchcapError as err:
            raise TorchcapError(f"{where}: table 'fit': {err}") from None
    return objectives, options


def _is_path(spec: str) -> bool:
    return spec.endswith(".toml") or "/" in spec or os.sep in spec


def _rig_path(spec: str, base: Path) -> Path:
    path = Path(spec).expanduser()
    return path if path.is_absolute() else base / path


def _check_rig(spec: str, base: Path, bounds: tuple[float, ...], where: str) -> None:
    """A preset name that parses, or a calibration file that reads; warns about cameras blind to the bounds."""
    from torchcap.carving.carve import cameras_seeing
    from torchcap.io import first_rig
    from torchcap.cameras.presets import preset_parts

    if not _is_path(spec):
        try:
            preset_parts(spec)
        except TorchcapError as err:
            _fail(where, "rigs", str(err))
        return
    path = _rig_path(spec, base)
    if not path.exists():
        _fail(where, "rigs", f"calibration {spec!r} not found (looked for {path})")
    try:
        rig = first_rig(path)
    except TorchcapError as err:
        _fail(where, "rigs", f"{spec!r}: {err}")
    for name, ok in zip(rig.names, cameras_seeing(rig, bounds).tolist()):
        if not ok:
            warnings.warn(f"rig {spec}: camera {name} sees none of the carving bounds {list(bounds)}; "
                          "every voxel will be carved away", stacklevel=2)


def _check_grids(config: SweepConfig, where: str) -> None:
    from torchcap.carving.grid import VoxelGrid

    for v in config.voxel_mm:
        try:
            VoxelGrid.from_bounds(config.carve_bounds, v / 1000.0)
        except TorchcapError as err:
            _fail(where, "voxel_mm", f"{v:g} mm: {err}")


# --- plan -------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Task:
    """One batch: a motion, its (rig, voxel_mm) groups and the objectives to fit for them."""

    motion: str
    groups: tuple[tuple[str, float], ...]
    objectives: tuple[str, ...]

    def key(self, objective: str, config: SweepConfig) -> str:
        """File stem of this task's output for one objective (stable across runs of the same config)."""
        text = json.dumps([self.motion, objective, [list(g) for g in self.groups], config.settings()], sort_keys=True)
        return f"{self.motion}-{objective}-{hashlib.sha1(text.encode()).hexdigest()[:12]}"


def plan(config: SweepConfig, done: set | None = None) -> list[Task]:
    """The tasks still to run, given the ``(motion, rig, voxel_mm, objective)`` units already ``done``."""
    done = done or set()
    tasks = []
    for motion in config.motions:
        pending: dict[tuple, list[str]] = {}
        for objective in config.objectives:
            groups = tuple((r, v) for r in config.rigs for v in config.voxel_mm if (motion, r, v, objective) not in done)
            if groups:
                pending.setdefault(groups, []).append(objective)
        for groups, objectives in pending.items():
            size = config.rows_per_task or len(groups)
            for i in range(0, len(groups), size):
                tasks.append(Task(motion, groups[i:i + size], tuple(objectives)))
    return tasks


#: The objectives whose fit of a row does not depend on the other rows of its batch, to the last bit (tested:
#: the paper's for both bodies, the axis objective for the simple dummy): a sweep fits the rows of all its motions in one batch for them (:func:`units_of`), which
#: shares each step's fixed costs among more rows (the mesh dummy's four Tables 4-7 sequences, 5 frames each:
#: 22.6 s in one batch against 35.8 s one motion at a time; the simple dummy's three: 15.3 s against 21.3 s).
#: The improved objective does not qualify: its silhouette term's gradient comes out of matrix products
#: whose sums are rounded differently for other batch sizes.
JOINT_OBJECTIVES = ("paper", "axis")


@dataclass(frozen=True)
class Unit:
    """One batched fit: one objective for the rows of one or more tasks (motions of different lengths)."""

    tasks: tuple[Task, ...]
    objective: str

    def key(self, config: SweepConfig) -> str:
        """File stem of its checkpoint: its task's :meth:`Task.key` for one task."""
        if len(self.tasks) == 1:
            return self.tasks[0].key(self.objective, config)
        text = json.dumps([t.key(self.objective, config) for t in self.tasks])
        return f"joint-{self.objective}-{hashlib.sha1(text.encode()).hexdigest()[:12]}"


def units_of(config: SweepConfig, tasks: list[Task]) -> list[Unit]:
    """The fits of ``tasks``: for a :data:`JOINT_OBJECTIVES` objective the tasks in batches of up to
    ``rows_per_task`` rows (all of them if unset), one task per fit otherwise."""
    units = []
    for objective in config.objectives:
        mine = [t for t in tasks if objective in t.objectives]
        if objective not in JOINT_OBJECTIVES:
            units += [Unit((t,), objective) for t in mine]
            continue
        batch: list[Task] = []
        for task in mine:
            rows = sum(len(t.groups) for t in batch) + len(task.groups)
            if batch and config.rows_per_task and rows > config.rows_per_task:
                units.append(Unit(tuple(batch), objective))
                batch = []
            batch.append(task)
        if batch:
            units.append(Unit(tuple(batch), objective))
    return units


def frame_count(config: SweepConfig, motion_name: str) -> int:
    """Frames of ``motion_name`` that the sweep fits."""
    return len(_frame_ids(config.frames, motion_length(config.body, motion_name)))


def _frame_ids(frames: str | None, length: int) -> list[int]:
    from torchcap.io import parse_frames

    ids = list(range(length))
    sel = parse_frames(frames)
    return ids if sel is None else ids[sel]


# --- one task --------------------------------------------------------------------------------------


def _rigs_for(config: SweepConfig, spec: str, poses: torch.Tensor, frame_ids: list[int]):
    from torchcap.cameras import presets
    from torchcap.io import read_rigs

    if _is_path(spec):
        return read_rigs(_rig_path(spec, Path(config.base)), frame_ids)
    return presets.preset_rigs(spec, poses, tuple(config.image_size))


def _camera_subset(small: list, big: list) -> list[int] | None:
    """Indices of ``small``'s cameras among ``big``'s when every one is there, identical at every frame."""
    names = big[0].names
    if not set(small[0].names) <= set(names):
        return None
    cams = [names.index(n) for n in small[0].names]
    for a, b in zip(small, big):
        if a.names != small[0].names or b.names != names:
            return None
        c = torch.tensor(cams)
        if not all(torch.equal(getattr(a, k), getattr(b, k)[c]) for k in ("K", "R", "t", "dist", "sizes")):
            return None
    return cams


def _pad_masks(sils: list[torch.Tensor]) -> torch.Tensor:
    """Per-rig ``(T, C_r, H_r, W_r)`` silhouettes to one ``(T, R, C, H, W)`` tensor (zero padded)."""
    t = sils[0].shape[0]
    c = max(s.shape[1] for s in sils)
    h = max(s.shape[2] for s in sils)
    w = max(s.shape[3] for s in sils)
    out = torch.zeros(t, len(sils), c, h, w, dtype=torch.bool)
    for r, s in enumerate(sils):
        out[:, r, :s.shape[1], :s.shape[2], :s.shape[3]] = s
    return out


def _stack_masks(masks: list[torch.Tensor]) -> torch.Tensor:
    """Several tasks' ``(R_i, C_i, H_i, W_i)`` silhouettes of one frame as one ``(sum R_i, C, H, W)`` (zero padded)."""
    if len(masks) == 1:
        return masks[0]
    c, h, w = (max(m.shape[k] for m in masks) for k in (1, 2, 3))
    out = torch.zeros(sum(m.shape[0] for m in masks), c, h, w, dtype=torch.bool)
    r = 0
    for m in masks:
        out[r:r + m.shape[0], :m.shape[1], :m.shape[2], :m.shape[3]] = m
        r += m.shape[0]
    return out


@dataclass
class Prepared:
    """What every objective of a task fits to: the true postures, the rigs, silhouettes and hulls, and the
    render and carve times (:func:`prepare_task`). ``fit_hulls`` are what the fits see: each hull's largest
    component with ``components = "connected"`` (cut once for all objectives), else ``hulls`` themselves."""

    poses: torch.Tensor  # (T, 32) true postures of the fitted frames
    frame_ids: list[int]
    rigs: dict  # rig spec -> its per-frame rigs
    rig_names: list[str]
    masks: torch.Tensor  # (T, R, C, H, W)
    volumes: torch.Tensor  # (T,) true volumes
    hulls: dict  # (rig, voxel) -> per-frame hulls
    fit_hulls: dict  # the same keys
    render_ms: dict
    carve_ms: dict


def prepare_task(config: SweepConfig, task: Task, body=None) -> Prepared:
    """Render and carve every frame of one task (shared by its objectives); ``body`` None makes the config's."""
    from torchcap.bodies import make, motion, true_volume

    body = make(config.body) if body is None else body
    all_poses = motion(task.motion, body)
    frame_ids = _frame_ids(config.frames, all_poses.shape[0])
    poses = all_poses[frame_ids]
    rig_names = list(dict.fromkeys(r for r, _ in task.groups))
    rigs = {spec: _rigs_for(config, spec, poses, frame_ids) for spec in rig_names}
    masks, render_ms = _render_rigs(body, poses, rigs, rig_names)  # (T, R, C, H, W)
    hulls, carve_ms = _carve_groups(config, task, rigs, rig_names, masks)
    fit_hulls = ({g: [h.connected() for h in hs] for g, hs in hulls.items()} if config.components == "connected"
                 else hulls)
    return Prepared(poses, frame_ids, rigs, rig_names, masks, true_volume(body, poses), hulls, fit_hulls, render_ms,
                    carve_ms)


def fit_task(config: SweepConfig, task: Task, prepared: Prepared, objective: str,
             checkpoints: str | Path | None = None, progress=None, body=None) -> pd.DataFrame:
    """Fit one task's prepared frames with one objective; returns its wide DataFrame."""
    return fit_unit(config, Unit((task,), objective), [prepared], checkpoints, progress, body)[0]


def fit_unit(config: SweepConfig, unit: Unit, prepared: list[Prepared], checkpoints: str | Path | None = None,
             progress=None, body=None) -> list[pd.DataFrame]:
    """Fit the prepared frames of a unit's tasks (``prepared`` in the same order) in one batch; returns each
    task's wide DataFrame."""
    from torchcap.bodies import make

    body = make(config.body) if body is None else body
    fitted = _capture_unit(config, unit, body, prepared, checkpoints, progress)
    return [_rows(task, unit.objective, body, p.poses, p.frame_ids, p.rigs, p.hulls, p.volumes, p.render_ms,
                  p.carve_ms, f) for task, p, f in zip(unit.tasks, prepared, fitted)]


def run_task(config: SweepConfig, task: Task, checkpoints: str | Path | None = None,
             progress=None) -> dict[str, pd.DataFrame]:
    """Render, carve and fit one task; returns one wide DataFrame per objective (keyed by the objective).

    Args:
        checkpoints: folder for per-frame checkpoints (resumes a task interrupted there).
        progress: callable ``(frames_done_increment)`` after each fitted frame.
    """
    from torchcap.bodies import make

    body = make(config.body)  # one body (the mesh dummy loads its lattices once)
    prepared = prepare_task(config, task, body)
    return {objective: fit_task(config, task, prepared, objective, checkpoints, progress, body)
            for objective in task.objectives}


def _render_rigs(body, poses: torch.Tensor, rigs: dict, rig_names: list[str]):
    """Silhouettes ``(T, R, C, H, W)`` of every rig of a task (padded) and the render ms per frame of each.

    The rigs with most cameras are rendered first; a rig whose cameras all belong to one already
    rendered (P1 inside P1+top) takes its silhouettes from it (render time 0).
    """
    from torchcap.bodies.simple.silhouettes import render

    sils, render_ms = {}, {}
    for spec in sorted(rig_names, key=lambda r: -len(rigs[r][0])):
        for other in sils:
            cams = _camera_subset(rigs[spec], rigs[other])
            if cams is not None:
                w, h = (int(v) for v in rigs[spec][0].sizes.max(0).values)
                sils[spec], render_ms[spec] = sils[other][:, cams, :h, :w], 0.0
                break
        else:
            t0 = time.perf_counter()
            sils[spec] = render(body, poses, rigs[spec])
            render_ms[spec] = 1000 * (time.perf_counter() - t0) / poses.shape[0]
    return _pad_masks([sils[spec] for spec in rig_names]), render_ms


def _carve_groups(config: SweepConfig, task: Task, rigs: dict, rig_names: list[str], masks: torch.Tensor):
    """The hulls of every (rig, voxel) group at every frame, and the carve ms per frame of each group."""
    from torchcap.cameras import RigBatch
    from torchcap.carving.carve import carve
    from torchcap.carving.grid import VoxelGrid

    n_frames = masks.shape[0]
    hulls, carve_ms = {}, {}
    for spec, voxel in task.groups:
        grid = VoxelGrid.from_bounds(config.carve_bounds, voxel / 1000.0)
        r = rig_names.index(spec)
        t0 = time.perf_counter()
        out = []
        for i in range(0, n_frames, 16):  # 16 frames per call bounds memory
            out += carve(masks[i:i + 16, r, :len(rigs[spec][0])], RigBatch.stack(rigs[spec][i:i + 16]), [grid])
        carve_ms[(spec, voxel)] = 1000 * (time.perf_counter() - t0) / n_frames
        hulls[(spec, voxel)] = out
    return hulls, carve_ms


def _capture_unit(config, unit: Unit, body, prepared: list[Prepared], checkpoints, progress) -> list[dict]:
    """Batched capture of every group of the unit's tasks with its objective, checkpointed per frame. The
    rows are the tasks' groups in order; a task's rows leave the batch after its last frame.

    Returns, per task, ``poses (T, B, 32)``, ``D (T, B)``, ``iterations (T, B)`` of its ``B`` rows and its
    ``fit_ms (T,)``, the batch's wall time per frame divided by the rows in the batch.
    """
    from torchcap.bodies import initial_heading
    from torchcap.cameras import RigBatch
    from torchcap.fitting import capture, make_targets

    tasks, objective = unit.tasks, unit.objective
    lengths = [p.masks.shape[0] for p in prepared]
    sizes = [len(t.groups) for t in tasks]
    starts = [sum(sizes[:i]) for i in range(len(tasks))]
    n_frames = max(lengths)
    live = [[i for i in range(len(tasks)) if lengths[i] > f] for f in range(n_frames)]  # the tasks at each frame
    rows = [torch.cat([torch.arange(starts[i], starts[i] + sizes[i]) for i in ids]) for ids in live]
    path = None
    empty = {"poses": [], "D": [], "iterations": [], "fit_ms": []}
    state = empty
    if checkpoints is not None and Path(checkpoints).is_dir():
        path = Path(checkpoints) / f"{unit.key(config)}.pt"
        if path.is_file():
            try:
                state = torch.load(path, weights_only=True)
            except Exception:  # unreadable (cut short): the unit starts again
                state = empty
    done = len(state["poses"])
    if progress is not None and done:
        progress(sum(min(done, n) for n in lengths))

    def targets():  # the hulls are already what the fit sees (Prepared.fit_hulls)
        for f in range(done, n_frames):
            hs = [prepared[i].fit_hulls[g][f] for i in live[f] for g in tasks[i].groups]
            if objective != "improved":
                yield rows[f], make_targets(hs, connected=False)
                continue
            names = [(i, r) for i in live[f] for r in prepared[i].rig_names]
            batch = RigBatch.stack([prepared[i].rigs[r][f] for i, r in names])
            masks = _stack_masks([prepared[i].masks[f] for i in live[f]])
            view = [names.index((i, r)) for i in live[f] for r, _ in tasks[i].groups]
            yield rows[f], make_targets(hs, masks[:, :batch.n_cameras], batch, view, connected=False)

    def record(t, result, ms):
        f = done + t
        full = {"poses": torch.full((sum(sizes), result.poses.shape[1]), float("nan"), dtype=result.poses.dtype),
                "D": torch.full((sum(sizes),), float("nan"), dtype=result.objective_D.dtype),
                "iterations": torch.zeros(sum(sizes), dtype=result.iterations.dtype)}
        for key, value in (("poses", result.poses), ("D", result.objective_D), ("iterations", result.iterations)):
            state[key].append(full[key].index_copy_(0, rows[f], value))
        state["fit_ms"].append(ms)
        if path is not None:
            tmp = path.with_suffix(".tmp")
            torch.save(state, tmp)
            os.replace(tmp, path)
        if progress is not None:
            progress(len(live[f]))

    if done < n_frames:
        previous = state["poses"][-1] if done else None
        before = state["poses"][-2] if done > 1 else None
        heading = torch.cat([torch.full((sizes[i],), initial_heading(config.body, t.motion, p.frame_ids[0]),
                                        dtype=torch.float64) for i, (t, p) in enumerate(zip(tasks, prepared))])
        capture(body, targets(), heading, config.fit_config(objective), progress=record, previous=previous,
                before=before)
    out = []
    for i in range(len(tasks)):
        n, cols = lengths[i], slice(starts[i], starts[i] + sizes[i])
        out.append({"poses": torch.stack(state["poses"][:n])[:, cols], "D": torch.stack(state["D"][:n])[:, cols],
                    "iterations": torch.stack(state["iterations"][:n])[:, cols],
                    "fit_ms": [ms / len(rows[f]) for f, ms in enumerate(state["fit_ms"][:n])]})
    return out


def _rows(task, objective, body, poses, frame_ids, rigs, hulls, true_volume, render_ms, carve_ms, fitted) -> pd.DataFrame:
    """The wide table of one task and objective: result columns, the part errors and the 32 fitted parameters.

    The mesh dummy's rows also carry ``vertex_error_mm``, its error measure in the paper (section 4.4).
    """
    from torchcap.bodies import name_of
    from torchcap.bodies.mesh.model import vertex_error
    from torchcap.metrics import part_errors, posture_error

    body_name = name_of(body)

    tables = []
    for b, (spec, voxel) in enumerate(task.groups):
        recovered = fitted["poses"][:, b]
        parts = part_errors(body, poses, recovered).numpy()
        error = posture_error(body, poses, recovered).numpy()
        hs = hulls[(spec, voxel)]
        volume = [h.volume_m3 for h in hs]
        table = pd.DataFrame({
            "motion": task.motion, "rig": spec, "n_cameras": len(rigs[spec][0]), "voxel_mm": voxel,
            "objective": objective, "frame": frame_ids,
            "volume_ratio": [v / float(tv) for v, tv in zip(volume, true_volume)],
            "posture_error_mm": error, "objective_D": fitted["D"][:, b].numpy(),
            "iterations": fitted["iterations"][:, b].numpy(),
            "inner_voxels": [h.inner_voxels for h in hs], "boundary_voxels": [h.boundary_voxels for h in hs],
            "hull_volume_m3": volume, "true_volume_m3": true_volume.numpy(),
            "render_ms": render_ms[spec], "carve_ms": carve_ms[(spec, voxel)],
            "fit_ms": fitted["fit_ms"],
        })
        if body_name == "mesh":
            table.insert(table.columns.get_loc("posture_error_mm") + 1, "vertex_error_mm",
                         vertex_error(body, poses, recovered).numpy())
        for j, name in enumerate(segment_names(body_name)):
            table[name] = parts[:, j]
        for k, name in enumerate(parameter_names(body_name)):
            table[name] = recovered[:, k].numpy()
        tables.append(table)
    return pd.concat(tables, ignore_index=True)


# --- storage -------------------------------------------------------------------------------------


class Store:
    """A sweep's output folder: per-task group files, the derived CSVs and checkpoints."""

    def __init__(self, out: str | Path, config: SweepConfig):
        self.out = Path(out)
        self.groups = self.out / "groups"
        self.checkpoints = self.out / "checkpoints"
        self.config = config

    def open(self) -> None:
        """Create the folder, or check that the sweep already in it has the same settings."""
        import tomli_w

        if self.out.exists() and not self.out.is_dir():
            raise TorchcapError(f"--out {self.out} exists and is not a folder")
        stored = self.out / "sweep.toml"
        if stored.is_file():
            previous = tomllib.loads(stored.read_text())
            before = previous.get("settings", {})
            now = json.loads(json.dumps(_drop_none(self.config.settings())))
            if before != now:
                keys = [k for k in set(before) | set(now) if before.get(k) != now.get(k)]
                raise TorchcapError(f"{self.out} holds a sweep with different settings ({', '.join(sorted(keys))}); "
                                    "use another --out, or delete the folder to start again")
            code = previous.get("code")
            if code != code_fingerprint() and self._computed():
                raise TorchcapError(
                    f"{self.out} holds rows computed by other torchcap code (code fingerprint {code or 'not recorded'}, "
                    f"this code {code_fingerprint()}); resuming would mix them with rows of this code. Finish the "
                    f"sweep with the code that started it, use another --out, or delete {self.groups} and "
                    f"{self.checkpoints} to compute every row again")
        self.groups.mkdir(parents=True, exist_ok=True)
        self.checkpoints.mkdir(exist_ok=True)
        data = {"config": _drop_none(self.config.to_toml()), "settings": _drop_none(self.config.settings()),
                "code": code_fingerprint()}
        _atomic_write(stored, tomli_w.dumps(data))

    def _computed(self) -> bool:
        """Does the folder hold rows a run would reuse (finished groups or checkpoints)?"""
        return any(self.groups.glob("*.csv")) or any(self.checkpoints.glob("*.pt"))

    def wide(self) -> pd.DataFrame:
        """Every finished row (all group files), in a stable order."""
        files = sorted(self.groups.glob("*.csv"))
        if not files:
            return pd.DataFrame(columns=RESULT_COLUMNS)
        table = pd.concat([pd.read_csv(f, dtype={"rig": str}) for f in files], ignore_index=True)
        return _ordered(table, self.config)

    def done(self) -> set:
        table = self.wide()
        if table.empty:
            return set()
        units = set()
        for (m, r, v, o), g in table.groupby(["motion", "rig", "voxel_mm", "objective"]):
            if len(g) == frame_count(self.config, m):
                units.add((m, r, float(v), o))
        return units

    def save(self, task: Task, objective: str, table: pd.DataFrame) -> None:
        """Write one finished (task, objective) atomically, rebuild the CSVs, drop its checkpoint."""
        key = task.key(objective, self.config)
        _atomic_write(self.groups / f"{key}.csv", table.to_csv(index=False))
        self.write_csvs()
        (self.checkpoints / f"{key}.pt").unlink(missing_ok=True)

    def write_csvs(self) -> pd.DataFrame:
        """``results.csv``, ``parts.csv`` and ``poses.csv`` from the group files; returns the wide table."""
        table = self.wide()
        keys = ["motion", "rig", "n_cameras", "voxel_mm", "objective", "frame"]
        # results keep 10 significant digits; part errors (mm) and parameters (m, rad) 7, i.e. below a micrometre
        body = self.config.body
        results = MESH_RESULT_COLUMNS if body == "mesh" else RESULT_COLUMNS
        for name, columns, digits in (("results.csv", results, 10), ("parts.csv", keys + list(segment_names(body)), 7),
                                      ("poses.csv", keys + parameter_names(body), 7)):
            present = [c for c in columns if c in table.columns]
            _atomic_write(self.out / name, table[present].to_csv(index=False, float_format=f"%.{digits}g"))
        return table


def _drop_none(d: dict) -> dict:
    return {k: (_drop_none(v) if isinstance(v, dict) else v) for k, v in d.items() if v is not None}


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _ordered(table: pd.DataFrame, config: SweepConfig) -> pd.DataFrame:
    """Rows in config order: motion, rig, voxel, objective, frame (rows of dropped config entries last)."""
    def rank(values, order):
        index = {v: i for i, v in enumerate(order)}
        return values.map(lambda v: index.get(v, len(order)))

    table = table.assign(_m=rank(table["motion"], config.motions), _r=rank(table["rig"], config.rigs),
                         _v=rank(table["voxel_mm"].astype(float), config.voxel_mm),
                         _o=rank(table["objective"], config.objectives))
    table = table.sort_values(["_m", "motion", "_r", "rig", "_v", "voxel_mm", "_o", "objective", "frame"], kind="stable")
    return table.drop(columns=["_m", "_r", "_v", "_o"]).reset_index(drop=True)


# --- running ------------------------------------------------------------------------------------


def run(config: SweepConfig | str | Path, out: str | Path | None = None, scheduler: str | None = None,
        workers: int | None = None, progress: bool = False) -> pd.DataFrame:
    """Run a sweep; returns the wide results table (results, part errors and fitted parameters per row).

    Args:
        config: a :class:`SweepConfig` or the path of a TOML file.
        out: output folder (results are written, and a rerun resumes there); None keeps
            everything in memory.
        scheduler: address of a Dask scheduler (``tcp://host:8786``): tasks run on its workers.
        workers: start a local Dask cluster with this many worker processes.
        progress: show a tqdm progress bar.
    """
    if not isinstance(config, SweepConfig):
        config = load_config(config)
    store = Store(out, config) if out is not None else None
    if store is not None:
        store.open()
    done = store.done() if store is not None else set()
    tasks = plan(config, done)
    total = sum(frame_count(config, t.motion) * len(t.objectives) for t in tasks)
    from tqdm.auto import tqdm

    bar = tqdm(total=total, unit="frame", desc="sweep", disable=not progress, leave=True)
    finished: list[pd.DataFrame] = []

    def keep(task, objective, table):
        if store is not None:
            store.save(task, objective, table)
        finished.append(table)

    try:
        if scheduler is None and workers is None:
            _run_serial(config, tasks, store, bar, keep)
        else:
            _run_dask(config, tasks, store, scheduler, workers, bar, keep)
    finally:
        bar.close()
    if store is not None:
        return store.write_csvs()
    if not finished:
        return pd.DataFrame(columns=RESULT_COLUMNS)
    return _ordered(pd.concat(finished, ignore_index=True), config)


def _run_serial(config, tasks, store, bar, keep) -> None:
    """Run the units in this process, each task prepared (rendered and carved) when a unit first needs it and
    let go after the last unit that does."""
    from torchcap.bodies import make

    body = make(config.body)  # one body (the mesh dummy loads its lattices once)
    units = units_of(config, tasks)
    checkpoints = store.checkpoints if store is not None else None
    prepared: dict[Task, Prepared] = {}
    for n, unit in enumerate(units):
        for task in unit.tasks:
            if task not in prepared:
                prepared[task] = prepare_task(config, task, body)
        rows = sum(len(t.groups) for t in unit.tasks)
        bar.set_postfix_str(f"{'+'.join(t.motion for t in unit.tasks)}, {unit.objective}: {rows} rows", refresh=False)
        tables = fit_unit(config, unit, [prepared[t] for t in unit.tasks], checkpoints, bar.update, body)
        for task, table in zip(unit.tasks, tables):
            keep(task, unit.objective, table)
        for task in list(prepared):
            if not any(task in later.tasks for later in units[n + 1:]):
                del prepared[task]


def _dask_prepare(config: SweepConfig, task: Task, threads: int) -> Prepared:
    torch.set_num_threads(threads)
    return prepare_task(config, task)


def _dask_fit(config: SweepConfig, unit: Unit, prepared: list[Prepared], checkpoints: str | None,
              threads: int) -> list[pd.DataFrame]:
    torch.set_num_threads(threads)
    return fit_unit(config, unit, prepared, checkpoints)


#: Fitting time per (row, frame) of each body's objectives relative to its paper objective, as measured in
#: sweeps (orders the fits handed out, :func:`_run_dask`). The simple dummy's improved objective fits each frame
#: from two starts and samples the silhouettes: 539 against 132 ms (`torchcap bench fit`, 2026-12-16). The mesh
#: dummy's paper objective stops later (``MESH_PAPER_TRACKING``): its improved objective took 251 s against 274 s
#: of the paper's in the Tables 4-7 sweep of 2026-12-16 (0.92), 209 against 208 s on the faster machine before.
FIT_COST = {"simple": {"paper": 1.0, "axis": 1.0, "improved": 4.0}, "mesh": {"paper": 1.0, "axis": 1.0, "improved": 0.9}}


#: A fit of several tasks in one batch (:data:`JOINT_OBJECTIVES`) costs about this much of their fits one at a
#: time: 0.63 and 0.72 (see there), and 0.74 and 0.78 after the first frame (the mesh dummy's walk and run, 10
#: frames, alternated in one process).
JOINT_COST = 0.75


def _fit_cost(config: SweepConfig, unit: Unit) -> float:
    """A unit's fitting cost, estimated: frames times rows of its tasks times :data:`FIT_COST`."""
    cost = sum(frame_count(config, t.motion) * len(t.groups) for t in unit.tasks) * FIT_COST[config.body][unit.objective]
    return cost * (JOINT_COST if len(unit.tasks) > 1 else 1.0)


#: Dask settings of :func:`local_cluster`: its event loops' health tick (20 ms by default), system monitor (500 ms)
#: and work stealing (every 100 ms).
QUIET_CLUSTER = {"distributed.admin.tick.interval": "1s", "distributed.admin.system-monitor.interval": "5s",
                 "distributed.scheduler.work-stealing": False}


def local_cluster(workers: int):
    """A Dask ``LocalCluster`` of ``workers`` single-threaded worker processes for sweeps.

    Dask's nannies set ``MALLOC_TRIM_THRESHOLD_=65536`` in their workers, which makes glibc hand PyTorch's large
    temporaries back to the system at every free: the mesh dummy's fits then ran 3 times slower, most of the
    time in the kernel. Here it is left unset, so glibc keeps its adaptive thresholds: not set by the nannies,
    and not inherited from this process (where an earlier cluster's nannies may have set it).

    The cluster's own upkeep is slowed too (``QUIET_CLUSTER``): with Dask's defaults this process (scheduler and
    nannies) used 7.4 % of a core while the workers fitted, taken from them on a 2-core machine; with these
    settings 2.3 % (CPU ticks over 30 s of a two-worker sweep, on the slow machine of 2026-12-16). Tasks are
    placed on workers by :func:`_run_dask` itself, so work stealing has nothing to do.
    """
    import dask
    from dask.distributed import LocalCluster

    inherited = os.environ.pop("MALLOC_TRIM_THRESHOLD_", None)
    try:
        with dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None, **QUIET_CLUSTER}):
            return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
    finally:
        if inherited is not None:
            os.environ["MALLOC_TRIM_THRESHOLD_"] = inherited


def next_unit(to_prepare: list[Task], units: list[Unit], ready: set) -> Task | Unit | None:
    """What a free worker thread does next, taken out of the lists: a task still to prepare (render and carve),
    the first in ``to_prepare``, while any is left; else the first fit in ``units`` (sorted costliest first)
    whose tasks are all in ``ready`` (prepared); None if nothing can start yet."""
    if to_prepare:
        return to_prepare.pop(0)
    pick = next((u for u in units if all(t in ready for t in u.tasks)), None)
    if pick is not None:
        units.remove(pick)
    return pick


def _run_dask(config, tasks, store, scheduler, workers, bar, keep) -> None:
    """Run the tasks on a Dask cluster; results are written by this process as tasks finish."""
    try:
        from dask.distributed import Client, as_completed
    except ImportError:
        raise TorchcapError("--scheduler and --workers need Dask: pip install 'torchcap[dask]'") from None
    cluster = None
    try:
        if scheduler is not None:
            client = Client(scheduler, timeout="20s")
        else:
            cluster = local_cluster(workers)
            client = Client(cluster)
    except (OSError, TimeoutError) as err:
        raise TorchcapError(f"cannot reach the Dask scheduler {scheduler}: {err}") from None
    # a local cluster shares this machine's cores among its workers; remote workers get this process's count
    threads = torch.get_num_threads() if workers is None else max(1, torch.get_num_threads() // workers)
    try:
        checkpoints = str(store.checkpoints.resolve()) if store is not None else None
        # Each task is rendered and carved once (a "prepare"); its objectives are then fitted as units of their
        # own (units_of: one task's, or several tasks' in one batch). Both are handed out here, one per worker
        # thread as each frees up: the prepares first, largest first, then the costliest fit whose tasks are
        # prepared (longest-first list scheduling; left to itself the scheduler keeps a task's fits on the worker
        # that holds its silhouettes). A thread with no fit ready waits for the next prepare to finish instead of
        # for all of them.
        slots = [a for a, w in client.scheduler_info()["workers"].items() for _ in range(max(1, w.get("nthreads", 1)))]
        units = sorted(units_of(config, tasks), key=lambda u: -_fit_cost(config, u))
        to_prepare = sorted(tasks, key=lambda t: -frame_count(config, t.motion) * len(t.groups))
        prepared, ready, running, finished = {}, set(), {}, as_completed()

        def start(address) -> bool:
            """Start the next unit on a free worker thread; False if none can start yet."""
            pick = next_unit(to_prepare, units, ready)
            if pick is None:
                return False
            if isinstance(pick, Task):
                future = prepared[pick] = client.submit(_dask_prepare, config, pick, threads, pure=False,
                                                        workers=[address], allow_other_workers=True)
            else:
                future = client.submit(_dask_fit, config, pick, [prepared[t] for t in pick.tasks], checkpoints,
                                       threads, pure=False, workers=[address], allow_other_workers=True)
            running[future] = (pick, address)
            finished.add(future)
            return True

        idle = [a for a in slots if not start(a)]
        for future in finished:
            pick, address = running.pop(future)
            if isinstance(pick, Task):  # a prepare: its result stays on its worker for the fits
                if future.status == "error":
                    future.result()  # raises the worker's error here
                ready.add(pick)
            else:
                for task, table in zip(pick.tasks, future.result()):
                    keep(task, pick.objective, table)
                    bar.update(frame_count(config, task.motion))
            idle = [a for a in idle + [address] if not start(a)]
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def error_column(table: pd.DataFrame) -> str:
    """The paper's error measure of a results table's body: the vertex error for the mesh dummy
    (``vertex_error_mm``), the posture error for the simple one."""
    return "vertex_error_mm" if "vertex_error_mm" in table.columns else "posture_error_mm"


def summary_table(table: pd.DataFrame) -> pd.DataFrame:
    """Per (motion, rig, voxel, objective): the paper's statistics of its error measure (:func:`error_column`),
    the published mean where the paper has one, volume ratio and times."""
    from torchcap.report.paper import published

    rows = []
    keys = ["motion", "rig", "voxel_mm", "objective"]
    column = error_column(table)
    body = "mesh" if column == "vertex_error_mm" else "simple"
    for (m, r, v, o), g in table.groupby(keys, sort=False):
        e = g[column].to_numpy(dtype=float)
        whole = len(g) == motion_length(body, m)
        paper = published(m, r, v, body) if whole else None  # published over whole sequences
        rows.append({"motion": m, "rig": r, "voxel_mm": v, "objective": o, "frames": len(g),
                     "mean": e.mean(), "std": e.std(), "variance": e.var(), "min": e.min(), "max": e.max(),
                     "posture_mean": g["posture_error_mm"].mean(),
                     "paper_mean": paper["mean"] if paper else float("nan"),
                     "volume_ratio": g["volume_ratio"].mean(), "iterations": g["iterations"].mean(),
                     "fit_ms": g["fit_ms"].mean(), "carve_ms": g["carve_ms"].mean()})
    return pd.DataFrame(rows)
