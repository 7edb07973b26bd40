"""Sequences from what torchcap writes: a sweep folder's rows, and a ``render`` folder with a ``capture`` result.

A sweep stores postures and figures, not images: the true postures, silhouettes and hulls of the frames shown
are made again exactly as the sweep made them (same motion, rig, image size and carving bounds), the fitted
postures and the per-frame figures are the stored ones.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import torch

from torchcap.errors import TorchcapError
from torchcap.view.scene import Sequence, build_sequence

ROW_KEYS = ("motion", "rig", "voxel_mm", "objective", "condition")


def _carve(masks: torch.Tensor, rigs: list, bounds, voxel_mm: float, missing: torch.Tensor | None = None) -> list:
    """Hulls of ``(T, C, H, W)`` masks seen by per-frame rigs, cameras ``missing`` ``(T, C)`` left out (16 frames
    per call bounds memory)."""
    from torchcap.cameras import RigBatch
    from torchcap.carving.carve import carve
    from torchcap.carving.grid import VoxelGrid

    grid = VoxelGrid.from_bounds(bounds, voxel_mm / 1000.0)
    gone = torch.zeros(masks.shape[:2], dtype=torch.bool) if missing is None else missing
    hulls = []
    for i in range(0, masks.shape[0], 16):
        hulls += carve(masks[i:i + 16], RigBatch.stack(rigs[i:i + 16], gone[i:i + 16]), [grid])
    return hulls


# --- sweep folders ---------------------------------------------------------------------------------


def sweep_rows(wide: pd.DataFrame) -> list[tuple]:
    """The (motion, rig, voxel_mm, objective, condition) rows of a sweep's table, in its order."""
    return list(dict.fromkeys(zip(*(wide[k] for k in ROW_KEYS))))


def _row_label(row: tuple) -> str:
    motion, rig, voxel, objective, condition = row
    return f"{motion},{rig},{float(voxel):g},{objective},{condition}"


def pick_row(rows: list[tuple], spec: str | None) -> tuple:
    """The row named by ``--row``: its position in the listing, or leading fields
    ``motion[,rig[,voxel[,objective[,condition]]]]`` (the first row that matches); None: the first row."""
    if spec is None:
        return rows[0]
    listing = "; ".join(f"{i}: {_row_label(r)}" for i, r in enumerate(rows))
    if spec.strip().isdigit():
        k = int(spec)
        if k >= len(rows):
            raise TorchcapError(f"--row {spec}: the sweep has {len(rows)} row(s): {listing}")
        return rows[k]
    fields = [f.strip() for f in spec.split(",")]
    for row in rows if len(fields) <= len(ROW_KEYS) else []:
        if all(f == (f"{float(v):g}" if k == 2 else str(v)) for k, (f, v) in enumerate(zip(fields, row))):
            return row
    raise TorchcapError(f"--row {spec!r} matches no row of the sweep (rows: {listing})")


def _row_table(wide: pd.DataFrame, row: tuple) -> pd.DataFrame:
    pick = pd.Series(True, index=wide.index)
    for key, value in zip(ROW_KEYS, row):
        pick &= wide[key] == value
    return wide[pick].sort_values("frame").set_index("frame")


def _chosen(stored: list[int], frames: str | list[int] | None) -> list[int]:
    from torchcap.io import select_frames

    if isinstance(frames, list):
        return [f for f in frames if f in set(stored)]
    return select_frames(stored, frames)


