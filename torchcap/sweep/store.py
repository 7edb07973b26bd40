"""A sweep's output folder (:class:`Store`): its finished rows, the CSVs derived from them, checkpoints, the config.

Layout of ``DIR``::

    sweep.toml          the config, the settings compared on resume, the code fingerprint
    sweep.lock          while a sweep runs: its process id, host and start time (:meth:`Store.open`)
    groups/*.csv        one file per finished (task, objective), written atomically
    checkpoints/*.pt    per-frame state of a unit in progress
    results.csv         result_columns(body), rebuilt from groups/
    parts.csv           per-segment errors (mm)
    poses.csv           fitted parameters
    shapes.csv          with [fit] shape = "estimate": each estimate's dimensions against the subject's
"""

from __future__ import annotations

import json
import os
import socket
import tomllib
import warnings
from datetime import datetime
from pathlib import Path

import pandas as pd

from torchcap.bodies import parameter_names, segment_names
from torchcap.errors import TorchcapError
from torchcap.fingerprint import code_fingerprint
from torchcap.sweep.config import SweepConfig
from torchcap.sweep.plan import Task, frame_count

#: Columns of results.csv every body has, in order (``objective`` names the fitting objective).
RESULT_COLUMNS = ["motion", "subject", "rig", "n_cameras", "voxel_mm", "condition", "objective", "shape", "frame",
                  "status",
                  "volume_ratio",
                  "posture_error_mm",
                  "objective_D", "iterations", "recoveries", "hypotheses", "inner_voxels", "boundary_voxels",
                  "hull_volume_m3", "true_volume_m3", "edge_cameras", "render_ms", "carve_ms", "fit_ms"]


def result_columns(body: str) -> list[str]:
    """The columns of results.csv for the body named ``body``: :data:`RESULT_COLUMNS`, then the body's further
    error measures (:attr:`torchcap.bodies.base.Body.error_columns`; the mesh dummy's ``vertex_error_mm``)."""
    from torchcap import bodies

    return RESULT_COLUMNS + [c for c in bodies.make(body).error_columns if c not in RESULT_COLUMNS]


