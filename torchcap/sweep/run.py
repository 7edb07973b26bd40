"""Running a sweep: each task rendered and carved once (:func:`prepare_task`), its rows fitted in units
(:func:`fit_unit`), in this process (:func:`run`) or on Dask workers (:func:`local_cluster`, :func:`next_unit`)."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd
import torch

from torchcap.cameras import RigBatch
from torchcap.errors import TorchcapError
from torchcap.sweep.config import SweepConfig, _frame_ids, _is_path, _rig_path, fit_name, load_config, split_fit
from torchcap.sweep.plan import Task, Unit, frame_count, plan, units_of
from torchcap.sweep.store import RESULT_COLUMNS, Store, _ordered

if TYPE_CHECKING:
    from distributed import Future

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
    """What every objective of a task fits to: the true postures, each studio's (rig under a condition) rigs as
    given to the carver and the fit, silhouettes, missing masks and hulls, and the render and carve times
    (:func:`prepare_task`). ``fit_hulls`` are what the fits see: each hull's largest component with
    ``components = "connected"`` (cut once for all objectives), else ``hulls`` themselves."""

    poses: torch.Tensor  # (T, 32) true postures of the fitted frames
    frame_ids: list[int]
    rigs: dict  # (rig spec, condition) -> its per-frame rigs as calibrated (the true ones in ideal conditions)
    studios: list[tuple[str, str]]  # the (rig spec, condition) pairs, in the order of masks' second axis
    masks: torch.Tensor  # (T, S, C, H, W) the silhouettes as segmented
    missing: torch.Tensor  # (T, S, C) True where a camera's mask is missing: it is left out of carving and fit
    volumes: torch.Tensor  # (T,) true volumes
    hulls: dict  # (rig, voxel, condition) -> per-frame hulls
    fit_hulls: dict  # the same keys
    render_ms: dict  # (rig, condition) -> ms per frame (rendering and the condition's segmentation errors)
    carve_ms: dict  # (rig, voxel, condition) -> ms per frame

    def gone(self, studio: tuple[str, str], frame: int) -> torch.Tensor:
        """``(C,)`` the studio's cameras whose masks are missing at the ``frame``-th fitted frame."""
        return self.missing[frame, self.studios.index(studio)]


def _renders_differently(condition) -> bool:
    """Does the condition change what the cameras record (timing, shadow, clothing), not only its processing?"""
    return bool(condition.sync_frames or condition.shadow_m or condition.clothing_mm)


def prepare_task(config: SweepConfig, task: Task, body=None) -> Prepared:
    """Render every studio of one task, degrade its masks and calibration by its condition
    (:mod:`torchcap.conditions`) and carve (shared by its objectives); ``body`` None makes the config's."""
    from torchcap import conditions
    from torchcap.bodies import make

    body = config.subject_body(task.subject, make(config.body) if body is None else body)
    all_poses = config.truth(body, task.motion, task.studios[0][0])  # one rig per task when placed at the rig
    frame_ids = _frame_ids(config.frames, all_poses.shape[0])
    poses = all_poses[frame_ids]
    studios = task.studios
    specs = list(dict.fromkeys(r for r, _ in studios))
    true_rigs = {spec: _rigs_for(config, spec, poses, frame_ids) for spec in specs}
    plain = [spec for spec in specs if any(r == spec and not _renders_differently(config.condition(c))
                                           for r, c in studios)]
    ideal, ideal_ms = _render_rigs(body, poses, true_rigs, plain) if plain else (None, dict[str, float]())
    masks, missing, given, render_ms = [], [], {}, {}
    for spec, name in studios:
        condition = config.condition(name)
        t0 = time.perf_counter()
        if _renders_differently(condition):
            seen = conditions.render(body, all_poses, frame_ids, true_rigs[spec], condition, spec)
        else:
            assert ideal is not None
            seen = ideal[:, plain.index(spec), :len(true_rigs[spec][0])]
        if condition.is_ideal:
            out = conditions.Degraded(seen, true_rigs[spec], torch.zeros(seen.shape[:2], dtype=torch.bool))
        else:
            out = conditions.apply(seen, true_rigs[spec], condition, spec, task.motion, frame_ids)
        extra = 0.0 if condition.is_ideal else 1000 * (time.perf_counter() - t0) / len(frame_ids)
        masks.append(out.masks)
        missing.append(out.missing)
        given[(spec, name)] = out.rigs
        render_ms[(spec, name)] = extra + (0.0 if _renders_differently(condition) else ideal_ms[spec])
    cameras = max(m.shape[1] for m in missing)
    gone = torch.zeros(len(frame_ids), len(studios), cameras, dtype=torch.bool)
    for s, m in enumerate(missing):
        gone[:, s, :m.shape[1]] = m
    prepared = Prepared(poses, frame_ids, given, studios, _pad_masks(masks), gone, body.true_volume(poses), {}, {},
                        render_ms, {})
    prepared.hulls, prepared.carve_ms = _carve_groups(config, task, prepared)
    prepared.fit_hulls = ({g: [h.connected() for h in hs] for g, hs in prepared.hulls.items()}
                          if config.components == "connected" else prepared.hulls)
    return prepared


