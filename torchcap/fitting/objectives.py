"""The fit's objectives: one object per objective, and what it evaluates for one frame.

Per fit row, over the row's boundary-voxel centres ``C_i``:

* ``"paper"`` (section 3.4): each centre is assigned to the segment whose *surface* is closest, reassigned
  as the body's :class:`~torchcap.bodies.base.HullDistance` does it, and
  ``D = sum_j w_j sum_{C_i in S_j} d_j(C_i)^2``.
* ``"axis"``: the simpler variant the paper compared against: distances to the segment *axes* (the
  segments' radii subtracted, so a perfect fit still scores near zero) decide both the assignment and the
  distance.
* ``"improved"``: what the visual hull guarantees. The true body lies inside every silhouette cone, so
  points sampled on the fitted dummy's surface pay their squared distance (in metres at their depth) to the
  silhouette in every camera (linearly beyond ``containment_huber_m``); and since bulges and phantoms only
  ever add volume *outside* the body, the hull term is the paper's with a Huber kernel (``huber_m``) for
  centres outside the dummy, so far-away excess volume cannot drag it.

The fit minimises the per-row mean of the objective (the step does not depend on the hull size), by Adam or by
Levenberg-Marquardt on its residuals (:meth:`FrameLoss.normal`, :mod:`torchcap.fitting.lm`); the reported ``D`` is
the paper's sum.

An objective is an :class:`Objective` (what it needs, how it batches, its cost and defaults) whose
:attr:`~Objective.loss` class evaluates it for one frame's targets (a :class:`FrameLoss`). A new objective
is a subclass of both plus one :func:`register` call; nothing else in the package names objectives.
"""

from __future__ import annotations

import copy
from typing import ClassVar

import torch

from torchcap.bodies.base import Closest, detached, huber_square
from torchcap.bodies.frames import safe_norm
from torchcap.errors import TorchcapError
from torchcap.fitting import presets
from torchcap.fitting.lm import Normal, huber_weight, point_twists, segment_sums


