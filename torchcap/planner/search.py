"""Running a studio plan: CMA-ES (the ``cma`` library, ask/tell) over the :class:`~torchcap.planner.space.Space`,
each generation screened as one batch (:func:`~torchcap.planner.evaluate.screen`, spread over Dask workers), the
finalists confirmed by the full evaluation, the best rig validated against the presets on held-out motions.

The output folder (:class:`PlanFolder`):

    plan.toml           the config as given and its folder (clip paths are relative to it), the settings compared on
                        resume, the code fingerprint
    plan.csv            every candidate evaluated: generation, parameters, cameras, feasibility, scores
    search.pkl          the optimiser after the last finished generation (a rerun continues from it)
    finalists/          a sweep folder: the finalists' full evaluation (rigs/ holds their calibrations)
    finalists.csv       screen and full scores of the finalists
    best.toml           the best rig, a calibration file for sweep, carve and capture
    validate/           a sweep folder: best.toml, the presets with as many cameras and P1+top on `validate`
    screen-check/, screen-check.csv   (--check-screen N) random rigs, screened and fully evaluated
    report.md, *.png    the report (:mod:`torchcap.planner.report`)

Every generation is final when written: a killed plan, rerun with the same command, continues after the last
generation written and ends with the same best rig (the optimiser's random draws are seeded per generation).
"""

from __future__ import annotations

import json
import os
import pickle
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from torchcap.errors import TorchcapError
from torchcap.planner.config import PlanConfig
from torchcap.planner.evaluate import CHUNK, screen
from torchcap.planner.space import Space
from torchcap.sweep.store import Store, _atomic_write

#: The first step size of the search, in the unit cube's coordinates.
SIGMA0 = 0.25
#: Fitness (mm) of a candidate with an infeasible camera, plus :data:`PER_CAMERA_MM` per such camera.
INFEASIBLE_MM = 2000.0
PER_CAMERA_MM = 100.0


class PlanFolder(Store):
    """A plan's output folder: its lock (``plan.lock``), settings and optimiser state."""

    kind = "plan"
    lock_file = "plan.lock"

    def __init__(self, out: str | Path, config: PlanConfig):
        super().__init__(out, config)  # type: ignore[arg-type]
        self.plan = config
        self.state = self.out / "search.pkl"
        self.csv = self.out / "plan.csv"

    def _check_and_record(self) -> None:
        import tomli_w

        from torchcap.fingerprint import code_fingerprint

        stored = self.out / "plan.toml"
        now = json.loads(json.dumps(self.plan.settings()))
        if stored.is_file():
            import tomllib

            previous = tomllib.loads(stored.read_text())
            before = previous.get("settings", {})
            if before != now:
                keys = [k for k in set(before) | set(now) if before.get(k) != now.get(k)]
                raise TorchcapError(f"{self.out} holds a plan with different settings ({', '.join(sorted(keys))}); "
                                    "use another --out, or delete the folder to start again")
            if previous.get("code") != code_fingerprint() and self.state.is_file():
                raise TorchcapError(f"{self.out} holds generations computed by other torchcap code (code fingerprint "
                                    f"{previous.get('code')}, this code {code_fingerprint()}); use another --out, or "
                                    f"delete {self.state} and {self.csv} to search again")
        text = tomli_w.dumps({"config": self.plan.raw, "base": self.plan.base, "settings": now,
                              "code": code_fingerprint()})
        _atomic_write(stored, text)

    def load(self):
        """``(optimiser, generations done, candidate rows)`` of the last finished generation, or None."""
        if not self.state.is_file():
            return None
        with open(self.state, "rb") as f:
            es, done = pickle.load(f)
        rows = pd.read_csv(self.csv) if self.csv.is_file() else pd.DataFrame()
        if not rows.empty:
            rows = rows[rows["generation"] < done]
        have = 0 if rows.empty else rows["generation"].nunique()
        if have != done:
            raise TorchcapError(f"{self.csv} does not hold the {done} generations of {self.state}; delete both to "
                                "search again")
        return es, done, rows

    def save(self, es, done: int, rows: pd.DataFrame) -> None:  # type: ignore[override]
        """Record a finished generation: the candidates first, then the optimiser (the resume point)."""
        _atomic_write(self.csv, rows.to_csv(index=False))
        tmp = self.state.with_suffix(".tmp")
        with open(tmp, "wb") as f:
            pickle.dump((es, done), f)
        os.replace(tmp, self.state)


# --- where evaluations run ---------------------------------------------------------------------------


class Workers:
    """This process, or a Dask cluster (a local one of ``workers`` processes, or the one at ``scheduler``), kept
    for the whole plan."""

    def __init__(self, workers: int | None = None, scheduler: str | None = None):
        self.client = self.cluster = None
        self.threads = None
        if workers is not None or scheduler is not None:
            from torchcap.sweep.run import connect

            self.client, self.cluster, self.threads = connect(scheduler, workers)

    @property
    def count(self) -> int:
        """Worker threads evaluations can spread over (1 in this process)."""
        if self.client is None:
            return 1
        return sum(max(1, w.get("nthreads", 1)) for w in self.client.scheduler_info()["workers"].values())

    def map(self, fn, items: list, *args) -> list:
        """``[fn(item, *args) for item in items]``, on the workers when there are some (in order)."""
        if self.client is None:
            return [fn(item, *args) for item in items]
        futures = [self.client.submit(_in_worker, fn, item, args, self.threads, pure=False) for item in items]
        return self.client.gather(futures)

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def _in_worker(fn, item, args, threads):
    if threads:
        torch.set_num_threads(threads)
    return fn(item, *args)