class Store:
    """A sweep's output folder: per-task group files, the derived CSVs and checkpoints."""

    kind = "sweep"  # what holds the folder, in the lock's messages
    lock_file = "sweep.lock"

    def __init__(self, out: str | Path, config: SweepConfig):
        self.out = Path(out)
        self.groups = self.out / "groups"
        self.checkpoints = self.out / "checkpoints"
        self.lock = self.out / self.lock_file
        self.config = config
        self._holds_lock = False

    def open(self) -> None:
        """Create the folder, or check that the sweep already in it has the same settings; take its lock.

        The lock (``sweep.lock``: process id, host, start time) keeps a second sweep from writing into the folder
        while one runs; this process may open the folder again (the command and :func:`~torchcap.sweep.run` both
        do). A lock left by a process that is gone (same host, process id not alive) is taken over with a
        warning. :meth:`close` releases it; reading the folder (``torchcap report``) needs no lock.
        """
        if self.out.exists() and not self.out.is_dir():
            raise TorchcapError(f"--out {self.out} exists and is not a folder")
        self.out.mkdir(parents=True, exist_ok=True)
        self._take_lock()
        try:
            self._check_and_record()
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        """Release the lock if this store took it (a no-op otherwise, and when called twice)."""
        if self._holds_lock:
            if (_read_lock(self.lock) or {}).get("pid") == os.getpid():
                self.lock.unlink(missing_ok=True)
            self._holds_lock = False

    def _take_lock(self) -> None:
        host = socket.gethostname()
        mine = {"pid": os.getpid(), "host": host, "started": datetime.now().astimezone().isoformat(timespec="seconds")}
        tmp = self.out / f"{self.lock_file}.{os.getpid()}.tmp"
        tmp.write_text(json.dumps(mine) + "\n")
        try:
            for _ in range(3):
                try:
                    os.link(tmp, self.lock)  # atomic: fails if a lock exists, and the lock is never seen half-written
                    self._holds_lock = True
                    return
                except FileExistsError:
                    pass
                holder = _read_lock(self.lock)
                if holder is None:
                    warnings.warn(f"{self.lock} is unreadable; taking it over", stacklevel=3)
                elif holder.get("host") != host:
                    raise TorchcapError(
                        f"{self.out} is in use by a {self.kind} on host {holder.get('host')} "
                        f"(process {holder.get('pid')}, started {holder.get('started')}); wait for it to finish or "
                        f"use another --out (if that {self.kind} is gone, delete {self.lock})")
                elif holder.get("pid") == os.getpid():
                    return  # this process opened the folder already; whoever took the lock releases it
                elif _alive(holder.get("pid")):
                    raise TorchcapError(
                        f"{self.out} is in use by a running {self.kind} (process {holder.get('pid')} on {host}, "
                        f"started {holder.get('started')}); wait for it to finish or use another --out (if that "
                        f"process is no {self.kind}, delete {self.lock})")
                else:
                    warnings.warn(f"{self.lock} was left by process {holder.get('pid')}, started "
                                  f"{holder.get('started')}, which is no longer running; taking it over", stacklevel=3)
                self.lock.unlink(missing_ok=True)
            raise TorchcapError(f"could not take the lock {self.lock}: other {self.kind}s keep starting into "
                                f"{self.out}")
        finally:
            tmp.unlink(missing_ok=True)

    def _check_and_record(self) -> None:
        import tomli_w

        stored = self.out / "sweep.toml"
        if stored.is_file():
            previous = tomllib.loads(stored.read_text())
            before = previous.get("settings", {})
            now = json.loads(json.dumps(_drop_none(self.config.settings())))
            clips_before, clips_now = before.pop("motion_files", {}), now.pop("motion_files", {})
            changed = [f"motion_files.{m}" for m in sorted(set(clips_before) & set(clips_now))
                       if clips_before[m] != clips_now[m]]  # a clip may be added; one already run may not change
            # a motion may be added where it likes; one already run may not move (a side that records no
            # placement had every motion where it was made)
            placed_before, placed_now = before.pop("placement", {}), now.pop("placement", {})
            changed += [f"placement.{m}" for m in sorted(set(placed_before) | set(placed_now))
                        if (m in placed_before or not placed_before) and (m in placed_now or not placed_now)
                        and placed_before.get(m, "origin") != placed_now.get(m, "origin")]
            if before != now or changed:
                keys = sorted(k for k in set(before) | set(now) if before.get(k) != now.get(k)) + changed
                raise TorchcapError(f"{self.out} holds a sweep with different settings ({', '.join(keys)}); "
                                    "use another --out, or delete the folder to start again")
            code = previous.get("code")
            if code != code_fingerprint() and self._computed():
                raise TorchcapError(
                    f"{self.out} holds rows computed by other torchcap code "
                    f"(code fingerprint {code or 'not recorded'}, "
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
        kinds = {"rig": str, "condition": str, "subject": str, "shape": str}
        table = pd.concat([with_condition(pd.read_csv(f, dtype=kinds)) for f in files], ignore_index=True)
        return _ordered(table, self.config)

    def done(self) -> set:
        table = self.wide()
        if table.empty:
            return set()
        from torchcap.sweep.config import fit_name

        units = set()
        for (m, who, r, v, c, o, s), g in table.groupby(["motion", "subject", "rig", "voxel_mm", "condition",
                                                         "objective", "shape"]):
            if len(g) == frame_count(self.config, m):
                units.add((m, who, r, float(v), c, fit_name(o, s)))
        return units

    def save(self, task: Task, objective: str, table: pd.DataFrame) -> None:
        """Write one finished (task, objective) atomically, rebuild the CSVs, drop its checkpoint."""
        key = task.key(objective, self.config)
        _atomic_write(self.groups / f"{key}.csv", table.to_csv(index=False))
        self.write_csvs()
        (self.checkpoints / f"{key}.pt").unlink(missing_ok=True)

    def forget(self, unit) -> None:
        """Drop a finished unit's checkpoint (a unit of several tasks keeps one of its own, :meth:`Unit.key`)."""
        (self.checkpoints / f"{unit.key(self.config)}.pt").unlink(missing_ok=True)

    def write_csvs(self) -> pd.DataFrame:
        """``results.csv``, ``parts.csv`` and ``poses.csv`` from the group files; returns the wide table."""
        table = self.wide()
        keys = ["motion", "subject", "rig", "n_cameras", "voxel_mm", "condition", "objective", "shape", "frame"]
        # results keep 10 significant digits; part errors (mm) and parameters (m, rad) 7, i.e. below a micrometre
        body = self.config.body
        results = result_columns(body)
        for name, columns, digits in (("results.csv", results, 10), ("parts.csv", keys + list(segment_names(body)), 7),
                                      ("poses.csv", keys + parameter_names(body), 7)):
            present = [c for c in columns if c in table.columns]
            _atomic_write(self.out / name, table[present].to_csv(index=False, float_format=f"%.{digits}g"))
        shapes = shape_table(table)
        if not shapes.empty:
            _atomic_write(self.out / "shapes.csv", shapes.to_csv(index=False, float_format="%.7g"))
        return table


#: The lock file of a sweep folder (:meth:`Store.open`).
LOCK_FILE = "sweep.lock"


def _read_lock(path: Path) -> dict | None:
    """A lock file's contents; None if it is gone or unreadable."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and isinstance(data.get("pid"), int) else None


def _alive(pid) -> bool:
    """Is a process of this id running on this host?"""
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def _drop_none(d: dict) -> dict:
    return {k: (_drop_none(v) if isinstance(v, dict) else v) for k, v in d.items() if v is not None}


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


#: The wide table's columns of the dimensions a row's fit used and of its subject's (m, one per dimension).
FITTED_PREFIX, TRUE_PREFIX = "fitted:", "true:"


def with_condition(table: pd.DataFrame) -> pd.DataFrame:
    """``table`` with its ``condition``, ``subject`` and ``shape`` columns; rows written before those existed were
    ideal, of the nominal subject, fitted with the nominal shape."""
    table = table.copy()
    for column, after, value in (("condition", "voxel_mm", "ideal"), ("subject", "motion", "nominal"),
                                 ("shape", "objective", "nominal")):
        if column not in table.columns:
            table.insert(table.columns.get_loc(after) + 1 if after in table.columns else 0, column, value)
    return table


def shape_table(table: pd.DataFrame) -> pd.DataFrame:
    """``shapes.csv``: for every estimated row (motion, subject, rig, voxel, condition, objective), each dimension's
    true and estimated value (m) and the error (mm)."""
    fitted = [c for c in table.columns if c.startswith(FITTED_PREFIX)]
    if "shape" not in table.columns or not fitted:
        return pd.DataFrame()
    rows = table[table["shape"] == "estimate"].drop_duplicates(
        ["motion", "subject", "rig", "voxel_mm", "condition", "objective"])
    out = []
    for _, row in rows.iterrows():
        for column in fitted:
            name = column[len(FITTED_PREFIX):]
            true = row[TRUE_PREFIX + name]
            out.append({"motion": row["motion"], "subject": row["subject"], "rig": row["rig"],
                        "voxel_mm": row["voxel_mm"], "condition": row["condition"], "objective": row["objective"],
                        "dimension": name, "true_m": true, "estimated_m": row[column],
                        "error_mm": 1000 * (row[column] - true)})
    return pd.DataFrame(out)


def _ordered(table: pd.DataFrame, config: SweepConfig) -> pd.DataFrame:
    """Rows in config order: motion, rig, voxel, condition, objective, frame (rows of dropped entries last)."""
    def rank(values, order):
        index = {v: i for i, v in enumerate(order)}
        return values.map(lambda v: index.get(v, len(order)))

    table = with_condition(table)
    table = table.assign(_m=rank(table["motion"], config.motions),
                         _s=rank(table["subject"], [label for label, _ in config.subjects]),
                         _r=rank(table["rig"], config.rigs),
                         _v=rank(table["voxel_mm"].astype(float), config.voxel_mm),
                         _c=rank(table["condition"], config.conditions),
                         _o=rank(table["objective"], config.objectives), _h=rank(table["shape"], config.shapes))
    table = table.sort_values(["_m", "motion", "_s", "subject", "_r", "rig", "_v", "voxel_mm", "_c", "condition",
                               "_o", "objective", "_h", "shape", "frame"], kind="stable")
    return table.drop(columns=["_m", "_s", "_r", "_v", "_c", "_o", "_h"]).reset_index(drop=True)