def fit_unit(config: SweepConfig, unit: Unit, prepared: list[Prepared], checkpoints: str | Path | None = None,
             progress=None, body=None) -> list[pd.DataFrame]:
    """Fit the prepared frames of a unit's tasks (``prepared`` in the same order) in one batch; returns each
    task's wide DataFrame. The fit's body is the nominal one, the subject's (shape "true": a unit holds one
    subject's tasks) or, for an estimate, the nominal one that each row's estimate starts from."""
    from torchcap.bodies import make

    nominal = make(config.body) if body is None else body
    shape = split_fit(unit.objective)[1]
    fit_body = config.subject_body(unit.tasks[0].subject, nominal) if shape == "true" else nominal
    fitted = _capture_unit(config, unit, fit_body, prepared, checkpoints, progress)
    return [_rows(task, unit.objective, config.subject_body(task.subject, nominal), fit_body, p.poses, p.frame_ids,
                  p.rigs, p.hulls, p.volumes, p.render_ms, p.carve_ms, f, edge_cameras(p))
            for task, p, f in zip(unit.tasks, prepared, fitted)]


def edge_cameras(prepared: Prepared) -> dict:
    """``(rig, condition) -> (T,)`` how many cameras' silhouettes reach their image's edge at each fitted frame
    (the subject leaves those views there: :func:`torchcap.cameras.coverage.touching_edge`)."""
    from torchcap.cameras.coverage import touching_edge

    return {studio: (touching_edge(prepared.masks[:, s], prepared.rigs[studio][0].sizes)
                     & ~prepared.missing[:, s, :len(prepared.rigs[studio][0])]).sum(1)
            for s, studio in enumerate(prepared.studios)}


def _render_rigs(body, poses: torch.Tensor, rigs: dict, rig_names: list[str]):
    """Silhouettes ``(T, R, C, H, W)`` of every rig of a task (padded) and the render ms per frame of each.

    The rigs with most cameras are rendered first; a rig whose cameras all belong to one already
    rendered (P1 inside P1+top) takes its silhouettes from it (render time 0).
    """
    sils: dict[str, torch.Tensor] = {}
    render_ms: dict[str, float] = {}
    for spec in sorted(rig_names, key=lambda r: -len(rigs[r][0])):
        for other in sils:
            cams = _camera_subset(rigs[spec], rigs[other])
            if cams is not None:
                w, h = (int(v) for v in rigs[spec][0].sizes.max(0).values)
                sils[spec], render_ms[spec] = sils[other][:, cams, :h, :w], 0.0
                break
        else:
            t0 = time.perf_counter()
            sils[spec] = body.render(poses, rigs[spec])
            render_ms[spec] = 1000 * (time.perf_counter() - t0) / poses.shape[0]
    return _pad_masks([sils[spec] for spec in rig_names]), render_ms