def _render_needed(body, config, need: dict) -> dict:
    """``(motion, rig, condition) -> frame -> (pose (P,), rig as given, masks (C, H, W), missing (C,))`` for the
    frames ``need`` names, made as the sweep made them (:func:`torchcap.sweep.run.prepare_task`): each frame's
    condition draws depend on its number only. In ideal conditions a rig whose cameras all belong to a larger one
    (P1 inside P1+top) takes its silhouettes from it, as the sweep did."""
    from torchcap import conditions
    from torchcap.sweep.config import _frame_ids
    from torchcap.sweep.run import _camera_subset, _rigs_for

    full, ids = {}, {}
    for motion, spec, _ in need:
        all_poses = config.truth(body, motion, spec)
        ids[motion] = _frame_ids(config.frames, all_poses.shape[0])
        full[(motion, spec)] = _rigs_for(config, spec, all_poses[ids[motion]], ids[motion])  # moving rigs: the path
    frames = {key: set(f) for key, f in need.items()}
    parent: dict[tuple, tuple[tuple, list[int]]] = {}
    rendered: list[tuple] = []
    for key in sorted(need, key=lambda k: -len(full[k[:2]][0])):
        for other in rendered if key[2] == "ideal" else []:
            cams = (_camera_subset(full[key[:2]], full[other[:2]])
                    if other[0] == key[0] and other[2] == "ideal" else None)
            if cams is not None:
                parent[key] = (other, cams)
                frames[other] |= frames[key]
                break
        else:
            rendered.append(key)
    seen: dict[tuple, dict] = {}
    for key in rendered:
        motion, spec, name = key
        order = sorted(frames[key])
        rigs = [full[(motion, spec)][ids[motion].index(f)] for f in order]
        poses = config.truth(body, motion, spec)
        condition = config.condition(name)
        masks = conditions.render(body, poses, order, rigs, condition, spec)
        out = conditions.apply(masks, rigs, condition, spec, motion, order)
        seen[key] = {f: (poses[f], r, m, g) for f, r, m, g in zip(order, out.rigs, out.masks, out.missing)}
    for key, (other, cams) in parent.items():
        w, h = (int(v) for v in full[key[:2]][0].sizes.max(0).values)
        seen[key] = {f: (seen[other][f][0], full[key[:2]][ids[key[0]].index(f)], seen[other][f][2][cams, :h, :w],
                         seen[other][f][3][cams]) for f in need[key]}
    return seen


def sweep_sequences(config, wide: pd.DataFrame, requests: list[tuple]) -> list[Sequence]:
    """Sequences of sweep rows: ``requests`` holds ``(row, frames, title)``, ``frames`` a ``--frames`` range
    ``a:b[:step]`` or a list of frame numbers (None: all), ``title`` None for the row's name. Each (motion, rig,
    condition) is rendered once for the frames of all its rows, each (motion, rig, voxel, condition) carved once."""
    from torchcap.bodies import make, parameter_names

    body = make(config.body)
    tables = [_row_table(wide, row) for row, _, _ in requests]
    chosen = [_chosen(t.index.astype(int).tolist(), frames) for t, (_, frames, _) in zip(tables, requests)]
    need: dict[tuple, set] = {}
    for (row, _, _), frames in zip(requests, chosen):
        need.setdefault((row[0], row[1], row[4]), set()).update(frames)
    seen = _render_needed(body, config, need)
    hulls: dict[tuple, dict] = {}  # (motion, rig, condition, voxel) -> frame -> hull
    for (row, _, _), frames in zip(requests, chosen):
        hulls.setdefault((row[0], row[1], row[4], row[2]), {}).update({f: None for f in frames})
    for (motion, spec, name, voxel), by_frame in hulls.items():
        order = sorted(by_frame)
        at = seen[(motion, spec, name)]
        carved = _carve(torch.stack([at[f][2] for f in order]), [at[f][1] for f in order],
                        config.bounds_for(motion, spec),
                        float(voxel), torch.stack([at[f][3] for f in order]))
        by_frame.update(zip(order, carved))
    sequences = []
    for (row, _, title), table, frames in zip(requests, tables, chosen):
        at = seen[(row[0], row[1], row[4])]
        picked = table.loc[frames]
        fitted = torch.tensor(picked[parameter_names(config.body)].to_numpy(), dtype=torch.float64)
        figures = {error_label(body): picked[body.error_column].tolist(),
                   "volume ratio": picked["volume_ratio"].tolist()}
        name = title or (f"{row[0]}, {row[1]}, {float(row[2]):g} mm, {row[3]}"
                         + ("" if row[4] == "ideal" else f", {row[4]}"))
        sequences.append(build_sequence(name, body, frames, torch.stack([at[f][0] for f in frames]), fitted,
                                        [at[f][1] for f in frames], [hulls[(row[0], row[1], row[4], row[2])][f]
                                                                     for f in frames], _active(), figures))
    return sequences


def sweep_sequence(config, wide: pd.DataFrame, row: tuple, frames: str | list[int] | None = None) -> Sequence:
    """Frames of one sweep row as a :class:`Sequence` (:func:`sweep_sequences`)."""
    return sweep_sequences(config, wide, [(row, frames, None)])[0]