class FrameLoss:
    """An objective for the fixed targets of one frame: ``loss(poses (B, P)) -> (B,)``, one value per row.

    Subclasses implement :meth:`_closest` (which distances the objective measures) and may extend
    :meth:`_loss`; the paper's D is always measured to the surfaces.
    """

    measures_surfaces: ClassVar[bool] = True
    """Whether :meth:`_closest` is the surface distance (then the final D needs no second search)."""

    def __init__(self, body, targets, config):
        self.body, self.config, self.targets = body, config, targets
        dt = config.dtype
        # the rows' centres, flat (no padding): rows of different hull sizes cost what they hold
        self.rows = targets.valid.nonzero()[:, 0]  # (P,)
        self.points = targets.points[targets.valid].to(dt)  # (P, 3)
        self.n_rows = targets.valid.shape[0]
        self.count = targets.counts.clamp_min(1).to(dt)
        # ... and padded, for the local coordinates in every segment (one product per row)
        homog = torch.cat([targets.points, torch.ones_like(targets.points[..., :1])], -1).to(dt)  # (B, N, 4)
        slots = targets.valid.reshape(-1).nonzero()[:, 0]  # (P,)
        self.surface = body.hull_distance(self.points, self.rows, homog, slots)
        n_seg = body.n_segments
        weights = (1.0,) * n_seg if config.weights is None else config.weights
        if len(weights) != n_seg:
            raise TorchcapError(f"weights must be {n_seg} positive numbers, one per segment of the body, "
                                f"got {len(weights)}")
        self.weights = torch.tensor(weights, dtype=dt)

    def subset(self, rows: torch.Tensor) -> FrameLoss:
        """The same objective for some of its rows ``(R,)`` (ascending) only; per-centre state carries on."""
        out = type(self)(self.body, self.targets.select(rows), self.config)
        self.surface.carry_to(out.surface, torch.isin(self.rows, rows))
        return out

    def with_body(self, body) -> FrameLoss:
        """This frame's objective for ``body``, another shape of its body (a step of the shape estimate: the
        targets and per-centre set-up are kept, every dimension-dependent part follows ``body``)."""
        out = copy.copy(self)
        out.body, out.surface = body, self.surface.with_body(body)
        return out

    def paper_D(self, poses: torch.Tensor) -> torch.Tensor:
        """The paper's D ``(B,)``: weighted squared distance of each centre to its closest segment surface."""
        closest = self.surface.closest(self.body(poses), exact=True)
        return self._row_sum(self.weights[closest.segment] * closest.sq_distance)

    def _row_sum(self, values: torch.Tensor) -> torch.Tensor:
        """Per-row sums ``(B,)`` of per-centre values ``(P,)``."""
        return values.new_zeros(self.n_rows).index_add(0, self.rows, values)

    def _closest(self, skeleton, exact: bool) -> Closest:
        return self.surface.closest(skeleton, exact)

    def _loss(self, skeleton, closest: Closest) -> torch.Tensor:
        return self._row_sum(self.weights[closest.segment] * closest.sq_distance) / self.count

    def __call__(self, poses: torch.Tensor, exact: bool = False) -> torch.Tensor:
        """The per-row objective ``(B,)``; ``exact`` takes no shortcut of a stateful surface distance."""
        skeleton = self.body(poses)
        return self._loss(skeleton, self._closest(skeleton, exact))

    def normal(self, poses: torch.Tensor) -> Normal:
        """The objective at ``poses`` ``(B, P)`` and its Gauss-Newton system per segment (:mod:`torchcap.fitting.lm`),
        without gradients."""
        closest, twist = self.surface.linearised(self.body(poses))
        return self._hull_normal(closest, twist, 0.0)

    def _hull_normal(self, closest: Closest, twist: torch.Tensor, tau: float) -> Normal:
        """The hull term's :class:`Normal`: each centre's signed distance to its segment, squared (Huber beyond
        ``tau`` outside, if not 0), weighted by its segment's weight over its row's count."""
        signed = closest.signed
        assert signed is not None, "a linearised hull distance carries signed distances"
        n_seg = self.body.n_segments
        alpha = self.weights[closest.segment] / self.count[self.rows]
        cost = signed * signed if tau == 0 else huber_square(signed, tau)
        hessian, gradient = segment_sums(self.rows * n_seg + closest.segment, self.n_rows * n_seg,
                                         alpha * huber_weight(signed, tau), signed, twist)
        return Normal(self._row_sum(alpha * cost), hessian.reshape(self.n_rows, n_seg, 6, 6),
                      gradient.reshape(self.n_rows, n_seg, 6))

    def final(self, poses: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The exact objective ``(B,)`` and the paper's D ``(B,)`` of final postures, from one search of the
        closest surfaces where the objective measures surfaces."""
        if not self.measures_surfaces:
            return self(poses, exact=True), self.paper_D(poses)
        skeleton = self.body(poses)
        closest = self.surface.closest(skeleton, exact=True)
        return self._loss(skeleton, closest), self._row_sum(self.weights[closest.segment] * closest.sq_distance)


class PaperLoss(FrameLoss):
    """Section 3.4's D per centre, as a per-row mean."""


class AxisLoss(FrameLoss):
    """Distances to the segments' axes less their radii decide the assignment and the distance."""

    measures_surfaces = False

    def __init__(self, body, targets, config):
        super().__init__(body, targets, config)
        self.radii = body.axis_radii.to(config.dtype)

    def with_body(self, body) -> AxisLoss:
        out = super().with_body(body)
        assert isinstance(out, AxisLoss)
        out.radii = body.axis_radii.to(self.config.dtype)
        return out

    def _closest(self, skeleton, exact: bool) -> Closest:
        with torch.no_grad():
            j = (axis_distance_rows(detached(skeleton), self.points, self.rows) - self.radii).abs().argmin(-1)
        d = (assigned_axis_distance(skeleton, self.points, self.rows, j) - self.radii[j]).abs()
        return Closest(d * d, j)

    def normal(self, poses: torch.Tensor) -> Normal:
        raise TorchcapError("the axis objective has no Gauss-Newton form: fit it with optimiser = \"adam\"")


class ImprovedLoss(FrameLoss):
    """The paper's hull term with a Huber kernel outside the body, plus silhouette containment."""

    def __init__(self, body, targets, config):
        super().__init__(body, targets, config)
        if targets.distance_maps is None:
            raise TorchcapError("the improved objective needs the silhouettes and cameras of every fit row")
        dt = config.dtype
        self.samples = body.surface_samples(config.samples_per_segment).to(dt)  # (J, M, 3)
        rows = targets.view
        self.rigs = _cast(targets.rigs.index(rows), dt)
        self.maps_rows = targets.distance_maps[rows].to(dt)  # (B, C, H, W)
        self.focal = self.rigs.K[..., 0, 0].to(dt)  # (B, C)
        # without lens distortion a sample's pixel is linear in it: K (R_cam (R_seg s + t_seg) + t_cam)
        self.linear_cameras = not self.rigs.has_distortion
        self.KR = self.rigs.K @ self.rigs.R  # (B, C, 3, 3)
        self.Kt = (self.rigs.K @ self.rigs.t[..., None])[..., 0]  # (B, C, 3)

    def with_body(self, body) -> ImprovedLoss:
        out = super().with_body(body)
        assert isinstance(out, ImprovedLoss)
        out.samples = body.surface_samples(self.config.samples_per_segment).to(self.config.dtype)
        return out

    def _loss(self, skeleton, closest: Closest) -> torch.Tensor:
        hull_term = self._row_sum(self.weights[closest.segment] * closest.huber(self.config.huber_m)) / self.count
        return hull_term + self.config.containment_weight * self._containment(skeleton)

    def normal(self, poses: torch.Tensor) -> Normal:
        skeleton = self.body(poses)
        closest, twist = self.surface.linearised(skeleton)
        return self._hull_normal(closest, twist, self.config.huber_m) + self._containment_normal(skeleton)

    def _containment_normal(self, sk) -> Normal:
        """:meth:`_containment` as a :class:`Normal`: each (camera, sample) residual is the sample's distance
        outside the silhouette in metres, its derivative from autograd on the sample's own copy per camera."""
        j, m = self.samples.shape[:2]
        world = torch.einsum("bjck,jmk->bjmc", sk.frames, self.samples) + sk.starts[:, :, None]  # (B, J, M, 3)
        b, c = self.rigs.R.shape[:2]
        with torch.enable_grad():
            points = world[:, None].expand(b, c, j, m, 3).clone().requires_grad_(True)
            u, v, depth = self._each_camera_pixels(points.reshape(b, c, j * m, 3))
            metres = self._outside_metres(u, v, depth)  # (B, C, J M)
            (gradient,) = torch.autograd.grad(metres.sum(), points)
        metres = metres.detach().reshape(b, c, j, m)
        tau = self.config.containment_huber_m
        cost = metres * metres if tau == 0 else huber_square(metres, tau)
        present = self.rigs.camera_mask.to(metres.dtype)  # (B, C)
        scale = self.config.containment_weight / (present.sum(1) * j * m).clamp_min(1)  # (B,)
        weight = (present * scale[:, None])[:, :, None, None] * huber_weight(metres, tau)  # (B, C, J, M)
        twist = point_twists(points.detach(), gradient)  # (B, C, J, M, 6)
        hessian = torch.einsum("bcjm,bcjmk,bcjml->bjkl", weight, twist, twist)
        grad = torch.einsum("bcjm,bcjmk->bjk", weight * metres, twist)
        loss = (cost * present[:, :, None, None]).sum((1, 2, 3)) * scale
        return Normal(loss, hessian, grad)

    def _each_camera_pixels(self, points: torch.Tensor):
        """``u``, ``v`` and depth ``(B, C, P)`` of world points given per camera ``(B, C, P, 3)`` (any lens)."""
        from torchcap.cameras.projection import distort, perspective, pixel_coordinates

        cam = torch.einsum("bcik,bcpk->bcpi", self.rigs.R, points) + self.rigs.t[:, :, None, :]
        xy = perspective(cam)
        if self.rigs.has_distortion:
            xy = distort(xy, self.rigs.dist, self.rigs.fisheye)
        u, v = pixel_coordinates(xy, self.rigs.K)
        return u, v, cam[..., 2]

    def _containment(self, sk) -> torch.Tensor:
        """Mean squared distance (m^2) of dummy surface points outside the silhouettes, over cameras; beyond
        ``containment_huber_m`` (if not 0) a point's cost grows linearly; ``containment_band_px`` pixels outside
        are tolerated."""
        u, v, depth = self._sample_pixels(sk) if self.linear_cameras else self._sample_pixels_reference(sk)
        p = u.shape[2]
        metres = self._outside_metres(u, v, depth)
        tau = self.config.containment_huber_m
        cost = metres * metres if tau == 0 else huber_square(metres, tau)
        present = self.rigs.camera_mask[..., None].to(u.dtype)
        return (cost * present).sum((1, 2)) / (present.sum((1, 2)) * p).clamp_min(1)

    def _outside_metres(self, u: torch.Tensor, v: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        """``(B, C, P)`` how far outside each camera's silhouette (less the band) points at pixels ``u``, ``v``
        and ``depth`` ``(B, C, P)`` lie, in metres at their depth."""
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
        band = self.config.containment_band_px
        if band:
            px = torch.relu(px - band)
        return px * depth.clamp_min(1e-3) / self.focal[..., None]

    def _sample_pixels(self, sk):
        """Pixel coordinates ``u``, ``v`` and depth, each ``(B, C, P)``, of the dummy's surface samples in every
        camera without lens distortion: one ``3 x 3`` map per (row, camera, segment), ``K R_cam R_seg``, and
        its offset (:meth:`_sample_pixels_reference`, through :func:`torchcap.cameras.project`, is the
        general version and the reference)."""
        from torchcap.cameras import safe_depth

        maps = torch.einsum("bcik,bjkl->bcjil", self.KR, sk.frames)  # (B, C, J, 3, 3)
        shift = torch.einsum("bcik,bjk->bcji", self.KR, sk.starts) + self.Kt[:, :, None]  # (B, C, J, 3)
        hom = torch.einsum("bcjil,jml->bcijm", maps, self.samples) + shift.transpose(2, 3)[..., None]
        hom = hom.reshape(*hom.shape[:3], -1)  # (B, C, 3, P): (u z, v z, z)
        depth = hom[:, :, 2]
        safe = safe_depth(depth)
        return hom[:, :, 0] / safe, hom[:, :, 1] / safe, depth

    def _sample_pixels_reference(self, sk):
        """:meth:`_sample_pixels` for any cameras: the samples posed in the world, then :func:`project`."""
        from torchcap.cameras import project

        pts = torch.einsum("bjck,jmk->bjmc", sk.frames, self.samples) + sk.starts[:, :, None]
        uv, depth = project(pts.reshape(pts.shape[0], -1, 3), self.rigs)  # (B, C, P, 2), (B, C, P)
        return uv[..., 0], uv[..., 1], depth


def _cast(rigs, dtype):
    """A :class:`~torchcap.cameras.RigBatch` with its geometry in ``dtype`` (the fit's working precision)."""
    return type(rigs)(rigs.K.to(dtype), rigs.R.to(dtype), rigs.t.to(dtype), rigs.dist.to(dtype), rigs.sizes,
                      rigs.camera_mask, rigs.names, rigs.fisheye)


def axis_distance_rows(sk, points: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
    """Distance ``(P, J)`` of flat points ``(P, 3)`` with skeleton rows ``(P,)`` to every segment's axis."""
    start, end = sk.starts[rows], sk.ends[rows]  # (P, J, 3)
    seg = end - start
    rel = points[:, None] - start
    t = ((rel * seg).sum(-1) / (seg * seg).sum(-1).clamp_min(1e-18)).clamp(0.0, 1.0)
    return safe_norm(rel - t[..., None] * seg)


def assigned_axis_distance(sk, points: torch.Tensor, rows: torch.Tensor, j: torch.Tensor) -> torch.Tensor:
    """Distance ``(P,)`` of flat points ``(P, 3)`` (skeleton rows ``(P,)``) to the axis of one segment
    ``j`` ``(P,)``."""
    start, end = sk.starts[rows, j], sk.ends[rows, j]
    seg = end - start
    rel = points - start
    t = ((rel * seg).sum(-1) / (seg * seg).sum(-1).clamp_min(1e-18)).clamp(0.0, 1.0)
    return safe_norm(rel - t[..., None] * seg)


# --- the objectives ---------------------------------------------------------------------------------


class Objective:
    """What one objective is, besides its per-frame evaluation (:attr:`loss`)."""

    name: ClassVar[str]
    loss: ClassVar[type[FrameLoss]]
    needs_silhouettes: ClassVar[bool] = False
    """Its targets carry each row's silhouette distance maps and cameras (:func:`torchcap.fitting.make_targets`)."""
    batch_independent: ClassVar[bool] = True
    """A row's fit is the same, to the last bit, whatever rows share its batch (tested), so sweeps may batch
    the rows of several motions together."""
    coarse: ClassVar[str | None] = None
    """The objective of a first frame's coarse stage from the standing posture (None: this one)."""
    defaults: ClassVar[dict] = {}
    """Default settings where :data:`torchcap.fitting.presets.PRESETS` has no row for this objective."""
    cost: ClassVar[float] = 1.0
    """Relative cost where the presets have none."""

    def settings(self, body: str, tracking: str = "hypotheses") -> dict:
        """Its default FitConfig settings on ``body`` with ``tracking`` (:func:`torchcap.fitting.presets.settings`)."""
        return presets.settings(body, self.name, self.defaults, tracking)

    def relative_cost(self, body: str) -> float:
        return presets.relative_cost(body, self.name, self.cost)


class Paper(Objective):
    name, loss = "paper", PaperLoss


class Axis(Objective):
    name, loss = "axis", AxisLoss


class Improved(Objective):
    name, loss = "improved", ImprovedLoss
    needs_silhouettes = True
    # its silhouette term's gradient comes out of matrix products whose sums round differently per batch size
    batch_independent = False
    # from the standing posture the containment term would pin limbs inside the nearest silhouette
    coarse = "paper"


_REGISTRY: dict[str, Objective] = {}


def register(objective: Objective) -> Objective:
    """Make an objective available by its name (configs, commands, :func:`get`)."""
    if objective.name in _REGISTRY:
        raise TorchcapError(f"an objective named {objective.name!r} is already registered")
    _REGISTRY[objective.name] = objective
    return objective


def unregister(name: str) -> None:
    _REGISTRY.pop(name, None)


def names() -> tuple[str, ...]:
    """The registered objectives' names."""
    return tuple(_REGISTRY)


def get(name: str) -> Objective:
    """An objective by name; an unknown name is an error that lists the known ones."""
    if name not in _REGISTRY:
        raise TorchcapError(f"objective must be one of {', '.join(_REGISTRY)}, got {name!r}")
    return _REGISTRY[name]


for _objective in (Paper(), Axis(), Improved()):
    register(_objective)


def frame_loss(body, targets, config) -> FrameLoss:
    """``config.objective``'s :class:`FrameLoss` for one frame's targets (``config`` resolved for ``body``)."""
    config = config.resolved(body.name)
    return get(config.objective).loss(body, targets, config)
