"""The full evaluation of chosen rigs: a sweep (:mod:`torchcap.sweep`) of their calibration files over whole motions
with honest tracking, as ``capture`` tracks; the finalists' over the search motions, the best rig's and the presets'
over the held-out ``validate`` motions."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from torchcap.cameras import Rig
from torchcap.planner.config import PlanConfig


def sweep_config(config: PlanConfig, rigs: list[str], motions: tuple[str, ...], objectives: tuple[str, ...],
                 base: Path, title: str, frames: str | None = None, workers: int = 1):
    """The sweep of ``rigs`` (preset names or calibration paths relative to ``base``) under the plan's body, voxel
    size, active area (as carving bounds), image size and condition; its rows split into at least ``workers``
    batches per motion, so that every worker has one."""
    from torchcap.motions import MotionSpec
    from torchcap.sweep import parse_config
    from torchcap.sweep.config import motion_table

    sources = [config.motion(m) for m in motions]
    listed = [motion_table(s) if isinstance(s, MotionSpec) else s for s in sources]
    raw: dict = {"title": title, "body": config.body, "motions": listed, "rigs": list(rigs),
                 "voxel_mm": [config.voxel_mm], "bounds": list(config.active), "image_size": list(config.image_size),
                 "fit": {"objective": list(objectives)}}
    if frames is not None:
        raw["frames"] = frames
    if workers > 1:
        raw["run"] = {"rows_per_task": -(-len(rigs) // workers)}
    if config.condition != "ideal":
        raw["conditions"] = [config.condition]
        raw["condition"] = {config.condition: config.condition_set.to_dict()}
    return parse_config(raw, base=base, where=f"the plan's sweep {title!r}")


def write_rigs(rigs: dict[str, Rig], folder: Path) -> list[str]:
    """Each rig as ``folder/NAME.toml``; returns the paths relative to ``folder``'s parent."""
    from torchcap.cameras.calibration import write_calibration

    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for name, rig in rigs.items():
        path = folder / f"{name}.toml"
        if not path.is_file():  # written once: a resumed plan evaluates the very file it wrote
            write_calibration(rig, path)
        out.append(f"{folder.name}/{name}.toml")
    return out


def run_sweep(config, out: Path, pool, progress: bool) -> pd.DataFrame:
    """Run a sweep into ``out`` (resumable there) on the plan's workers."""
    from torchcap.sweep import Store, run

    store = Store(out, config)
    store.open()
    try:
        return run(config, out, client=pool.client, threads=pool.threads, progress=progress)
    finally:
        store.close()


def full_scores(table: pd.DataFrame, error: str = "posture_error_mm") -> pd.DataFrame:
    """Per rig of a sweep's results: the mean error of each motion, their mean (``full_error_mm``, every motion
    weighted alike), the worst frame and the mean volume ratio."""
    per_motion = table.pivot_table(index="rig", columns="motion", values=error, aggfunc="mean")
    out = pd.DataFrame({"full_error_mm": per_motion.mean(axis=1)})
    for m in per_motion.columns:
        out[f"{m}_mm"] = per_motion[m]
    out["max_mm"] = table.groupby("rig")[error].max()
    out["volume_ratio"] = table.groupby("rig")["volume_ratio"].mean()
    return out


def presets_with(cameras: int) -> list[str]:
    """The preset rigs (single presets and each with ``top``) of exactly ``cameras`` cameras."""
    import torch

    from torchcap.cameras.presets import PRESETS, preset_rigs

    specs = [p for p in PRESETS] + [f"{p}+top" for p in PRESETS if p != "top"]
    still = torch.zeros(1, 32, dtype=torch.float64)
    return [s for s in specs if len(preset_rigs(s, still)[0]) == cameras]
