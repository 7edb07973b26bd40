"""The studio planner (``torchcap plan``): where to put a camera budget in a room, and what precision it buys.

* :mod:`~torchcap.planner.config`: the plan's settings (:class:`PlanConfig`, :func:`load_plan`);
* :mod:`~torchcap.planner.space`: a candidate rig as numbers in the unit cube, and back (:class:`Space`);
* :mod:`~torchcap.planner.evaluate`: the cheap screen that ranks a generation (:func:`screen`);
* :mod:`~torchcap.planner.search`: CMA-ES over the space, resumable per generation (:func:`search`);
* :mod:`~torchcap.planner.confirm`: the full evaluation of chosen rigs, as sweeps;
* :mod:`~torchcap.planner.report`: ``report.md`` and its figures.

:func:`run_plan` runs them in order: search, finalists confirmed with honest tracking, ``best.toml``, the validation
against the presets on held-out motions, the report.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from torchcap.planner.config import PlanConfig, load_plan, parse_plan
from torchcap.planner.space import MAX_FOV_DEG, MIN_DEPTH_M, Space

__all__ = ["PlanConfig", "load_plan", "parse_plan", "Space", "run_plan", "check_screen"]


def run_plan(config: PlanConfig, out: str | Path, workers: int | None = None, scheduler: str | None = None,
             progress: bool = False, check: int = 0, validate: bool = True) -> dict:
    """Run a plan into ``out`` (resumable); returns what the report states: the best rig's name, its scores,
    the times taken. ``check`` > 0 also screens and fully evaluates that many random rigs
    (:func:`check_screen`)."""
    from torchcap.planner.search import PlanFolder, Workers, search

    out = Path(out)
    folder = PlanFolder(out, config)
    folder.open()
    pool = None
    times: dict[str, float] = {}
    try:
        pool = Workers(workers, scheduler)
        t0 = time.perf_counter()
        rows = search(config, folder, pool, progress)
        times["search_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        finals = confirm_finalists(config, out, rows, pool, progress)
        times["finalists_s"] = time.perf_counter() - t0
        if validate and config.validate:
            t0 = time.perf_counter()
            validate_best(config, out, pool, progress)
            times["validate_s"] = time.perf_counter() - t0
        if check:
            t0 = time.perf_counter()
            check_screen(config, out, check, pool, progress)
            times["check_s"] = time.perf_counter() - t0
    finally:
        if pool is not None:
            pool.close()
        folder.close()
    _record_times(out, times)
    return {"best": finals.index[0], "finalists": finals, "times": times}


def confirm_finalists(config: PlanConfig, out: Path, rows: pd.DataFrame, pool, progress: bool) -> pd.DataFrame:
    """The finalists' full evaluation over the search motions; writes ``finalists.csv`` and ``best.toml`` (the
    lowest full error) and returns the finalists' scores, best first."""
    from torchcap.cameras.calibration import write_calibration
    from torchcap.planner.confirm import full_scores, run_sweep, sweep_config, write_rigs
    from torchcap.planner.search import finalists, rig_name, x_of

    space = Space(config)
    chosen = finalists(rows, config.finalists, space)
    if chosen.empty:
        from torchcap.errors import TorchcapError

        raise TorchcapError(f"none of the {len(rows)} candidates could keep the active area in view with all "
                            f"{config.cameras} cameras: the room, mount and height leave no feasible place (a "
                            f"camera needs every corner of the active area {MIN_DEPTH_M} m in front of it and a "
                            f"field of view of at most {MAX_FOV_DEG:g} degrees)")
    rigs, _ = space.rigs(torch.as_tensor(x_of(chosen, space)))
    names = [rig_name(r) for _, r in chosen.iterrows()]
    paths = write_rigs(dict(zip(names, rigs)), out / "finalists" / "rigs")
    sweep = sweep_config(config, paths, config.motions, (config.objective,), out / "finalists",
                         f"{config.title or 'plan'}: finalists", config.frames, pool.count)
    table = run_sweep(sweep, out / "finalists", pool, progress)
    scores = full_scores(table).rename(index=dict(zip(paths, names)))
    scores.insert(0, "screen_error_mm", chosen["fitness"].to_numpy()[[names.index(n) for n in scores.index]])
    scores = scores.sort_values(["full_error_mm"], kind="stable")
    scores.index.name = "rig"
    scores.to_csv(out / "finalists.csv")
    write_calibration(rigs[names.index(scores.index[0])], out / "best.toml")
    return scores


def validate_best(config: PlanConfig, out: Path, pool, progress: bool) -> pd.DataFrame:
    """The best rig, every preset of as many cameras and P1+top on the ``validate`` motions with the
    ``validate_objectives`` (a sweep in ``out/validate``)."""
    from torchcap.planner.confirm import presets_with, run_sweep, sweep_config
    from torchcap.report import write_report

    rigs = list(dict.fromkeys(["best.toml"] + presets_with(config.cameras) + ["P1+top"]))
    sweep = sweep_config(config, rigs, config.validate, config.validate_objectives, out,
                         f"{config.title or 'plan'}: validation", config.frames, pool.count)
    table = run_sweep(sweep, out / "validate", pool, progress)
    write_report(out / "validate", views=False)  # the sweep's own report (its tables per part, its figures)
    return table


def random_feasible(config: PlanConfig, count: int, seed: int) -> np.ndarray:
    """``count`` candidates ``(count, D)`` drawn uniformly from the unit cube, the infeasible ones drawn again."""
    space = Space(config)
    gen = np.random.default_rng(seed)
    found: list[np.ndarray] = []
    for _ in range(1000):
        x = gen.random((4 * count, space.dims))
        _, ok = space.rigs(torch.as_tensor(x))
        found += list(x[ok.all(1).numpy()])
        if len(found) >= count:
            return np.stack(found[:count])
    raise RuntimeError("fewer feasible random rigs than asked for")


def check_screen(config: PlanConfig, out: Path, count: int, pool, progress: bool) -> pd.DataFrame:
    """How well the screen ranks rigs: ``count`` random feasible rigs screened and fully evaluated
    (``screen-check/``, ``screen-check.csv``); the rank correlations are in the report."""
    from torchcap.planner.confirm import full_scores, run_sweep, sweep_config, write_rigs
    from torchcap.planner.search import screen_all

    space = Space(config)
    x = random_feasible(config, count, seed=10_000 + config.seed)
    rigs, _ = space.rigs(torch.as_tensor(x))
    errors, volumes = screen_all(pool, config, rigs)
    names = [f"random-{i:02d}" for i in range(count)]
    paths = write_rigs(dict(zip(names, rigs)), out / "screen-check" / "rigs")
    sweep = sweep_config(config, paths, config.motions, (config.objective,), out / "screen-check",
                         f"{config.title or 'plan'}: screen check", config.frames, pool.count)
    full = full_scores(run_sweep(sweep, out / "screen-check", pool, progress)).rename(index=dict(zip(paths, names)))
    table = pd.DataFrame({"rig": names, "screen_error_mm": errors, "screen_volume_ratio": volumes})
    table = table.join(full, on="rig")
    table.to_csv(out / "screen-check.csv", index=False)
    return table


def _record_times(out: Path, times: dict) -> None:
    """Add this run's times to ``times.csv`` (a resumed plan has several)."""
    path = out / "times.csv"
    row = pd.DataFrame([{"finished": pd.Timestamp.now().isoformat(timespec="seconds"), **times}])
    table = pd.concat([pd.read_csv(path), row], ignore_index=True) if path.is_file() else row
    table.to_csv(path, index=False)