def error_label(body) -> str:
    """The readout's name of the body's error measure (``vertex_error_mm`` -> ``vertex error mm``)."""
    return body.error_column.removesuffix("_mm").replace("_", " ") + " mm"


def _active() -> tuple[float, ...]:
    from torchcap.cameras.presets import STUDIO_BOUNDS

    return STUDIO_BOUNDS


def stored_config(raw: dict, out: str | Path):
    """The :class:`~torchcap.sweep.config.SweepConfig` of a sweep folder's stored config (``sweep.toml``); a clip
    that is no longer there is let through (:func:`clips_as_run` says which)."""
    from torchcap.sweep.config import parse_config

    raw = dict(raw)
    base = raw.pop("base", ".")
    return parse_config(raw, base=base, where=f"{out}/sweep.toml", missing_clips=True)


def clips_as_run(config, out: str | Path) -> dict[str, bool]:
    """Per clip of a stored sweep: whether its file is here as the sweep read it (the digest it recorded)."""
    import tomllib

    stored = tomllib.loads((Path(out) / "sweep.toml").read_text()).get("settings", {}).get("motion_files", {})
    return {name: bool(spec.digest) and stored.get(name, {}).get("digest") == spec.digest
            for name, spec in config.motion_files}


def load_sweep(out: str | Path):
    """A sweep folder's config (:class:`~torchcap.sweep.config.SweepConfig`) and wide table."""
    from torchcap.report import load

    raw, wide = load(out)
    return stored_config(raw, out), wide


# --- render folders --------------------------------------------------------------------------------


def _body_of(path: Path) -> str:
    """The body whose parameters a poses CSV holds."""
    from torchcap import bodies

    for name in bodies.names():
        try:
            from torchcap.io import read_poses

            read_poses(path, name)
            return name
        except TorchcapError:
            continue
    raise TorchcapError(f"{path} holds the posture parameters of no body ({', '.join(bodies.names())})")


def render_sequence(folder: str | Path, fitted: str | Path | None, frames: str | None, voxel_mm: float,
                    bounds) -> Sequence:
    """A ``render`` folder (calibration, masks, true ``poses.csv``) as a :class:`Sequence`, hulls carved from its
    masks at ``voxel_mm``, with a ``capture`` result ``fitted`` beside the truth (its frames only)."""
    from torchcap.bodies import make
    from torchcap.io import mask_frames, read_masks, read_poses, read_rigs, select_frames

    folder = Path(folder)
    truth_path = folder / "poses.csv"
    calib = folder / "calibration" if (folder / "calibration").is_dir() else folder / "calibration.toml"
    if not truth_path.is_file() or not (folder / "masks").is_dir():
        raise TorchcapError(f"{folder} is neither a sweep folder (sweep.toml) nor a render folder "
                            "(poses.csv, calibration.toml and masks/)")
    body_name = _body_of(truth_path)
    body = make(body_name)
    true_frames, true_poses = read_poses(truth_path, body_name)
    rigs0 = read_rigs(calib, true_frames[:1])
    present = set(mask_frames(folder / "masks", rigs0[0]))
    chosen = [f for f in true_frames if f in present]
    fitted_poses = None
    if fitted is not None:
        fit_frames, fit = read_poses(fitted, body_name)
        by_frame = dict(zip(fit_frames, fit))
        chosen = [f for f in chosen if f in by_frame]
        if not chosen:
            raise TorchcapError(f"{fitted} shares no frame with {truth_path}")
    chosen = select_frames(chosen, frames)
    index = {f: i for i, f in enumerate(true_frames)}
    poses = true_poses[[index[f] for f in chosen]]
    if fitted is not None:
        fitted_poses = torch.stack([by_frame[f] for f in chosen])
    rigs = read_rigs(calib, chosen)
    masks, _ = read_masks(folder / "masks", rigs[0], chosen)
    hulls = _carve(masks, rigs, bounds, voxel_mm)
    volume = body.true_volume(poses)
    figures = {"volume ratio": [h.volume_m3 / float(v) for h, v in zip(hulls, volume)]}
    if fitted_poses is not None:
        figures = {error_label(body): body.errors(poses, fitted_poses)[body.error_column].tolist(), **figures}
    title = f"{folder.name}: {body_name} body, {voxel_mm:g} mm" + (f", fitted {Path(fitted).name}" if fitted else "")
    return build_sequence(title, body, chosen, poses, fitted_poses, rigs, hulls, _active(), figures)