def _carve_groups(config: SweepConfig, task: Task, prepared: Prepared):
    """The hulls of every (rig, voxel, condition) group at every frame, and the carve ms per frame of each."""
    from torchcap.carving.carve import carve
    from torchcap.carving.grid import VoxelGrid

    n_frames = prepared.masks.shape[0]
    hulls, carve_ms = {}, {}
    for spec, voxel, name in task.groups:
        grid = VoxelGrid.from_bounds(config.bounds_for(task.motion, spec), voxel / 1000.0)
        s = prepared.studios.index((spec, name))
        cameras = len(prepared.rigs[(spec, name)][0])
        t0 = time.perf_counter()
        out = []
        for i in range(0, n_frames, 16):  # 16 frames per call bounds memory
            part = slice(i, i + 16)
            rigs = prepared.rigs[(spec, name)][part]
            gone = [prepared.gone((spec, name), f) for f in range(i, i + len(rigs))]
            out += carve(prepared.masks[part, s, :cameras], RigBatch.stack(rigs, gone), [grid])
        carve_ms[(spec, voxel, name)] = 1000 * (time.perf_counter() - t0) / n_frames
        hulls[(spec, voxel, name)] = out
    return hulls, carve_ms


def _capture_unit(config, unit: Unit, body, prepared: list[Prepared], checkpoints, progress) -> list[dict]:
    """Batched capture of every group of the unit's tasks with its objective, checkpointed per frame. The
    rows are the tasks' groups in order; a task's rows leave the batch after its last frame.

    Returns, per task, ``poses (T, B, 32)``, ``D (T, B)``, ``iterations``, ``recoveries`` and ``hypotheses``
    ``(T, B)`` of its ``B`` rows and its
    ``fit_ms (T,)``, the batch's wall time per frame divided by the rows in the batch.
    """
    from torchcap.bodies import initial_heading
    from torchcap.fitting import capture, make_targets
    from torchcap.fitting import objective as objective_spec

    tasks, (objective, shape) = unit.tasks, split_fit(unit.objective)
    needs_silhouettes = objective_spec(objective).needs_silhouettes
    lengths = [p.masks.shape[0] for p in prepared]
    sizes = [len(t.groups) for t in tasks]
    starts = [sum(sizes[:i]) for i in range(len(tasks))]
    n_frames = max(lengths)
    live = [[i for i in range(len(tasks)) if lengths[i] > f] for f in range(n_frames)]  # the tasks at each frame
    rows = [torch.cat([torch.arange(starts[i], starts[i] + sizes[i]) for i in ids]) for ids in live]
    path = None
    empty: dict[str, list] = {"poses": [], "D": [], "iterations": [], "recoveries": [], "hypotheses": [],
                              "fit_ms": []}
    state = empty
    if checkpoints is not None and Path(checkpoints).is_dir():
        path = Path(checkpoints) / f"{unit.key(config)}.pt"
        if path.is_file():
            try:
                state = torch.load(path, weights_only=True)
            except Exception:  # unreadable (cut short): the unit starts again
                state = empty
            if set(empty) - set(state):  # written by an older torchcap: the unit starts again
                state = empty
    done = len(state["poses"])
    if progress is not None and done:
        progress(sum(min(done, n) for n in lengths))

    def targets():  # the hulls are already what the fit sees (Prepared.fit_hulls)
        for f in range(done, n_frames):
            hs = [prepared[i].fit_hulls[g][f] for i in live[f] for g in tasks[i].groups]
            if not needs_silhouettes:
                yield rows[f], make_targets(hs, connected=False)
                continue
            names = [(i, st) for i in live[f] for st in prepared[i].studios]
            batch = RigBatch.stack([prepared[i].rigs[st][f] for i, st in names],
                                   [prepared[i].gone(st, f) for i, st in names])
            masks = _stack_masks([prepared[i].masks[f] for i in live[f]])
            view = [names.index((i, (r, c))) for i in live[f] for r, _, c in tasks[i].groups]
            tolerance = [config.condition(c).tolerance_px for _, (_, c) in names]
            yield rows[f], make_targets(hs, masks[:, :batch.n_cameras], batch, view, connected=False,
                                        tolerance_px=tolerance)

    unsaved: list[int] = []  # rows of the frames recorded since the last checkpoint

    def record(t, result, ms):
        f = done + t
        full = {"poses": torch.full((sum(sizes), result.poses.shape[1]), float("nan"), dtype=result.poses.dtype),
                "D": torch.full((sum(sizes),), float("nan"), dtype=result.objective_D.dtype),
                **{k: torch.zeros(sum(sizes), dtype=torch.long) for k in ("iterations", "recoveries", "hypotheses")}}
        ones = torch.ones_like(result.iterations)
        for key, value in (("poses", result.poses), ("D", result.objective_D), ("iterations", result.iterations),
                           ("recoveries", ones * 0 if result.recoveries is None else result.recoveries),
                           ("hypotheses", ones if result.hypotheses is None else result.hypotheses)):
            state[key].append(full[key].index_copy_(0, rows[f], value))
        state["fit_ms"].append(ms)
        unsaved.append(len(live[f]))

    def save():  # every frame recorded is final: a rerun goes on from here exactly; then the bar moves
        if path is not None:
            tmp = path.with_suffix(".tmp")
            torch.save(state, tmp)
            os.replace(tmp, path)
        while unsaved:
            n = unsaved.pop(0)
            if progress is not None:
                progress(n)

    facing = [initial_heading(config.body, config.motion(t.motion), p.frame_ids[0]) for t, p in zip(tasks, prepared)]
    heading = torch.cat([torch.full((sizes[i],), h, dtype=torch.float64) for i, h in enumerate(facing)])
    if shape == "estimate":  # every pass reads the frames again; the unit is checkpointed once it is done
        return _estimate_unit(config, unit, body, prepared, targets, heading, lengths, sizes, starts, progress)
    if done < n_frames:
        previous = state["poses"][-1] if done else None
        before = state["poses"][-2] if done > 1 else None
        capture(body, targets(), heading, config.fit_config(objective), progress=record, previous=previous,
                before=before, checkpoint=save)
    out = []
    for i in range(len(tasks)):
        n, cols = lengths[i], slice(starts[i], starts[i] + sizes[i])
        out.append({"poses": torch.stack(state["poses"][:n])[:, cols], "D": torch.stack(state["D"][:n])[:, cols],
                    "iterations": torch.stack(state["iterations"][:n])[:, cols],
                    "recoveries": torch.stack(state["recoveries"][:n])[:, cols],
                    "hypotheses": torch.stack(state["hypotheses"][:n])[:, cols],
                    "fit_ms": [ms / len(rows[f]) for f, ms in enumerate(state["fit_ms"][:n])]})
    return out


