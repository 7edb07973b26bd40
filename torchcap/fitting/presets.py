"""The fit's default settings: one table, per objective and per (body, objective).

A :class:`torchcap.fitting.config.FitConfig` field left at None takes, in order, the body's own row
(``(body, objective)``) and then the objective's row (``("*", objective)``, for any body). An objective
defined outside this table (a new one) brings its own defaults (:attr:`Objective.defaults`). How each
value was chosen, with the measurements: ``docs/accuracy.md#how-the-fitting-defaults-were-chosen``.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Preset:
    """Default settings of one objective on one body (or on any, ``"*"``)."""

    settings: dict = field(default_factory=dict)
    """FitConfig field -> value."""
    relative_cost: float | None = None
    """Fitting time per (row, frame) against the paper objective's on the same body (orders Dask's work)."""


_PLAIN = {"lr_decay": 0.98, "lr": 0.015, "rel_tol": 1e-3, "patience": 10, "max_iterations": 150, "adam_eps": 1e-8,
          "predict": False, "containment_weight": 10.0, "containment_huber_m": 0.0, "optimiser": "adam"}

PRESETS: dict[tuple[str, str], Preset] = {
    # the paper's rule: start each frame from the last; a decaying step keeps accuracy at less time
    ("*", "paper"): Preset(_PLAIN, 1.0),
    ("*", "axis"): Preset(_PLAIN, 1.0),
    # the improved objective loses accuracy with a decaying step; it gains from the constant-velocity start
    ("*", "improved"): Preset({**_PLAIN, "lr": 0.01, "lr_decay": 1.0, "predict": True}, 4.0),
    # the simple dummy's improved objective: a stronger, Huber-capped containment term and a stricter stop, fitted by
    # Levenberg-Marquardt once near the answer (the same accuracy at a fifth of Adam's time, docs/performance.md)
    ("simple", "improved"): Preset({"containment_weight": 30.0, "containment_huber_m": 0.01, "rel_tol": 1e-4,
                                    "patience": 20, "max_iterations": 300, "optimiser": "lm"}, 0.6),
    # the mesh dummy's paper objective: a larger constant step, a later stop, pelvis and trunk weighted 0.5;
    # Adam's eps near the gradients' scale damps the near-symmetric capsules' twists
    ("mesh", "paper"): Preset({"lr": 0.03, "lr_decay": 1.0, "rel_tol": 3e-5, "patience": 15, "max_iterations": 250,
                               "weights": (0.5, 0.5) + (1.0,) * 13, "adam_eps": 1e-3}),
    ("mesh", "axis"): Preset({"adam_eps": 1e-3}),
    ("mesh", "improved"): Preset({"adam_eps": 1e-4}, 0.9),
}


# With the multi-hypothesis tracker (``tracking = "hypotheses"``) the paper objective tracks from the prediction
# too, with a constant step and a later cap: the run and the gymnastics move faster than the walk, and a decaying
# step stopped those fits short of the minimum the hull has (docs/accuracy.md#tracking). ``tracking = "paper"``
# keeps the rows above, the paper's procedure.
HYPOTHESES: dict[tuple[str, str], dict] = {
    ("simple", "paper"): {"predict": True, "lr_decay": 1.0, "max_iterations": 200},
}


def settings(body: str, objective: str, own: dict | None = None, tracking: str = "hypotheses") -> dict:
    """The defaults of ``objective`` on ``body``: the objective's row (where the table has none, the paper
    objective's plain settings updated by ``own``, the objective's own defaults) updated by the body's row, and
    with ``tracking = "hypotheses"`` by that tracker's row (:data:`HYPOTHESES`)."""
    base = PRESETS[("*", objective)].settings if ("*", objective) in PRESETS else {**_PLAIN, **(own or {})}
    out = {**base, **PRESETS.get((body, objective), Preset()).settings}
    if tracking == "hypotheses":
        out.update(HYPOTHESES.get((body, objective), {}))
    return out


def relative_cost(body: str, objective: str, own: float = 1.0) -> float:
    """Fitting cost of ``objective`` on ``body`` relative to the paper objective's (:attr:`Preset.relative_cost`)."""
    for key in ((body, objective), ("*", objective)):
        if key in PRESETS and (cost := PRESETS[key].relative_cost) is not None:
            return cost
    return own
