"""Posture fitting: batched Adam fits of a body to carved hulls, and motion capture over a sequence.

* :mod:`~torchcap.fitting.objectives`: the objectives (paper, axis, improved), one object each, and what
  each evaluates for one frame;
* :mod:`~torchcap.fitting.presets`: their default settings per body, one table;
* :mod:`~torchcap.fitting.config`: :class:`FitConfig`, the options of a fit;
* :mod:`~torchcap.fitting.targets`: what a fit row is fitted to (:func:`make_targets`);
* :mod:`~torchcap.fitting.optimiser`: the batched Adam fit with per-row stopping (:func:`fit`);
* :mod:`~torchcap.fitting.tracking`: motion capture over a sequence (:func:`capture`).

The centres a fit sees are those of each hull's component of largest volume (:func:`make_targets`): the
paper's tracker grows the boundary from a seed (section 3.3), so phantom volumes that do not touch the
body never reach it.
"""

from torchcap.fitting.config import FitConfig
from torchcap.fitting.objectives import FrameLoss, Objective, frame_loss
from torchcap.fitting.objectives import get as objective
from torchcap.fitting.objectives import names as objective_names
from torchcap.fitting.optimiser import FitResult, deterministic, fit, fit_candidates
from torchcap.fitting.targets import FitTargets, make_targets, repeat_targets, silhouette_distance_maps
from torchcap.fitting.tracking import CaptureResult, capture, initial_posture

__all__ = ["FitConfig", "FrameLoss", "Objective", "frame_loss", "objective", "objective_names", "FitResult",
           "deterministic", "fit", "fit_candidates", "FitTargets", "make_targets", "repeat_targets",
           "silhouette_distance_maps", "CaptureResult", "capture", "initial_posture"]