def _estimate_unit(config, unit, body, prepared, targets, heading, lengths, sizes, starts, progress) -> list[dict]:
    """:func:`_capture_unit` for ``shape = "estimate"`` (:func:`torchcap.fitting.shape.capture_estimating_shape`):
    the same per-task dictionaries, with each row's estimated dimensions (``shapes`` ``(B, S)``)."""
    from torchcap.fitting.shape import capture_estimating_shape

    objective = split_fit(unit.objective)[0]
    out = capture_estimating_shape(body, targets, heading, config.fit_config(objective), config.shape_config())
    if progress is not None:
        progress(sum(lengths))
    results = []
    for i in range(len(unit.tasks)):
        n, cols = lengths[i], slice(starts[i], starts[i] + sizes[i])
        results.append({"poses": out.poses[:n, cols], "D": out.objective_D[:n, cols],
                        "iterations": out.iterations[:n, cols],
                        "recoveries": out.recoveries[:n, cols], "hypotheses": out.hypotheses[:n, cols],
                        "fit_ms": [ms / sum(sizes) for ms in out.fit_ms[:n]], "shapes": out.shapes[cols]})
    return results


#: results' ``status`` of a frame fitted as usual, and of one whose hull is empty (nothing to fit: the tracker
#: keeps the posture it had, and takes up again at the next frame with a hull)
OK, EMPTY_HULL = "ok", "empty hull"


