"""A sweep's plan: the tasks (rendered and carved once) and the units (batched fits) still to run.

A :class:`Task` is one motion of one subject, a batch of its (rig, voxel, condition) groups and the fits still to run
for them (an objective with a shape: :func:`torchcap.sweep.config.fit_name`); :func:`plan` lists them, given what is
already done. A :class:`Unit` is one batched fit of one objective and shape for the rows of one or more tasks
(:func:`units_of`). Both lists are pure functions of the config and of what is done,
so the same rows are batched together on one process, on Dask workers and after a resume.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass

from torchcap.bodies import motion_length
from torchcap.sweep.config import SweepConfig, _frame_ids, split_fit


@dataclass(frozen=True)
class Task:
    """One batch: a motion, its (rig, voxel_mm, condition) groups, the fits to run for them (their
    :func:`~torchcap.sweep.config.fit_name`, the objective's name for the nominal shape) and the subject rendered."""

    motion: str
    groups: tuple[tuple[str, float, str], ...]
    objectives: tuple[str, ...]
    subject: str = "nominal"

    @property
    def studios(self) -> list[tuple[str, str]]:
        """The (rig, condition) pairs of its groups, in order: each is rendered and degraded once."""
        return list(dict.fromkeys((r, c) for r, _, c in self.groups))

    def key(self, objective: str, config: SweepConfig) -> str:
        """File stem of this task's output for one objective (stable across runs of the same config; an ideal
        group is named as before conditions existed, so older folders resume)."""
        groups = [[r, v] if c == "ideal" else [r, v, c] for r, v, c in self.groups]
        parts = [self.motion, objective, groups, config.motion_settings(self.motion)]
        if self.subject != "nominal":  # (the nominal subject's tasks are named as before subjects existed)
            parts.append({"subject": config.subject(self.subject)})
        if split_fit(objective)[1] == "estimate":
            parts.append({"shape": config.settings().get("shape", {})})
        text = json.dumps(parts, sort_keys=True)
        return f"{self.motion}-{objective}-{hashlib.sha1(text.encode()).hexdigest()[:12]}"


def plan(config: SweepConfig, done: set | None = None) -> list[Task]:
    """The tasks still to run, given the ``(motion, subject, rig, voxel_mm, condition, fit)`` units already
    ``done`` (``fit``: :func:`~torchcap.sweep.config.fit_name`)."""
    done = done or set()
    tasks = []
    for motion in config.motions:
        for subject, _ in config.subjects:
            pending: dict[tuple, list[str]] = {}
            for fit in config.fits:
                groups = tuple((r, v, c) for r in config.rigs for v in config.voxel_mm for c in config.conditions
                               if (motion, subject, r, v, c, fit) not in done)
                if groups:
                    pending.setdefault(groups, []).append(fit)
            for groups, fits in pending.items():
                for part in _per_rig(groups) if motion in config.at_rig else [groups]:  # one truth per task
                    size = config.rows_per_task or len(part)
                    for i in range(0, len(part), size):
                        tasks.append(Task(motion, part[i:i + size], tuple(fits), subject))
    return tasks


def _per_rig(groups: tuple) -> list[tuple]:
    """``groups`` split by rig, in order: a motion placed under each rig has another truth in every rig."""
    by_rig: dict[str, list] = {}
    for group in groups:
        by_rig.setdefault(group[0], []).append(group)
    return [tuple(g) for g in by_rig.values()]


@dataclass(frozen=True)
class Unit:
    """One batched fit: one objective and shape (``objective``: their :func:`~torchcap.sweep.config.fit_name`)
    for the rows of one or more tasks (motions of different lengths)."""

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
    ``rows_per_task`` rows (all of them if unset), sharing each step's fixed costs; one task per fit otherwise.
    A fit with the true shape batches tasks of one subject only (one body per batch); an estimate, one task."""
    from torchcap.fitting import objective as objective_spec

    units = []
    for fit in config.fits:
        objective, shape = split_fit(fit)
        mine = [t for t in tasks if fit in t.objectives]
        if not objective_spec(objective).batch_independent or shape == "estimate":
            units += [Unit((t,), fit) for t in mine]
            continue
        by_subject: dict[str, list[Task]] = {}
        for task in mine:
            by_subject.setdefault(task.subject if shape == "true" else "", []).append(task)
        for same in by_subject.values():
            batch: list[Task] = []
            for task in same:
                rows = sum(len(t.groups) for t in batch) + len(task.groups)
                if batch and config.rows_per_task and rows > config.rows_per_task:
                    units.append(Unit(tuple(batch), fit))
                    batch = []
                batch.append(task)
            if batch:
                units.append(Unit(tuple(batch), fit))
    return units


def frame_count(config: SweepConfig, motion_name: str) -> int:
    """Frames of ``motion_name`` that the sweep fits."""
    return len(_frame_ids(config.frames, motion_length(config.body, config.motion(motion_name))))

