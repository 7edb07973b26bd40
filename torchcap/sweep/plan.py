"""A sweep's plan: the tasks (rendered and carved once) and the units (batched fits) still to run.

A :class:`Task` is one motion, a batch of its (rig, voxel, condition) groups and the objectives still to fit for them;
:func:`plan` lists them, given what is already done. A :class:`Unit` is one batched fit of one objective for the
rows of one or more tasks (:func:`units_of`). Both lists are pure functions of the config and of what is done,
so the same rows are batched together on one process, on Dask workers and after a resume.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass

from torchcap.bodies import motion_length
from torchcap.sweep.config import SweepConfig, _frame_ids


@dataclass(frozen=True)
class Task:
    """One batch: a motion, its (rig, voxel_mm, condition) groups and the objectives to fit for them."""

    motion: str
    groups: tuple[tuple[str, float, str], ...]
    objectives: tuple[str, ...]

    @property
    def studios(self) -> list[tuple[str, str]]:
        """The (rig, condition) pairs of its groups, in order: each is rendered and degraded once."""
        return list(dict.fromkeys((r, c) for r, _, c in self.groups))

    def key(self, objective: str, config: SweepConfig) -> str:
        """File stem of this task's output for one objective (stable across runs of the same config; an ideal
        group is named as before conditions existed, so older folders resume)."""
        groups = [[r, v] if c == "ideal" else [r, v, c] for r, v, c in self.groups]
        text = json.dumps([self.motion, objective, groups, config.motion_settings(self.motion)], sort_keys=True)
        return f"{self.motion}-{objective}-{hashlib.sha1(text.encode()).hexdigest()[:12]}"


def plan(config: SweepConfig, done: set | None = None) -> list[Task]:
    """The tasks still to run, given the ``(motion, rig, voxel_mm, condition, objective)`` units already ``done``."""
    done = done or set()
    tasks = []
    for motion in config.motions:
        pending: dict[tuple, list[str]] = {}
        for objective in config.objectives:
            groups = tuple((r, v, c) for r in config.rigs for v in config.voxel_mm for c in config.conditions
                           if (motion, r, v, c, objective) not in done)
            if groups:
                pending.setdefault(groups, []).append(objective)
        for groups, objectives in pending.items():
            for part in _per_rig(groups) if motion in config.at_rig else [groups]:  # one truth per task
                size = config.rows_per_task or len(part)
                for i in range(0, len(part), size):
                    tasks.append(Task(motion, part[i:i + size], tuple(objectives)))
    return tasks


def _per_rig(groups: tuple) -> list[tuple]:
    """``groups`` split by rig, in order: a motion placed under each rig has another truth in every rig."""
    by_rig: dict[str, list] = {}
    for group in groups:
        by_rig.setdefault(group[0], []).append(group)
    return [tuple(g) for g in by_rig.values()]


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
    """The fits of ``tasks``: for an objective whose rows' fits do not depend on the rows batched with them
    (:attr:`torchcap.fitting.Objective.batch_independent`) the tasks, all motions, in batches of up to
    ``rows_per_task`` rows (all of them if unset), sharing each step's fixed costs; one task per fit otherwise."""
    from torchcap.fitting import objective as objective_spec

    units = []
    for objective in config.objectives:
        mine = [t for t in tasks if objective in t.objectives]
        if not objective_spec(objective).batch_independent:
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
    return len(_frame_ids(config.frames, motion_length(config.body, config.motion(motion_name))))