def frame_status(hull) -> str:
    """:data:`OK`, or :data:`EMPTY_HULL` for a hull without a voxel."""
    return EMPTY_HULL if hull.inner_voxels + hull.boundary_voxels == 0 else OK


def _rows(task, fit, body, fit_body, poses, frame_ids, rigs, hulls, true_volume, render_ms, carve_ms,
          fitted, edges) -> pd.DataFrame:
    """The wide table of one task and fit: result columns, the part errors, the fitted parameters and, for a
    body with a shape, the dimensions fitted and the subject's.

    ``body`` is the subject's, ``fit_body`` the one fitted (a row's estimate where ``fitted`` holds ``shapes``).
    The error columns are the body's (:attr:`torchcap.bodies.base.Body.error_columns`): the posture error,
    then any others (the mesh dummy's vertex error, its measure in the paper's section 4.4) beside it.
    """
    from torchcap.sweep.store import FITTED_PREFIX, TRUE_PREFIX

    objective, shape = split_fit(fit)
    tables = []
    for b, (spec, voxel, name) in enumerate(task.groups):
        recovered = fitted["poses"][:, b]
        used = fit_body.with_shape(fitted["shapes"][b]) if "shapes" in fitted else fit_body
        # (a body fitted as itself is asked as before shapes existed: bodies of one size need not know of them)
        shaped = () if used is body else (used,)
        parts = body.part_errors(poses, recovered, *shaped).numpy()
        errors = body.errors(poses, recovered, *shaped)
        hs = hulls[(spec, voxel, name)]
        volume = [h.volume_m3 for h in hs]
        table = pd.DataFrame({
            "motion": task.motion, "subject": task.subject, "rig": spec, "n_cameras": len(rigs[(spec, name)][0]),
            "voxel_mm": voxel, "condition": name, "objective": objective, "shape": shape, "frame": frame_ids,
            "status": [frame_status(h) for h in hs],
            "volume_ratio": [v / float(tv) for v, tv in zip(volume, true_volume)],
            "posture_error_mm": errors["posture_error_mm"].numpy(), "objective_D": fitted["D"][:, b].numpy(),
            "iterations": fitted["iterations"][:, b].numpy(), "recoveries": fitted["recoveries"][:, b].numpy(),
            "hypotheses": fitted["hypotheses"][:, b].numpy(),
            "inner_voxels": [h.inner_voxels for h in hs], "boundary_voxels": [h.boundary_voxels for h in hs],
            "hull_volume_m3": volume, "true_volume_m3": true_volume.numpy(),
            "edge_cameras": edges[(spec, name)].numpy(),
            "render_ms": render_ms[(spec, name)], "carve_ms": carve_ms[(spec, voxel, name)],
            "fit_ms": fitted["fit_ms"],
        })
        for k, column in enumerate(c for c in body.error_columns if c != "posture_error_mm"):
            table.insert(table.columns.get_loc("posture_error_mm") + 1 + k, column, errors[column].numpy())
        for j, name in enumerate(body.segment_names):
            table[name] = parts[:, j]
        for k, name in enumerate(body.parameter_names()):
            table[name] = recovered[:, k].numpy()
        if body.shape_layout is not None:
            for k, name in enumerate(body.shape_layout.names):
                table[FITTED_PREFIX + name] = float(used.shape[k])
                table[TRUE_PREFIX + name] = float(body.shape[k])
        tables.append(table)
    return pd.concat(tables, ignore_index=True)


# --- running ------------------------------------------------------------------------------------


