"""Sweeps: the cross product of a TOML config, carved and fitted in batches, resumable.

A config names the motions, rigs and voxel sizes to cross, and optionally the body, the objectives and other
settings::

    title = "Table 1"
    body = "simple"                   # or "mesh"
    motions = ["walk"]
    rigs = ["P1", "P1+top"]           # presets joined by '+', or paths to calibration TOML files
    voxel_mm = [50, 35, 20]

    [fit]                             # FitConfig fields; objective may be a list
    objective = ["paper", "improved"]

Every key, its default and its checks: :mod:`torchcap.sweep.config`.

Work is planned as *tasks* (:mod:`torchcap.sweep.plan`): one motion, a batch of
(rig, voxel) groups (all of the motion's by default, else ``rows_per_task`` of
them) and the objectives still to run for them. A task renders each rig once and
carves every (rig, voxel) group (:mod:`torchcap.sweep.run`). Its rows are then
fitted frame by frame in *units* (:func:`units_of`), one objective each: for an
objective whose rows' fits do not depend on the rows batched with them (the
paper's and the axis objective:
:attr:`torchcap.fitting.Objective.batch_independent`) the rows of every task,
all motions, in one batch (up to ``rows_per_task`` rows); otherwise (the
improved objective) the rows of one task. When a unit finishes, its rows are written atomically to
``DIR/groups/`` (:mod:`torchcap.sweep.store`); ``results.csv``, ``parts.csv``
and ``poses.csv`` are rebuilt from those files. A unit in progress also keeps a
per-frame checkpoint in ``DIR/checkpoints/``, so an interrupted sweep, rerun
with the same command, skips what is done and continues the unit from its last
finished frame.

Determinism: a row's float32 rounding may depend on the rows it is batched
with, so the plan is a pure function of the config and of what is already
done, and the same tasks run on one process or on Dask workers. The same
config gives the same numbers, bit for bit, on the same kind of processor
(PyTorch's kernels round differently with different vector instructions, and
the tracker amplifies that; see docs/reproducibility.md). A folder records the
code that computed its rows (:func:`torchcap.fingerprint.code_fingerprint`): a
rerun with other code refuses to mix its rows with them.

Modules: ``config`` (:class:`SweepConfig`, :func:`load_config`), ``plan``
(:class:`Task`, :class:`Unit`), ``run`` (:func:`run`, the Dask path), ``store``
(:class:`Store`, the result columns). The summary of a results table is the
report's: :func:`torchcap.report.summary.summary_table`.
"""

from torchcap.sweep.config import COMPONENTS, SweepConfig, load_config, parse_config
from torchcap.sweep.plan import Task, Unit, frame_count, plan, units_of
from torchcap.sweep.run import (
           JOINT_COST,
           QUIET_CLUSTER,
           Prepared,
           fit_unit,
           local_cluster,
           next_unit,
           prepare_task,
           run,
)
from torchcap.sweep.store import RESULT_COLUMNS, Store, result_columns

# Here ``run`` and ``plan`` are the functions, which hide their modules: take other names from the modules
# themselves (``from torchcap.sweep.run import _run_dask``), not through ``import torchcap.sweep.run as ...``.

__all__ = ["COMPONENTS", "SweepConfig", "load_config", "parse_config",
           "Task", "Unit", "frame_count", "plan", "units_of",
           "JOINT_COST", "QUIET_CLUSTER", "Prepared", "fit_unit", "local_cluster", "next_unit", "prepare_task", "run",
           "RESULT_COLUMNS", "Store", "result_columns"]
