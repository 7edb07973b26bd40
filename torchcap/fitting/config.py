"""The options of a fit (:class:`FitConfig`); defaults left at None come from :mod:`torchcap.fitting.presets`."""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch

from torchcap.errors import TorchcapError

TRACKERS = ("hypotheses", "paper")
OPTIMISERS = ("adam", "lm")
RECOVERIES = ("surface", "hull", "off")
DIRECTIONS = ("forward", "both")


@dataclass
class FitConfig:
    """Options of a fit; every field has a default that reproduces the reported figures.

    A field marked "None: the preset's" takes the value of the objective's preset for the body
    (:mod:`torchcap.fitting.presets`) when the config is :meth:`resolved`.
    """

    objective: str = "paper"
    """An objective's name (:func:`torchcap.fitting.objectives.names`: ``"paper"``, ``"axis"``, ``"improved"``)."""
    weights: tuple[float, ...] | None = None
    """Segment weights ``w_j`` in segment order (one per segment of the body); None: the preset's, else all 1."""
    lr: float | None = None
    """Adam step size while tracking (radians / metres per step, roughly); None: the preset's."""
    lr_first: float = 0.05
    """Adam step size of the coarse first stage of frame 0, which starts from the standing posture."""
    lr_decay: float | None = None
    """Per-step factor on the step size within a frame's fit (1 keeps it constant); None: the preset's."""
    max_iterations: int | None = None
    """Iteration cap per tracked frame; None: the preset's."""
    max_iterations_first: int = 400
    """Iteration cap of the coarse first stage of frame 0."""
    rel_tol: float | None = None
    """A row stops when its objective has not decreased by this fraction of its best value ..."""
    patience: int | None = None
    """... for this many consecutive steps. None (both): the preset's."""
    containment_weight: float | None = None
    """Weight of the silhouette-containment term of the improved objective; None: the preset's."""
    containment_huber_m: float | None = None
    """Huber threshold of the containment term, metres: a surface point further than this outside a silhouette
    pays linearly, so a limb far outside cannot outweigh the rest; 0 keeps plain squares. None: the preset's."""
    containment_band_px: float = 0.0
    """Tolerance of the containment term, pixels: a surface point less than this outside a silhouette costs
    nothing (beyond, the distance less the band), so segmentation and calibration errors of about this size do
    not pull the dummy inwards; 0 (the default) is the strict term."""
    huber_m: float = 0.025
    """Huber threshold of the improved objective's hull term, metres: a fixed 25 mm (docs/accuracy.md)."""
    samples_per_segment: int = 48
    """Surface points per segment for the containment term."""
    adam_eps: float | None = None
    """Adam's ``eps``; None: the preset's."""
    optimiser: str | None = None
    """What minimises a frame's objective once near the answer: ``"adam"`` (steps of ``lr``), or ``"lm"``
    (Levenberg-Marquardt on the objective's residuals, :mod:`torchcap.fitting.lm`: a few dozen iterations where Adam
    takes hundreds; the paper and improved objectives on a body that :attr:`~torchcap.bodies.base.Body.linearises`).
    A first frame's coarse stage from the standing posture is always Adam's. None: the preset's."""
    lm_iterations: int = 40
    """Iteration cap of a Levenberg-Marquardt fit (each iteration one linearisation; at most ``max_iterations``)."""
    lm_patience: int = 3
    """A Levenberg-Marquardt fit stops after this many iterations without a fall of ``rel_tol``."""
    predict: bool | None = None
    """Each tracked frame is also fitted from the constant-velocity prediction ``2 x[t-1] - x[t-2]`` (in the
    same batch) and the fit with the lower objective is kept. None: the preset's."""
    dtype: torch.dtype = torch.float32
    """Working precision of the fit."""
    tracking: str = "hypotheses"
    """``"hypotheses"``: several postures per row, lost limbs re-fitted, a path chosen over the frames
    (:mod:`torchcap.fitting.hypotheses`); ``"paper"``: the paper's procedure, one posture per row, each frame
    started from the last."""
    hypotheses: int = 4
    """At most this many postures per row (``tracking = "hypotheses"``)."""
    margin: float = 0.05
    """A posture whose objective is within this fraction of its row's best is kept as a hypothesis; one that
    stays further behind for ``prune_frames`` frames is dropped."""
    prune_frames: int = 3
    """Frames a hypothesis may stay more than ``margin`` behind before it is dropped."""
    window: int = 0
    """Frames per decision: each row's path is chosen every ``window`` frames (0: once, over the sequence);
    results are reported when decided."""
    smoothness: float = 1.0
    """Weight of the motion term of the path: a mean squared acceleration of the segment end points of
    (5 cm per frame squared)^2 costs this times the frame's best objective."""
    temporal: float = 0.0
    """Weight of the temporal prior, the paper's "dynamic filtering" (0: off). Each tracked frame's fit also
    minimises, per row, ``temporal`` times its hull centres' count times the mean squared distance (m^2) of the
    segment axes' end points from the constant-velocity prediction ``2 x[t-1] - x[t-2]`` (the last posture at the
    second frame): at 1, an end point 1 cm off the prediction costs as a 1 cm mean residual of the hull term.
    Only the minimisation sees it; the objective compared between starts and hypotheses stays the frame's own."""
    direction: str = "forward"
    """``"forward"`` tracks from frame 0; ``"both"`` starts at the frame whose hull spreads furthest from its
    vertical axis (:func:`torchcap.fitting.tracking.anchor_frame`) and tracks forwards and backwards from there
    (every frame's targets are held until the end; a resumed capture goes forwards)."""
    recovery: str = "surface"
    """When a limb is re-fitted from its alternative configurations: ``"surface"``, when part of its surface
    lies outside the hull; ``"hull"``, also when the hull near it that no segment explains grows (more
    recoveries, at about twice the fit time on the run); ``"off"``."""
    lost_fraction: float = 0.3
    """A limb is lost when more than this fraction of one of its segments' surface lies outside the hull."""

    def resolved(self, body: str = "simple") -> FitConfig:
        """This config with the objective's defaults on ``body`` (a body's name) filled in, validated."""
        from torchcap.fitting.objectives import get

        self.validate()
        own = get(self.objective).settings(body, self.tracking)
        return replace(self, **{k: v for k, v in own.items() if getattr(self, k) is None})

    def validate(self) -> None:
        from torchcap.fitting.objectives import get

        get(self.objective)  # an unknown name lists the known ones
        if self.lr_decay is not None and not 0 < self.lr_decay <= 1:
            raise TorchcapError("lr_decay must be in (0, 1]")
        if self.weights is not None and (len(self.weights) == 0 or any(not (w > 0) for w in self.weights)):
            raise TorchcapError("weights must be positive numbers, one per segment")
        if self.optimiser is not None and self.optimiser not in OPTIMISERS:
            raise TorchcapError(f"unknown optimiser {self.optimiser!r}; choose one of: {', '.join(OPTIMISERS)}")
        if self.optimiser == "lm" and self.objective == "axis":
            raise TorchcapError("optimiser = \"lm\" fits the paper and improved objectives; the axis objective needs "
                                "\"adam\"")
        if self.tracking not in TRACKERS:
            raise TorchcapError(f"unknown tracking {self.tracking!r}; choose one of: {', '.join(TRACKERS)}")
        if not self.margin >= 0:
            raise TorchcapError("margin must be zero or positive")
        if self.direction not in DIRECTIONS:
            raise TorchcapError(f"unknown direction {self.direction!r}; choose one of: {', '.join(DIRECTIONS)}")
        if self.recovery not in RECOVERIES:
            raise TorchcapError(f"unknown recovery {self.recovery!r}; choose one of: {', '.join(RECOVERIES)}")
        if not 0 < self.lost_fraction < 1:
            raise TorchcapError("lost_fraction must be between 0 and 1")
        if not self.smoothness >= 0:
            raise TorchcapError("smoothness must be zero or positive")
        if not self.temporal >= 0:
            raise TorchcapError("temporal must be zero or positive")
        if int(self.window) < 0:
            raise TorchcapError("window must be 0 (the whole sequence) or a number of frames")
        for name in ("containment_weight", "containment_huber_m", "containment_band_px"):
            value = getattr(self, name)
            if value is not None and not value >= 0:
                raise TorchcapError(f"{name} must be zero or positive")
        for name in ("lr", "lr_first", "rel_tol", "adam_eps"):
            value = getattr(self, name)
            if value is not None and not value > 0:
                raise TorchcapError(f"{name} must be positive")
        for name in ("max_iterations", "max_iterations_first", "patience", "hypotheses", "prune_frames",
                     "lm_iterations", "lm_patience"):
            if getattr(self, name) is not None and int(getattr(self, name)) < 1:
                raise TorchcapError(f"{name} must be at least 1")