def run(config: SweepConfig | str | Path, out: str | Path | None = None, scheduler: str | None = None,
        workers: int | None = None, progress: bool = False, client=None, threads: int | None = None) -> pd.DataFrame:
    """Run a sweep; returns the wide results table (results, part errors and fitted parameters per row).

    Args:
        config: a :class:`SweepConfig` or the path of a TOML file.
        out: output folder (results are written, and a rerun resumes there); None keeps
            everything in memory.
        scheduler: address of a Dask scheduler (``tcp://host:8786``): tasks run on its workers.
        workers: start a local Dask cluster with this many worker processes.
        progress: show a progress bar (on stderr, when it is a terminal).
        client: a Dask ``Client`` already connected (the planner keeps one for its whole run), used instead of
            ``scheduler`` or ``workers`` and left open; ``threads``: torch threads per worker with it.
    """
    if not isinstance(config, SweepConfig):
        config = load_config(config)
    store = Store(out, config) if out is not None else None
    if store is not None:
        store.open()
    try:
        return _run(config, store, scheduler, workers, progress, client, threads)
    finally:
        if store is not None:
            store.close()


def _run(config: SweepConfig, store: Store | None, scheduler, workers, progress: bool, client=None,
         threads=None) -> pd.DataFrame:
    done = store.done() if store is not None else set()
    tasks = plan(config, done)
    total = sum(frame_count(config, t.motion) * len(t.objectives) for t in tasks)
    from torchcap.progress import bar as progress_bar

    bar = progress_bar(total, "sweep", progress, leave=True)  # shown on a terminal only
    finished: list[pd.DataFrame] = []

    def keep(task, objective, table):
        if store is not None:
            store.save(task, objective, table)
            export_rows(config, table, store.out / "exports")
        finished.append(table)

    try:
        if scheduler is None and workers is None and client is None:
            _run_serial(config, tasks, store, bar, keep)
        else:
            _run_dask(config, tasks, store, scheduler, workers, bar, keep, client, threads)
    finally:
        bar.close()
    if store is not None:
        return store.write_csvs()
    if not finished:
        return pd.DataFrame(columns=RESULT_COLUMNS)
    return _ordered(pd.concat(finished, ignore_index=True), config)


def rig_labels(rigs: list[str]) -> dict[str, str]:
    """A file-name label per rig: a preset's name; a calibration path's file name without its suffix, or, where two
    paths share one (``a/calibration.toml``, ``b/calibration.toml``), the path with ``/`` as ``_`` and no suffix."""
    stems = {r: Path(r).stem if _is_path(r) else r for r in rigs}
    twice = {v for v in stems.values() if list(stems.values()).count(v) > 1}
    return {r: (str(Path(r).with_suffix("")).replace("/", "_").replace("\\", "_").strip("_.") if stems[r] in twice
                else stems[r]) for r in rigs}


def export_rows(config: SweepConfig, table: pd.DataFrame, folder: Path) -> list[Path]:
    """Write each row's fitted motion of a finished table in the formats of ``[run] export`` (one file per motion,
    rig, voxel, condition and objective, at the motion's rate); the files written."""
    if not config.export:
        return []
    from torchcap.bodies import make
    from torchcap.io import parse_frames
    from torchcap.motions import DEFAULT_FPS, MotionSpec
    from torchcap.motions.export import write

    body = make(config.body)
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    every = (parse_frames(config.frames) or slice(None)).step or 1  # frames = "0:40:2" keeps every second frame
    keys = ["motion", "subject", "rig", "voxel_mm", "condition", "objective", "shape"]
    labels = rig_labels([str(r) for r in dict.fromkeys(table["rig"])])
    for (motion, subject, rig, voxel, condition, objective, shape), rows in table.groupby(keys, sort=False):
        source = config.motion(motion)
        fps = (source.fps if isinstance(source, MotionSpec) else DEFAULT_FPS) / every
        poses = torch.tensor(rows.sort_values("frame")[body.parameter_names()].to_numpy(), dtype=torch.float64)
        stem = "-".join([motion, *([] if subject == "nominal" else [str(subject)]), labels[str(rig)],
                         f"{float(voxel):g}mm", condition, fit_name(objective, shape)])
        for suffix in config.export:
            path = folder / f"{stem}.{suffix}"
            write(body, poses, fps, path)
            written.append(path)
    return written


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
        if store is not None:
            store.forget(unit)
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


