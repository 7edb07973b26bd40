"""Posture fitting: batched Adam fits of the dummy to carved hulls, and motion capture over a sequence.

Objectives (per fit row, over the row's boundary-voxel centres ``C_i``):

* ``"paper"`` (section 3.4): each centre is assigned to the segment whose
  *surface* is closest, reassigned at every step (the mesh dummy: every
  ``MESH_SEARCH_EVERY`` steps, see :meth:`Objective._mesh_closest`), and
  ``D = sum_j w_j sum_{C_i in S_j} d_j(C_i)^2``.
* ``"axis"``: the simpler variant the paper compared against: distances to the
  segment *axes* (the segments' radii subtracted, so a perfect fit still scores
  near zero) decide both the assignment and the distance.
* ``"improved"``: what the visual hull guarantees. The true body lies inside
  every silhouette cone, so points sampled on the fitted dummy's surface pay
  their squared distance (in metres at their depth) to the silhouette in every
  camera (for the simple dummy, linearly beyond 10 mm:
  ``SIMPLE_IMPROVED_TRACKING``); and since bulges and phantoms only ever add
  volume *outside* the body, the hull term is the paper's with a Huber kernel
  (25 mm) for centres outside the dummy, so far-away excess volume cannot drag it.

The centres are those of each hull's component of largest volume
(:func:`make_targets`): the paper's tracker grows the boundary from a seed
(section 3.3), so phantom volumes that do not touch the body never reach it.

Adam minimises the per-row mean of the objective (the optimiser's step does not
depend on the hull size); the reported ``D`` is the paper's sum. A row stops
once its objective has not fallen below ``(1 - rel_tol)`` times its best value
for ``patience`` consecutive steps, or at ``max_iterations``; stopped rows keep
their best posture while the others go on. Step sizes (and their per-step
decay) and the stopping rule default per objective (``STEP_DEFAULTS``,
``STOP_DEFAULTS``); the mesh dummy's paper objective has its own, with segment
weights (``MESH_PAPER_TRACKING``), and the simple dummy's improved objective its
own, with its containment weight and threshold (``SIMPLE_IMPROVED_TRACKING``).
After every step the posture is projected onto the joint limits.

Motion capture (section 3.5): frame 0 starts from the standing posture placed
at the hull's centroid with the subject's initial heading; every later frame
starts from the previous frame's result. With ``predict`` (the improved
objective's default) a tracked frame is fitted, in the same batch, from the
constant-velocity prediction ``2 x[t-1] - x[t-2]`` too, and each row keeps the
fit with the lower objective. Nothing here ever sees a true posture.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from functools import lru_cache

import numpy as np
import torch

from torchcap.bodies import name_of
from torchcap.bodies.simple.model import N_SEGMENTS, SimpleDummy, Skeleton
from torchcap.cameras import RigBatch, project, safe_depth
from torchcap.bodies.simple.distances import (assigned_sdf_local, assigned_sdf_rows, nearest_surface_local, safe_norm, to_local,
                                 to_local_padded)
from torchcap.errors import TorchcapError
from torchcap.bodies.simple.meshes import even_surface_samples, solid_meshes
from torchcap.bodies.mesh.model import MeshDummy, MeshSkeleton
from torchcap.bodies.mesh.distances import nearest_field_segment, nearest_patch_face, posed_face_sq_distance

OBJECTIVES = ("paper", "axis", "improved")

#: Tracking step size and per-step decay of each objective, from `torchcap bench fit` runs on the walk
#: (35 mm, six rigs): the paper's objective keeps its accuracy with a larger, decaying step (94 against
#: 111 ms per rig-frame); the improved one loses 1.8 mm with it, so it keeps a constant 0.01.
STEP_DEFAULTS = {"paper": (0.015, 0.98), "axis": (0.015, 0.98), "improved": (0.01, 1.0)}

#: Stopping rule of a tracked frame (``rel_tol``, ``patience``, ``max_iterations``), per objective.
STOP_DEFAULTS = {"paper": (1e-3, 10, 150), "axis": (1e-3, 10, 150), "improved": (1e-3, 10, 150)}

#: Weight of the improved objective's silhouette-containment term (the mesh dummy's; the simple dummy's is in
#: ``SIMPLE_IMPROVED_TRACKING``).
CONTAINMENT_WEIGHT = 10.0

#: The simple dummy's improved objective tracks with its own containment weight, containment Huber threshold and
#: stopping rule. Fitted from the *true* posture (every third walk frame, P1+top, 50 mm, run to 1e-5 over 30
#: steps) it ended 4.97 mm from it with the weight 10, 3.70 with 30 or 100: the hull term's centres, which lie up
#: to half a voxel outside the body, pull the surface out until the containment term stops it. Tracking (P1+top,
#: every frame; posture error at 50 / 35 / 20 mm, iterations per frame counting both starts), plain squares:
#: weight 10 and 1e-3 over 10 steps (at most 150), the old default: walk 5.61 / 5.66 / 5.28 mm, 94; weight 30:
#: 5.52 / 5.33 / 5.06, 103; weight 30 with 1e-4 over 20 (at most 300): 4.90 / 4.62 / 4.60, 224-239, but the
#: gymnastics lost track at 50 mm (39.5 mm; 132 mm in its last frames); weight 100: walk 4.97 / 4.73 / 4.81;
#: weight 30 with 1e-5 over 30 (at most 400): 4.52 at 50 mm for 608 iterations. A step of 0.02 instead of 0.01
#: lost the walk (19.5 mm). Refining each frame's weight-10 fit with weight 30 gained little (walk 5.50 at 50 mm;
#: gymnastics 8.46 / 7.57 / 5.67). With the containment cost linear beyond 10 mm (so a limb far outside a
#: silhouette cannot outweigh the rest), weight 30 and 1e-4 over 20: walk 4.73 / 4.39 / 4.56 (210-225
#: iterations), gymnastics 4.25 at 50 mm, run 25.1 / 23.0 / 22.8 (29.7 / 31.3 / 29.2 with the old default).
SIMPLE_IMPROVED_TRACKING = {"containment_weight": 30.0, "containment_huber_m": 0.01, "rel_tol": 1e-4, "patience": 20,
                            "max_iterations": 300}

#: The mesh dummy's paper objective tracks with its own step, stopping rule and segment weights. With the
#: decaying 0.015 step and the 1e-3 rule the fit stopped short where limbs move fast: on the gymnastics
#: (35 mm), started from the previous frame, it settled with bent elbows and a lifted, leaning body (vertex
#: error 38.5 mm), although fitted from the *true* posture it stays within 6-10 mm of it at a lower D.
#: Experiments on the run and the gymnastics at 35 mm, connected hulls (vertex error run / gymnastics, mm):
#: the old rule 29.7 / 39.2; a constant step of 0.03: 23.3 / 20.7 (0.05: 24.4 / 22.1); with it, pelvis and
#: trunk weighted 0.5: 21.7 / 19.3 (0.33: 21.4 / 20.0; the trunk alone 21.6 / 19.0; arms and hands raised
#: instead, 1.5-2: 23.1 / 20.3); then stopping at 3e-5 over 15 steps, at most 250: 18.2 / 18.6, the lowest sum
#: (1e-4 over 15: 18.5 / 18.4; 1e-4 over 25: 19.2 / 19.6; 1e-4 over 10: 19.2 / 18.8; 1e-4 over 15 with uniform
#: weights and at most 150 steps: 20.5 / 20.1; a 0.02 step with 3e-4 over 10: 20.8 / 19.7). A smaller ``eps``
#: (1e-4) lost the run (32.2 mm). The weights follow the paper's intent (section 3.4: the small parts raised
#: against the trunk). Over the whole Tables 4-7 sweep (before the faster kernels, which changed only rounding) 3e-5
#: against 1e-4 gave best means of 12.29 / 11.85 / 18.24 / 17.74 mm against 12.41 / 11.98 / 18.47 / 17.62 (walk,
#: circular walk, run, gymnastics) for 28 % more fitting time (186 iterations per frame against 147; 71 with the
#: old rule); with the faster kernels 3e-5 gives 12.12 / 11.92 / 18.32 / 17.84.
MESH_PAPER_TRACKING = {"lr": 0.03, "lr_decay": 1.0, "rel_tol": 3e-5, "patience": 15, "max_iterations": 250,
                       "weights": (0.5, 0.5) + (1.0,) * 13}

#: Whether tracking also starts each frame from a constant-velocity prediction. The paper starts from the
#: previous frame only, and its objective does not gain (walk, P1+top, 50 mm: 14.9 either way; gymnastics
#: 19.8 -> 21.6 mm); the improved objective does (walk 6.2 -> 5.5, gymnastics 13.6 -> 9.2, run 35.7 -> 27.9 mm).
PREDICT_DEFAULTS = {"paper": False, "axis": False, "improved": True}
#: The mesh dummy's are the same: its improved objective needs the prediction where limbs move fast
#: (gymnastics, P1+top, 35 mm: vertex error 15.1 mm with it, 27.7 without, where the arms rise 0.29 rad per
#: frame) and does not lose by it on the walk (45 / 35 / 25 mm: 10.3 / 11.2 / 11.6 with, 11.2 / 11.1 / 10.8
#: without), at 1.3 times the time. The paper's objective keeps the paper's rule (start from the previous
#: frame only); with the old tracking settings that cost it the gymnastics (38.9 mm, 22.6 with the prediction),
#: with ``MESH_PAPER_TRACKING`` and connected hulls it tracks it (18.4 mm).
MESH_PREDICT_DEFAULTS = {"paper": False, "axis": False, "improved": True}

#: The mesh dummy's first frame is fitted from the standing posture and from it with both elbows (parameters
#: 18 and 20) flexed by this angle, keeping the lower objective (:func:`_candidates`).
MESH_FIRST_ELBOWS, MESH_FIRST_ELBOW_FLEX = (18, 20), -1.2

#: Adam's ``eps`` per body and objective. Adam scales every parameter's step to about ``lr`` whatever its
#: gradient, so directions the objective barely determines (the mesh dummy's twists about the axes of its
#: near-symmetric capsules, and its pelvis heading against its trunk twist) wander by full steps driven by
#: voxel noise; an ``eps`` near the gradients' scale shrinks those steps only. Found on the mesh walk (42
#: frames, P1+top, vertex error at 45 / 35 / 25 mm): paper objective 18.5 / 21.3 / 20.9 mm at 1e-8,
#: 17.6 / 19.1 / 18.4 at 1e-5, 17.0 / 17.0 / 16.4 at 1e-4, 15.6 / 15.3 / 15.2 at 1e-3, 22.3 / 22.0 / 21.6 at
#: 1e-2; improved 15.7 / 16.1 / 15.7 at 1e-8, 10.3 / 11.2 / 11.6 at 1e-4, 10.9 / 11.8 / 9.7 at 1e-3. The
#: simple dummy does not gain (walk, P1+top, 50 mm, paper objective: 14.90 at 1e-8, 14.66 at 1e-4, 16.35 at 1e-3).
EPS_DEFAULTS = {"simple": {"paper": 1e-8, "axis": 1e-8, "improved": 1e-8},
                "mesh": {"paper": 1e-3, "axis": 1e-3, "improved": 1e-4}}

#: The mesh dummy's centres are reassigned to segments and search their nearest triangle exactly every this
#: many objective calls (:meth:`Objective._mesh_closest`). From the walk's first 12 frames (P1+top, the 45 / 35 /
#: 25 mm rows in one batch; ms per (row, frame), iterations per frame, vertex error in mm): every 4 calls, paper
#: objective 187 ms, 45 iterations, 13.6 / 14.3 / 13.2 mm, improved 380 ms, 8.6 / 9.0 / 9.1 mm; every 8: 160 ms,
#: 57 iterations, 13.7 / 14.0 / 13.4 mm, improved 326 ms, 8.8 / 9.0 / 9.8 mm; every 16: 162 ms, 71 iterations,
#: 13.1 / 13.1 / 12.9 mm, improved 305 ms, 9.7 / 11.2 / 9.8 mm (two threads, every centre searched).
MESH_SEARCH_EVERY = 8

#: ... except during a stage's first ``calls`` calls, where Adam's steps are largest: every ``every`` calls. On
#: the circular walk's first 30 frames (paper objective, 45 / 35 / 25 mm; ms per (row, frame) on one thread):
#: every 8 calls 20.0 / 19.4 / 19.4 mm (249 ms), every 4 calls 18.3 / 18.0 / 18.0 mm (298 ms), every 4 during the
#: first 24 calls and then every 8: 18.3 / 18.0 / 18.0 mm (260 ms); assigning at every call and searching every
#: 8 (the previous scheme) gave 18.8 / 18.4 / 18.4 mm (613 ms).
MESH_SEARCH_EARLY = {"calls": 24, "every": 4}

#: ... and every this many in the coarse stage of the first frame, whose steps are larger: on the run at 25 mm
#: (improved objective) the first frame ended 41 mm off when searching every 8 calls, 10.2 mm every 4 and
#: 10.8 mm every 2 (1.0, 1.2 and 1.7 times the time).
MESH_FIRST_SEARCH_EVERY = 4

#: At a search, a mesh centre keeps its triangle if it stayed in its segment and moved less than this (m) in
#: the segment's frame since the triangle was found (so the triangle's distance exceeds the patch's by at most
#: twice this). On the walk's first 12 frames (every search) 71 % of the centres were searched, for 7 % less
#: time and the same vertex errors (13.6 / 14.1 / 13.4 mm at 45 / 35 / 25 mm against 13.7 / 14.0 / 13.4).
MESH_RESEARCH_MOVE = 0.002


#: Segment weights w_j of the simple dummy, chosen by the sweep in reports/weights.md (walk, P1+top, 50 and
#: 35 mm). The mesh dummy's are uniform for its improved objective and ``MESH_PAPER_TRACKING``'s for its
#: paper objective.
DEFAULT_WEIGHTS = (1.0,) * 14


@dataclass
class FitConfig:
    """Options of a fit; every field has a default that reproduces the reported figures."""

    objective: str = "paper"
    """``"paper"``, ``"axis"`` or ``"improved"`` (module docstring)."""
    weights: tuple[float, ...] | None = None
    """Segment weights ``w_j`` in segment order (one per segment of the body); None: all 1 (the mesh
    dummy's paper objective: ``MESH_PAPER_TRACKING``)."""
    lr: float | None = None
    """Adam step size while tracking (radians / metres per step, roughly); None: the objective's
    own (``STEP_DEFAULTS``; the mesh dummy's paper objective ``MESH_PAPER_TRACKING``)."""
    lr_first: float = 0.05
    """Adam step size of the coarse first stage of frame 0, which starts from the standing posture."""
    lr_decay: float | None = None
    """Per-step factor on the step size within a frame's fit (1 keeps it constant); None: the objective's own."""
    max_iterations: int | None = None
    """Iteration cap per tracked frame; None: the objective's own (``STOP_DEFAULTS``, 150; the mesh dummy's
    paper objective ``MESH_PAPER_TRACKING``, the simple dummy's improved objective ``SIMPLE_IMPROVED_TRACKING``,
    as for ``rel_tol`` and ``patience``)."""
    max_iterations_first: int = 400
    """Iteration cap of the coarse first stage of frame 0."""
    rel_tol: float | None = None
    """A row stops when its objective has not decreased by this fraction of its best value (1e-3) ..."""
    patience: int | None = None
    """... for this many consecutive steps (10)."""
    containment_weight: float | None = None
    """Weight of the silhouette-containment term of the improved objective; None: the body's own (10; the
    simple dummy's: ``SIMPLE_IMPROVED_TRACKING``)."""
    containment_huber_m: float | None = None
    """Huber threshold of the containment term, metres: a surface point further than this outside a silhouette
    pays linearly, so a limb far outside cannot outweigh the rest; 0 keeps plain squares. None: the body's own
    (0; the simple dummy's: ``SIMPLE_IMPROVED_TRACKING``)."""
    huber_m: float = 0.025
    """Huber threshold of the improved objective's hull term, metres. Chosen on the walk: half a voxel
    was best at 50 mm and a whole voxel at 20 mm, so the threshold is a fixed 25 mm."""
    samples_per_segment: int = 48
    """Surface points per segment for the containment term."""
    adam_eps: float | None = None
    """Adam's ``eps``; None: the body's and objective's own (``EPS_DEFAULTS``)."""
    predict: bool | None = None
    """Each tracked frame is also fitted from the constant-velocity prediction ``2 x[t-1] - x[t-2]`` (in the
    same batch) and the fit with the lower objective is kept. None: the objective's own (``PREDICT_DEFAULTS``)."""
    dtype: torch.dtype = torch.float32
    """Working precision of the fit."""

    def resolved(self, body: str = "simple") -> "FitConfig":
        """This config with the objective's (and ``body``'s, ``"simple"`` or ``"mesh"``) defaults filled in, validated."""
        self.validate()
        own = dict(zip(("lr", "lr_decay"), STEP_DEFAULTS[self.objective]))
        own.update(zip(("rel_tol", "patience", "max_iterations"), STOP_DEFAULTS[self.objective]))
        own["adam_eps"] = EPS_DEFAULTS[body][self.objective]
        own["predict"] = (MESH_PREDICT_DEFAULTS if body == "mesh" else PREDICT_DEFAULTS)[self.objective]
        own["containment_weight"], own["containment_huber_m"] = CONTAINMENT_WEIGHT, 0.0
        if body == "mesh" and self.objective == "paper":
            own.update(MESH_PAPER_TRACKING)
        if body == "simple" and self.objective == "improved":
            own.update(SIMPLE_IMPROVED_TRACKING)
        return replace(self, **{k: v for k, v in own.items() if getattr(self, k) is None})

    def validate(self) -> None:
        if self.objective not in OBJECTIVES:
            raise TorchcapError(f"objective must be one of {', '.join(OBJECTIVES)}, got {self.objective!r}")
        if self.lr_decay is not None and not 0 < self.lr_decay <= 1:
            raise TorchcapError("lr_decay must be in (0, 1]")
        if self.weights is not None and (len(self.weights) == 0 or any(not (w > 0) for w in self.weights)):
            raise TorchcapError("weights must be positive numbers, one per segment")
        for name in ("containment_weight", "containment_huber_m"):
            value = getattr(self, name)
            if value is not None and not value >= 0:
                raise TorchcapError(f"{name} must be zero or positive")
        for name in ("lr", "lr_first", "rel_tol", "adam_eps"):
            value = getattr(self, name)
            if value is not None and not value > 0:
                raise TorchcapError(f"{name} must be positive")
        for name in ("max_iterations", "max_iterations_first", "patience"):
            if getattr(self, name) is not None and int(getattr(self, name)) < 1:
                raise TorchcapError(f"{name} must be at least 1")


@dataclass
class FitTargets:
    """What ``B`` fit rows are fitted to.

    Attributes:
        points: ``(B, N, 3)`` boundary-voxel centres, padded.
        valid: ``(B, N)`` booleans marking the real centres.
        distance_maps: for the improved objective, ``(V, C, H, W)`` distance (pixels) from each
            pixel to the nearest set silhouette pixel, 0 on the silhouette.
        view: ``(B,)`` long, the view (rig-frame) of each row into ``distance_maps``/``rigs``.
        rigs: the ``V`` views' cameras.
    """

    points: torch.Tensor
    valid: torch.Tensor
    distance_maps: torch.Tensor | None = None
    view: torch.Tensor | None = None
    rigs: RigBatch | None = None

    @property
    def counts(self) -> torch.Tensor:
        return self.valid.sum(-1)

    def select(self, rows: torch.Tensor) -> "FitTargets":
        """The targets of some rows ``(R,)`` only."""
        view = None if self.view is None else self.view[rows]
        return FitTargets(self.points[rows], self.valid[rows], self.distance_maps, view, self.rigs)


def silhouette_distance_maps(masks: torch.Tensor) -> torch.Tensor:
    """``(*, H, W)`` booleans to float32 distance (pixels) to the nearest set pixel (0 where set, 0 if none is set)."""
    from scipy.ndimage import distance_transform_edt

    flat = masks.reshape(-1, *masks.shape[-2:]).numpy()
    out = np.zeros(flat.shape, dtype=np.float32)
    for i, m in enumerate(flat):
        if m.any():
            out[i] = distance_transform_edt(~m)
    return torch.from_numpy(out).reshape(masks.shape)


def make_targets(hulls: list, masks: torch.Tensor | None = None, rigs: RigBatch | None = None,
                 view: list[int] | None = None, connected: bool = True) -> FitTargets:
    """Pad the boundary centres of ``B`` hulls into :class:`FitTargets`.

    ``masks`` ``(V, C, H, W)``, ``rigs`` and ``view`` (one entry per hull) are needed by the
    improved objective only. With ``connected`` (the default) each hull is first cut to its
    component of largest volume (:meth:`torchcap.carving.carve.Hull.connected`): the paper's tracker grows
    the boundary from a seed on the previous frame's boundary (section 3.3), so it never sees the
    phantom volumes that are not joined to the body; ``False`` fits every component.
    """
    if connected:
        hulls = [h.connected() for h in hulls]
    n = max(1, max(h.boundary_voxels for h in hulls))
    points = torch.zeros(len(hulls), n, 3, dtype=torch.float64)
    valid = torch.zeros(len(hulls), n, dtype=torch.bool)
    for b, hull in enumerate(hulls):
        k = hull.boundary_voxels
        points[b, :k] = hull.boundary_centres
        valid[b, :k] = True
    if masks is None:
        return FitTargets(points, valid)
    maps = silhouette_distance_maps(masks)
    return FitTargets(points, valid, maps, torch.tensor(view, dtype=torch.long), rigs)


def surface_samples(body: SimpleDummy, per_segment: int) -> torch.Tensor:
    """``(J, M, 3)`` points evenly on each solid's surface (the mesh dummy: each patch), in its local frame
    (deterministic).

    Cached by the body's dimensions: every frame's fit asks for the same samples.
    """
    if isinstance(body, MeshDummy):
        return body.surface_samples(per_segment)
    dims = (tuple(body.radii.tolist()), tuple(body.lengths.tolist()), tuple(body.trunk))
    return _surface_samples(body, dims, per_segment).clone()


@lru_cache(maxsize=8)
def _surface_samples(body: SimpleDummy, dims: tuple, per_segment: int) -> torch.Tensor:
    out = []
    for j, mesh in enumerate(solid_meshes(body, sections=32)):
        pts = even_surface_samples(mesh, per_segment * 4, seed=j)
        idx = np.linspace(0, len(pts) - 1, per_segment).round().astype(int)
        out.append(torch.tensor(pts[idx], dtype=torch.float64))
    return torch.stack(out)


@dataclass
class FitResult:
    """Outcome of one batched fit."""

    poses: torch.Tensor  # (B, 32) float64
    objective_D: torch.Tensor  # (B,) the paper's D (sum over centres) at the result
    iterations: torch.Tensor  # (B,) steps taken by each row
    loss: torch.Tensor  # (B,) the minimised per-row objective at the result


class Objective:
    """The per-row objective ``(B,)`` for the fixed targets of one frame."""

    def __init__(self, body: SimpleDummy, targets: FitTargets, config: FitConfig):
        config = config.resolved(name_of(body))
        self.body, self.config, self.targets = body, config, targets
        dt = config.dtype
        # the rows' centres, flat (no padding): rows of different hull sizes cost what they hold
        self.rows = targets.valid.nonzero()[:, 0]  # (P,)
        self.points = targets.points[targets.valid].to(dt)  # (P, 3)
        self.n_rows = targets.valid.shape[0]
        self.count = targets.counts.clamp_min(1).to(dt)
        self.mesh = isinstance(body, MeshDummy)
        # ... and padded, for the local coordinates in every segment (to_local_padded: one product per row)
        self.homog = torch.cat([targets.points, torch.ones_like(targets.points[..., :1])], -1).to(dt)  # (B, N, 4)
        self.slots = targets.valid.reshape(-1).nonzero()[:, 0]  # (P,)
        # the mesh dummy's per-centre state (_mesh_closest): triangle, segment, where it was found, flat (row, segment)
        self._face, self._face_seg, self._anchor, self._flat, self._calls = None, None, None, None, 0
        self._cols = None  # (15, P) the face table's columns of the centres' triangles
        self.search_every = MESH_SEARCH_EVERY
        n_seg = len(body.names) if self.mesh else N_SEGMENTS
        weights = (1.0,) * n_seg if config.weights is None else config.weights
        if len(weights) != n_seg:
            raise TorchcapError(f"weights must be {n_seg} positive numbers, one per segment of the body, "
                                f"got {len(weights)}")
        self.weights = torch.tensor(weights, dtype=dt)
        self.radii = axis_radii(body).to(dt)
        if config.objective == "improved":
            if targets.distance_maps is None:
                raise TorchcapError("the improved objective needs the silhouettes and cameras of every fit row")
            self.samples = surface_samples(body, config.samples_per_segment).to(dt)  # (J, M, 3)
            self.maps = targets.distance_maps  # (V, C, H, W) float32
            rows = targets.view
            self.rigs = _cast(targets.rigs.index(rows), dt)
            self.maps_rows = self.maps[rows].to(dt)  # (B, C, H, W)
            self.focal = self.rigs.K[..., 0, 0].to(dt)  # (B, C)
            # without lens distortion a sample's pixel is linear in it: K (R_cam (R_seg s + t_seg) + t_cam)
            self.linear_cameras = not bool((self.rigs.dist != 0).any())
            self.KR = self.rigs.K @ self.rigs.R  # (B, C, 3, 3)
            self.Kt = (self.rigs.K @ self.rigs.t[..., None])[..., 0]  # (B, C, 3)

    def subset(self, rows: torch.Tensor) -> "Objective":
        """The same objective for some of its rows ``(R,)`` (ascending) only; the mesh dummy's triangle of each
        kept centre and the search schedule carry on."""
        out = Objective(self.body, self.targets.select(rows), self.config)
        if self._face is not None:
            keep = torch.isin(self.rows, rows)
            out._face, out._face_seg, out._calls = self._face[keep], self._face_seg[keep], self._calls
            out._anchor = self._anchor[keep]
            out._flat = out.rows * len(self.body.names) + out._face_seg
        out.search_every = self.search_every
        return out

    def paper_D(self, poses: torch.Tensor) -> torch.Tensor:
        """The paper's D ``(B,)``: weighted squared distance of each centre to its closest segment surface."""
        d2, j, _ = self._closest(self.body(poses), surfaces=True, exact=True)
        return self._row_sum(self.weights[j] * d2)

    def _row_sum(self, values: torch.Tensor) -> torch.Tensor:
        """Per-row sums ``(B,)`` of per-centre values ``(P,)``."""
        return values.new_zeros(self.n_rows).index_add(0, self.rows, values)

    def _closest(self, sk, surfaces: bool, exact: bool = False):
        """Squared distance ``(P,)`` of each centre to its closest segment, that segment ``(P,)``, and a third
        value: the signed distance ``(P,)`` (positive outside) for the simple dummy's surfaces, whether each
        centre is outside ``(P,)`` (booleans) for the mesh dummy's, None for axes (:meth:`_huber` takes either).

        The assignment is found without gradients over all segments; the distance to the
        assigned segment alone is then recomputed with gradients (same value, 14x less autograd), for
        the simple dummy's surfaces with its gradient written out (:func:`assigned_sdf_rows`).
        """
        if surfaces and self.mesh:
            return self._mesh_closest(sk, exact)
        with torch.no_grad():
            if surfaces:  # reassigned at every call
                local = to_local_padded(self.homog, self.slots, _detached(sk))  # (P, J, 3)
                j = nearest_surface_local(self.body, local)
                local = local.gather(1, j[:, None, None].expand(-1, 1, 3))[:, 0]
            else:
                j = (_axis_distance_rows(_detached(sk), self.points, self.rows) - self.radii).abs().argmin(-1)
        if surfaces:
            s = assigned_sdf_rows(self.body, self.points, self.rows, sk, j, local)
            return s * s, j, s
        d = (assigned_axis_distance(sk, self.points, self.rows, j) - self.radii[j]).abs()
        return d * d, j, None

    def _mesh_closest(self, sk, exact: bool = False):
        """:meth:`_closest` for the mesh dummy: each centre's exact squared distance to one triangle of its
        segment's patch (moved rigidly with the segment, :meth:`MeshDummy.posed_patches`); the third value
        is the outside flag ``(P,)``.

        On the first call, every ``search_every`` calls (``MESH_SEARCH_EVERY``; more often early on,
        ``MESH_SEARCH_EARLY``) and with ``exact`` (a *search*) each centre is assigned to the segment whose
        patch is nearest by the lattices (the paper's ``S_j``), and the patch's nearest triangle is searched
        exactly (:func:`nearest_patch_face`, its candidates pruned by the distance to the centre's previous
        triangle where its segment is the same): for every centre on the first call and with ``exact``, otherwise
        for the centres whose segment changed or that moved more than ``MESH_RESEARCH_MOVE`` in their
        segment's frame since their triangle was found. In between, a centre keeps its segment and triangle:
        its distance is an upper bound of the exact one (Adam's steps are small, so they rarely change); the
        final evaluation of a fit is exact.
        """
        fields, table = self.body.fields, self.body.patch_table
        early = self._calls < MESH_SEARCH_EARLY["calls"] and self._calls % MESH_SEARCH_EARLY["every"] == 0
        if exact or self._face is None or early or self._calls % self.search_every == 0:
            with torch.no_grad():
                local = to_local_padded(self.homog, self.slots, _detached(sk))  # (P, J, 3)
                j = nearest_field_segment(fields, local)
                local_j = local.gather(1, j[:, None, None].expand(-1, 1, 3))[:, 0]
                if self._face is None:
                    self._face, self._anchor = nearest_patch_face(fields, local_j, j, table), local_j
                else:  # a centre's previous triangle, if still of its segment, bounds its search
                    hint = torch.where(j == self._face_seg, self._face, -1)
                    moved = (local_j - self._anchor).square().sum(-1) > MESH_RESEARCH_MOVE ** 2
                    need = torch.arange(len(j)) if exact else ((hint < 0) | moved).nonzero()[:, 0]
                    found = nearest_patch_face(fields, local_j[need], j[need], table, hint[need])
                    self._face = self._face.index_copy(0, need, found)
                    self._anchor = self._anchor.index_copy(0, need, local_j[need])
                self._face_seg, self._cols = j, None
                self._flat = self.rows * sk.joints.shape[1] + j  # (P,) each centre's (row, segment)
        self._calls += 1
        if self._cols is None:  # the faces' columns, gathered once per search
            self._cols = table.to(self.points.dtype).index_select(1, self._face)
        d2, outside = posed_face_sq_distance(self.points, sk.rotations.reshape(-1, 3, 3), sk.joints.reshape(-1, 3),
                                             self._flat, self._cols)
        return d2, self._face_seg, outside

    def _huber(self, d2, s):
        """The improved objective's hull term per centre: squared distance, linear beyond ``huber_m`` outside."""
        tau = self.config.huber_m
        if s.dtype != torch.bool:  # a signed distance
            return huber_square(s, tau)
        far = s & (d2 > tau * tau)
        root = torch.sqrt(torch.where(far, d2, torch.ones_like(d2)))
        return torch.where(far, tau * (2 * root - tau), d2)

    def __call__(self, poses: torch.Tensor, exact: bool = False) -> torch.Tensor:
        """The per-row objective ``(B,)``; ``exact`` makes the mesh dummy search every centre's triangle."""
        sk = self.body(poses)
        return self._loss(sk, *self._closest(sk, surfaces=self.config.objective != "axis", exact=exact))

    def final(self, poses: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The exact objective ``(B,)`` and the paper's D ``(B,)`` of final postures, from one search of the
        closest surfaces where the objective measures surfaces."""
        if self.config.objective == "axis":
            return self(poses, exact=True), self.paper_D(poses)
        sk = self.body(poses)
        d2, j, s = self._closest(sk, surfaces=True, exact=True)
        return self._loss(sk, d2, j, s), self._row_sum(self.weights[j] * d2)

    def _loss(self, sk, d2, j, s) -> torch.Tensor:
        if self.config.objective in ("paper", "axis"):
            return self._row_sum(self.weights[j] * d2) / self.count
        hull_term = self._row_sum(self.weights[j] * self._huber(d2, s)) / self.count
        return hull_term + self.config.containment_weight * self._containment(sk)

    def _containment(self, sk) -> torch.Tensor:
        """Mean squared distance (m^2) of dummy surface points outside the silhouettes, over cameras; beyond
        ``containment_huber_m`` (if not 0) a point's cost grows linearly (the Huber kernel, as :meth:`_huber`)."""
        u, v, depth = self._sample_pixels(sk) if self.linear_cameras else self._sample_pixels_reference(sk)
        b, c, p = u.shape
        h, w = self.maps_rows.shape[-2:]
        sizes = self.rigs.sizes.to(u.dtype)  # (B, C, 2)
        wi, hi = sizes[..., 0, None], sizes[..., 1, None]
        off_u = torch.relu(-u) + torch.relu(u - (wi - 1))
        off_v = torch.relu(-v) + torch.relu(v - (hi - 1))
        grid = torch.stack([u / (w - 1) * 2 - 1, v / (h - 1) * 2 - 1], -1).reshape(b * c, 1, p, 2)
        sampled = torch.nn.functional.grid_sample(self.maps_rows.reshape(b * c, 1, h, w), grid, mode="bilinear",
                                                  padding_mode="border", align_corners=True).reshape(b, c, p)
        px = sampled + torch.sqrt(off_u * off_u + off_v * off_v + 1e-12) * ((off_u > 0) | (off_v > 0))
        metres = px * depth.clamp_min(1e-3) / self.focal[..., None]
        tau = self.config.containment_huber_m
        cost = metres * metres if tau == 0 else huber_square(metres, tau)
        present = self.rigs.camera_mask[..., None].to(u.dtype)
        return (cost * present).sum((1, 2)) / (present.sum((1, 2)) * p).clamp_min(1)

    def _sample_pixels(self, sk):
        """Pixel coordinates ``u``, ``v`` and depth, each ``(B, C, P)``, of the dummy's surface samples in every
        camera without lens distortion: one ``3 x 3`` map per (row, camera, segment), ``K R_cam R_seg``, and
        its offset (:meth:`_sample_pixels_reference` is the general version, through :func:`project`)."""
        maps = torch.einsum("bcik,bjkl->bcjil", self.KR, sk.frames)  # (B, C, J, 3, 3)
        shift = torch.einsum("bcik,bjk->bcji", self.KR, sk.starts) + self.Kt[:, :, None]  # (B, C, J, 3)
        hom = torch.einsum("bcjil,jml->bcijm", maps, self.samples) + shift.transpose(2, 3)[..., None]
        hom = hom.reshape(*hom.shape[:3], -1)  # (B, C, 3, P): (u z, v z, z)
        depth = hom[:, :, 2]
        safe = safe_depth(depth)
        return hom[:, :, 0] / safe, hom[:, :, 1] / safe, depth

    def _sample_pixels_reference(self, sk):
        """:meth:`_sample_pixels` for any cameras: the samples posed in the world, then :func:`project`."""
        pts = torch.einsum("bjck,jmk->bjmc", sk.frames, self.samples) + sk.starts[:, :, None]
        uv, depth = project(pts.reshape(pts.shape[0], -1, 3), self.rigs)  # (B, C, P, 2), (B, C, P)
        return uv[..., 0], uv[..., 1], depth


def huber_square(x: torch.Tensor, tau: float) -> torch.Tensor:
    """``x^2`` up to ``tau``, then linear with the same value and slope: ``tau (2 x - tau)`` (elementwise)."""
    return torch.where(x > tau, tau * (2 * x - tau), x * x)


def _detached(sk):
    if isinstance(sk, MeshSkeleton):
        return MeshSkeleton(sk.joints.detach(), sk.rotations.detach(), sk.ends.detach())
    return Skeleton(sk.starts.detach(), sk.ends.detach(), sk.frames.detach())


def axis_radii(body) -> torch.Tensor:
    """``(J,)`` the radius subtracted from axis distances by the axis variant: the segments' radii (the simple
    dummy's trunk: its mean half width), the mesh dummy's mean vertex distance from each axis."""
    if isinstance(body, MeshDummy):
        return body.axis_radii
    radii = body.radii.clone()
    half_depth, half_width, _ = body.trunk
    radii[0] = 0.5 * (half_depth + half_width)
    return radii


def assigned_sdf(body: SimpleDummy, sk: Skeleton, points: torch.Tensor, j: torch.Tensor) -> torch.Tensor:
    """Signed distance ``(B, N)`` of each point to one given segment ``j`` ``(B, N)`` (equal to
    ``segment_sdf(...).gather(-1, j)``, computed for that segment only)."""
    local = to_local(points, sk)  # (B, N, J, 3)
    return assigned_sdf_local(body, local.gather(2, j[..., None, None].expand(*j.shape, 1, 3))[:, :, 0], j)


def _axis_distance_rows(sk: Skeleton, points: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
    """Distance ``(P, J)`` of flat points ``(P, 3)`` with skeleton rows ``(P,)`` to every segment's axis."""
    start, end = sk.starts[rows], sk.ends[rows]  # (P, J, 3)
    seg = end - start
    rel = points[:, None] - start
    t = ((rel * seg).sum(-1) / (seg * seg).sum(-1).clamp_min(1e-18)).clamp(0.0, 1.0)
    return safe_norm(rel - t[..., None] * seg)


def assigned_axis_distance(sk: Skeleton, points: torch.Tensor, rows: torch.Tensor, j: torch.Tensor) -> torch.Tensor:
    """Distance ``(P,)`` of flat points ``(P, 3)`` (skeleton rows ``(P,)``) to the axis of one segment ``j`` ``(P,)``."""
    start, end = sk.starts[rows, j], sk.ends[rows, j]
    seg = end - start
    rel = points - start
    t = ((rel * seg).sum(-1) / (seg * seg).sum(-1).clamp_min(1e-18)).clamp(0.0, 1.0)
    return safe_norm(rel - t[..., None] * seg)


def _cast(rigs: RigBatch, dtype) -> RigBatch:
    return RigBatch(rigs.K.to(dtype), rigs.R.to(dtype), rigs.t.to(dtype), rigs.dist.to(dtype), rigs.sizes,
                    rigs.camera_mask, rigs.names)


@contextmanager
def deterministic():
    """Run with PyTorch's deterministic kernels, restoring the caller's setting afterwards.

    With two threads the default CPU kernels of the per-row sums and of the gathers' backward
    accumulate in a run-dependent order; the tracker amplifies those last-bit differences into
    different postures, so fits always run deterministically (tested across processes).
    """
    before, warn_only = torch.are_deterministic_algorithms_enabled(), torch.is_deterministic_algorithms_warn_only_enabled()
    torch.use_deterministic_algorithms(True)
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(before, warn_only=warn_only)


def fit(body: SimpleDummy, init: torch.Tensor, targets: FitTargets, config: FitConfig = FitConfig(),
        first: bool = False) -> FitResult:
    """Fit ``B`` rows at once with Adam (see :func:`_fit`); deterministic (:func:`deterministic`)."""
    with deterministic():
        return _fit(body, init, targets, config, first)


def _fit(body: SimpleDummy, init: torch.Tensor, targets: FitTargets, config: FitConfig, first: bool) -> FitResult:
    """Fit ``B`` rows at once with Adam.

    Args:
        init: ``(B, 32)`` starting postures.
        targets: the rows' hulls (and silhouettes for the improved objective).
        first: a start far from the answer (the first frame): a coarse stage at ``lr_first``
            up to ``max_iterations_first`` steps, then the tracking stage.

    Returns:
        :class:`FitResult` with each row's best posture.
    """
    config = config.resolved(name_of(body))
    objective = Objective(body, targets, config)
    poses = body.clamp(init.to(torch.float64)).to(config.dtype)
    iterations = torch.zeros(poses.shape[0], dtype=torch.long)
    stages = []
    if first:
        # the coarse stage uses the hull term alone: from the standing posture the
        # silhouette-containment term would pin limbs inside the nearest silhouette. It is the paper's
        # objective, with the paper objective's segment weights unless weights were given (the mesh dummy's
        # MESH_PAPER_TRACKING); its step, stopping rule and eps stay those of the objective fitted
        coarse = Objective(body, targets, config if config.objective != "improved" else replace(config, objective="paper"))
        coarse.search_every = MESH_FIRST_SEARCH_EVERY
        stages.append((coarse, config.lr_first, config.max_iterations_first))
    stages.append((objective, config.lr, config.max_iterations))
    for stage_objective, lr, cap in stages:
        poses, steps = _adam(body, stage_objective, poses, targets.counts > 0, lr, cap, config)
        iterations += steps
    with torch.no_grad():
        final_loss, D = objective.final(poses)
    return FitResult(poses.to(torch.float64), D.to(torch.float64), iterations, final_loss.to(torch.float64))


def _adam(body, objective, start, active, lr, cap, config):
    """One Adam stage with per-row stopping; returns each row's best posture and its step count.

    A row stops once its objective has not fallen below ``(1 - rel_tol)`` times its best
    value for ``patience`` consecutive steps; stopped rows keep their best posture, and the
    objective is only evaluated for the rows still running (a batch costs the sum of its
    rows' steps, not its rows times the slowest row's).
    """
    dt = config.dtype
    params = start.clone().requires_grad_(True)
    opt = torch.optim.Adam([params], lr=lr, eps=config.adam_eps)
    # (a constant step needs no scheduler: it would multiply the step by exactly 1 at every step)
    schedule = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=config.lr_decay) if config.lr_decay != 1 else None
    lower, upper = body.lower_limits.to(dt), body.upper_limits.to(dt)
    rows = params.shape[0]
    active = active.clone()
    best = torch.full((rows,), float("inf"), dtype=dt)
    best_params = start.clone()
    stall = torch.zeros(rows, dtype=torch.long)
    steps = torch.zeros(rows, dtype=torch.long)
    evaluated, running = None, objective
    for _ in range(cap):
        opt.zero_grad(set_to_none=True)
        idx = active.nonzero()[:, 0]
        if evaluated is None or not torch.equal(idx, evaluated):  # the running rows changed (they only ever stop)
            if len(idx) == rows:
                running = objective
            elif evaluated is None:
                running = objective.subset(idx)
            else:  # from the objective that ran last, so its per-centre state (the mesh's triangles) carries on
                running = running.subset(torch.searchsorted(evaluated, idx))
            evaluated = idx
        everyone = len(idx) == rows
        loss = running(params if everyone else params[idx])  # (R,)
        if everyone:
            current = loss.detach()
        else:
            current = torch.full((rows,), float("inf"), dtype=dt)
            current[idx] = loss.detach()
        lower_than_best = active & (current < best)
        best_params = torch.where(lower_than_best[:, None], params.detach(), best_params)
        significant = current < best * (1 - config.rel_tol)
        best = torch.where(lower_than_best, current, best)
        stall = torch.where(significant, torch.zeros_like(stall), stall + 1)
        active &= stall < config.patience
        if not bool(active.any()):
            break
        (loss * (active if everyone else active[idx])).sum().backward()
        opt.step()
        if schedule is not None:
            schedule.step()
        with torch.no_grad():
            clamped = torch.maximum(torch.minimum(params, upper), lower)
            params.copy_(torch.where(active[:, None], clamped, best_params))
        steps += active
    return best_params, steps


def fit_candidates(body: SimpleDummy, starts: torch.Tensor, targets: FitTargets, config: FitConfig = FitConfig(),
                   first: bool = False) -> FitResult:
    """Fit every row from ``K`` starts ``(K, B, 32)`` in one batch and keep, per row, the lowest objective.

    ``iterations`` counts the steps of all of a row's candidates (its cost).
    """
    k, b = starts.shape[:2]
    if k == 1:
        return fit(body, starts[0], targets, config, first=first)
    result = fit(body, starts.reshape(k * b, -1), repeat_targets(targets, k), config, first=first)
    best = result.loss.reshape(k, b).argmin(0)  # (B,)
    rows = best * b + torch.arange(b)
    return FitResult(result.poses[rows], result.objective_D[rows], result.iterations.reshape(k, b).sum(0),
                     result.loss[rows])


def repeat_targets(targets: FitTargets, k: int) -> FitTargets:
    """The targets of ``B`` rows repeated ``k`` times (rows ``i * B + b``)."""
    view = None if targets.view is None else targets.view.repeat(k)
    return FitTargets(targets.points.repeat(k, 1, 1), targets.valid.repeat(k, 1), targets.distance_maps, view,
                      targets.rigs)


def _candidates(body: SimpleDummy, start: torch.Tensor, previous, before, config: FitConfig) -> torch.Tensor:
    """The ``(K, B, 32)`` starts of one frame's fit: ``start``, with ``predict`` the constant-velocity
    prediction from the two previous results, and for the mesh dummy's first frame ``start`` with bent elbows."""
    out = [start]
    if previous is not None and before is not None and config.resolved(name_of(body)).predict:
        out.append(body.clamp(2 * previous - before))
    if previous is None and isinstance(body, MeshDummy):
        # from straight arms the mesh dummy's forearms can fold two ways (the upper arm's twist turns the
        # elbow's plane), so the first frame is also fitted from the standing posture with bent elbows
        bent = start.clone()
        bent[:, list(MESH_FIRST_ELBOWS)] = MESH_FIRST_ELBOW_FLEX
        out.append(body.clamp(bent))
    return torch.stack(out)


def hull_centroid(targets: FitTargets) -> torch.Tensor:
    """``(B, 3)`` centroid of each row's boundary centres."""
    w = targets.valid.to(torch.float64)
    return (targets.points * w[..., None]).sum(1) / w.sum(1, keepdim=True).clamp_min(1)


def initial_posture(body: SimpleDummy, targets: FitTargets, heading) -> torch.Tensor:
    """The standard standing posture at each hull's centroid, facing ``heading`` (radians; one for every row,
    or a ``(B,)`` tensor, one per row): ``(B, 32)``.

    The standing dummy's own boundary-like centroid (its surface samples' mean) is
    placed on the hull's centroid.
    """
    centre = hull_centroid(targets)
    headings = heading.tolist() if isinstance(heading, torch.Tensor) else [float(heading)] * centre.shape[0]
    samples = surface_samples(body, 48)
    placed = {}
    for h in dict.fromkeys(headings):
        stand = body.standing_pose(heading=h)[None]
        sk = body(stand)
        pts = torch.einsum("bjck,jmk->bjmc", sk.frames, samples) + sk.starts[:, :, None]
        placed[h] = (stand, pts.reshape(-1, 3).mean(0))
    stand = torch.cat([placed[h][0] for h in headings])
    own = torch.stack([placed[h][1] for h in headings])
    poses = stand.clone()
    poses[:, 0:3] = poses[:, 0:3] + (centre - own)
    return poses


@dataclass
class CaptureResult:
    """Motion capture of ``T`` frames for ``B`` rows (NaN postures and D, 0 iterations, for the frames a row
    does not have: see :func:`capture`)."""

    poses: torch.Tensor  # (T, B, 32)
    starts: torch.Tensor  # (T, B, 32): the posture each frame's fit started from
    objective_D: torch.Tensor  # (T, B)
    iterations: torch.Tensor  # (T, B)
    fit_ms: list[float] = field(default_factory=list)  # (T,) wall time of each frame's batched fit


def capture(body: SimpleDummy, frames, heading, config: FitConfig = FitConfig(), progress=None,
            previous: torch.Tensor | None = None, before: torch.Tensor | None = None) -> CaptureResult:
    """Track a sequence: ``frames`` yields the :class:`FitTargets` of frames 0, 1, ... (rows aligned).

    The rows may be sequences of different lengths (several motions in one batch): a frame is then yielded as
    ``(rows, targets)``, the ascending indices ``(R,)`` of the rows it holds, each among the rows of the frame
    before, and their targets. With the paper's and the axis objective a row's fit does not depend on the
    other rows of its batch: it is the same, to the last bit, as when fitted alone (tested; the sweeps batch
    motions on it). With the improved objective it may differ in the last bits.

    Args:
        frames: an iterable of per-frame targets (built from that frame's hulls and silhouettes only); the
            first frame holds every row unless ``previous`` is given.
        heading: the subject's initial heading (radians), the one prior the paper allows; a ``(B,)`` tensor
            gives one per row.
        progress: optional callable ``(frame_index, result: FitResult, fit_ms) -> None`` run after each
            frame (the command line writes each frame's result as soon as it exists); ``result`` holds the
            frame's rows only.
        previous: ``(B, 32)`` fitted postures of the frame before the first one yielded, to continue an
            interrupted capture; None starts from the standing posture (frame 0).
        before: the fitted postures of the frame before ``previous`` (for ``config.predict``).
    """
    poses, starts, Ds, its, ms = [], [], [], [], []
    held = None if previous is None else torch.arange(previous.shape[0])  # the rows of the frame before
    for t, item in enumerate(frames):
        rows, targets = item if isinstance(item, tuple) else (None, item)
        if rows is None:
            rows = held if held is not None else torch.arange(targets.valid.shape[0])
        rows = torch.as_tensor(rows, dtype=torch.long)
        _check_rows(rows, held, targets.valid.shape[0])
        if previous is None:
            start = initial_posture(body, targets, heading[rows] if isinstance(heading, torch.Tensor) else heading)
            last = earlier = None
        else:
            last, earlier = previous[rows], None if before is None else before[rows]
            start = last
        t0 = time.perf_counter()
        result = fit_candidates(body, _candidates(body, start, last, earlier, config), targets, config,
                                first=last is None)
        ms.append(1000 * (time.perf_counter() - t0))
        size = len(rows) if previous is None else previous.shape[0]
        frame = {}
        for key, value in (("poses", result.poses), ("start", start), ("D", result.objective_D),
                           ("iterations", result.iterations)):
            frame[key] = torch.full((size,) + value.shape[1:], 0 if key == "iterations" else float("nan"),
                                    dtype=value.dtype).index_copy_(0, rows, value)
        starts.append(frame["start"])
        poses.append(frame["poses"])
        Ds.append(frame["D"])
        its.append(frame["iterations"])
        before, previous, held = previous, frame["poses"], rows
        if progress is not None:
            progress(t, result, ms[-1])
    if not poses:
        raise TorchcapError("capture got no frames")
    return CaptureResult(torch.stack(poses), torch.stack(starts), torch.stack(Ds), torch.stack(its), ms)


def _check_rows(rows: torch.Tensor, held: torch.Tensor | None, n_targets: int) -> None:
    """The rows ``(R,)`` of a frame of :func:`capture`: one per target row, ascending, all of the first frame's,
    and among the rows ``held`` by the frame before."""
    if len(rows) != n_targets:
        raise TorchcapError(f"a frame names {len(rows)} rows for {n_targets} rows of targets")
    if held is None and not torch.equal(rows, torch.arange(n_targets)):
        raise TorchcapError("the first frame of a capture must hold every row")
    if len(rows) and (bool((rows.diff() <= 0).any()) or held is not None and not bool(torch.isin(rows, held).all())):
        raise TorchcapError("a frame's rows must be ascending and among the rows of the frame before")