def _screen_chunk(rigs, config: PlanConfig):
    return screen(config, rigs)


def screen_all(pool: Workers, config: PlanConfig, rigs: list) -> tuple[np.ndarray, np.ndarray]:
    """Screen errors and volume ratios ``(N,)`` of ``rigs``, :data:`CHUNK` candidates per task."""
    if not rigs:
        return np.zeros(0), np.zeros(0)
    parts = pool.map(_screen_chunk, [rigs[i:i + CHUNK] for i in range(0, len(rigs), CHUNK)], config)
    return (torch.cat([p.error_mm for p in parts]).numpy(), torch.cat([p.volume_ratio for p in parts]).numpy())


# --- the search -------------------------------------------------------------------------------------------


def _new_optimiser(config: PlanConfig, space: Space):
    import cma

    options = {"bounds": [0.0, 1.0], "popsize": config.population, "seed": config.seed + 1, "verbose": -9,
               "tolfun": 0, "tolx": 0, "tolflatfitness": 10 ** 9, "maxiter": 10 ** 9}
    return cma.CMAEvolutionStrategy(space.start(), SIGMA0, options)


def candidate_rows(space: Space, x: np.ndarray, generation: int, rigs: list, ok: torch.Tensor) -> pd.DataFrame:
    """The plan.csv columns of one generation's candidates ``x`` ``(N, D)`` (their ``rigs`` and feasible cameras
    ``ok`` ``(N, C)``), before their scores."""
    layout = space.decode(torch.as_tensor(x))
    table = pd.DataFrame({"generation": generation, "candidate": np.arange(len(x)),
                          "feasible": ok.all(1).numpy(), "infeasible_cameras": (~ok).sum(1).numpy()})
    for i in range(space.config.cameras):
        for k, axis in enumerate("xyz"):
            table[f"cam{i}_{axis}"] = layout.centres[:, i, k].numpy()
        for k, axis in enumerate("xyz"):
            table[f"cam{i}_aim_{axis}"] = layout.aims[:, i, k].numpy()
        table[f"cam{i}_focal_px"] = [float(r.K[i, 0, 0]) for r in rigs]
    for j, name in enumerate(space.names):
        table[f"x_{name}"] = x[:, j]
    return table


def search(config: PlanConfig, folder: PlanFolder | None, pool: Workers, progress: bool = False) -> pd.DataFrame:
    """Run (or continue) the CMA-ES search; returns plan.csv's rows."""
    from torchcap.progress import bar as progress_bar

    space = Space(config)
    state = folder.load() if folder is not None else None
    es, done, rows = state if state is not None else (_new_optimiser(config, space), 0, pd.DataFrame())
    bar = progress_bar(config.generations, "plan", progress, leave=True)
    bar.update(min(done, config.generations))
    try:
        for generation in range(done, config.generations):
            np.random.seed([config.seed, generation])  # cma draws from numpy's global generator, some draws ahead
            x = np.clip(np.asarray(es.ask()), 0.0, 1.0)
            rigs, ok = space.rigs(torch.as_tensor(x))
            table = candidate_rows(space, x, generation, rigs, ok)
            feasible = ok.all(1).numpy()
            errors, volumes = np.full(len(x), np.nan), np.full(len(x), np.nan)
            idx = np.flatnonzero(feasible)
            errors[idx], volumes[idx] = screen_all(pool, config, [rigs[i] for i in idx])
            fitness = np.where(feasible, errors, INFEASIBLE_MM + PER_CAMERA_MM * table["infeasible_cameras"])
            es.tell(list(x), fitness.tolist())
            es = pickle.loads(pickle.dumps(es))  # the state a resumed run starts from (pickling drops some of cma's)
            table.insert(4, "fitness", fitness)
            table.insert(5, "screen_error_mm", errors)
            table.insert(6, "volume_ratio", volumes)
            rows = pd.concat([rows, table], ignore_index=True) if len(rows) else table
            if folder is not None:
                folder.save(es, generation + 1, rows)
            best, median = rows["fitness"].min(), float(np.median(fitness))
            bar.set_postfix_str(f"generation {generation + 1}: best {best:.2f} mm, median {median:.2f} mm",
                                refresh=False)
            bar.update(1)
    finally:
        bar.close()
    return rows


def x_of(rows: pd.DataFrame, space: Space) -> np.ndarray:
    """The ``(N, D)`` parameters of plan.csv rows."""
    return rows[[f"x_{n}" for n in space.names]].to_numpy(dtype=float, copy=True)


def finalists(rows: pd.DataFrame, count: int, space: Space) -> pd.DataFrame:
    """The ``count`` best-screened feasible candidates with distinct parameters."""
    ok = rows[rows["feasible"].astype(bool)].sort_values(["fitness", "generation", "candidate"], kind="stable")
    keys = ok[[f"x_{n}" for n in space.names]].round(12).astype(str).agg(",".join, axis=1)
    return ok[~keys.duplicated()].head(count)


def rig_name(row) -> str:
    return f"g{int(row['generation']):03d}-c{int(row['candidate']):02d}"