#: A fit of several tasks in one batch costs about this fraction of their fits one at a time (see docs/performance.md).
JOINT_COST = 0.75


def _fit_cost(config: SweepConfig, unit: Unit) -> float:
    """A unit's fitting cost, estimated: frames times rows of its tasks times the objective's relative cost on
    the body (:meth:`torchcap.fitting.Objective.relative_cost`, measured: docs/performance.md)."""
    from torchcap.fitting import objective

    row_frames = sum(frame_count(config, t.motion) * len(t.groups) for t in unit.tasks)
    cost = row_frames * objective(split_fit(unit.objective)[0]).relative_cost(config.body)
    return cost * (JOINT_COST if len(unit.tasks) > 1 else 1.0)


#: Dask settings of :func:`local_cluster`: its upkeep (health tick, system monitor, work stealing) slowed, as it takes
#: CPU from the workers; :func:`_run_dask` places the units itself (see docs/performance.md).
QUIET_CLUSTER = {"distributed.admin.tick.interval": "1s", "distributed.admin.system-monitor.interval": "5s",
                 "distributed.scheduler.work-stealing": False}


def local_cluster(workers: int):
    """A Dask ``LocalCluster`` of ``workers`` single-threaded worker processes for sweeps.

    ``MALLOC_TRIM_THRESHOLD_`` is left unset in the workers (neither set by the nannies, as Dask does, nor inherited
    from this process): Dask's value makes glibc return PyTorch's large temporaries at every free, which slows the
    fits. The cluster's upkeep is slowed (:data:`QUIET_CLUSTER`). See docs/performance.md.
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


def connect(scheduler: str | None = None, workers: int | None = None):
    """A Dask ``Client`` of the scheduler at ``scheduler``, or of a new :func:`local_cluster` of ``workers``
    processes; returns ``(client, cluster or None, torch threads per worker)``."""
    try:
        from dask.distributed import Client
    except ImportError:
        raise TorchcapError("--scheduler and --workers need Dask: pip install 'torchcap[dask]'") from None
    cluster = None
    try:
        if scheduler is not None:
            client = Client(scheduler, timeout="20s")
        else:
            assert workers is not None
            cluster = local_cluster(workers)
            client = Client(cluster)
    except (OSError, TimeoutError) as err:
        raise TorchcapError(f"cannot reach the Dask scheduler {scheduler}: {err}") from None
    # a local cluster shares this machine's cores among its workers; remote workers get this process's count
    threads = torch.get_num_threads() if workers is None else max(1, torch.get_num_threads() // workers)
    return client, cluster, threads


def _run_dask(config, tasks, store, scheduler, workers, bar, keep, client=None, threads=None) -> None:
    """Run the tasks on a Dask cluster; results are written by this process as tasks finish."""
    own = client is None
    cluster = None
    if own:
        client, cluster, threads = connect(scheduler, workers)
    from dask.distributed import as_completed

    threads = threads or torch.get_num_threads()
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
        prepared: dict[Task, Future[Prepared]] = {}
        ready: set[Task] = set()
        running: dict[Future[Any], tuple[Task | Unit, str]] = {}
        finished = as_completed()

        def start(address) -> bool:
            """Start the next unit on a free worker thread; False if none can start yet."""
            pick = next_unit(to_prepare, units, ready)
            if pick is None:
                return False
            future: Future[Any]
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
                if store is not None:
                    store.forget(pick)
            idle = [a for a in idle + [address] if not start(a)]
    finally:
        if own:
            client.close()
        if cluster is not None:
            cluster.close()

