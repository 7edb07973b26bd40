"""The body interface: what every dummy implements, and all that the rest of torchcap asks of one.

A body is an articulated model of ``J`` rigid segments driven by ``P`` posture parameters. Everything
above the bodies (rendering a sweep, carving, fitting, metrics, reports, the command line) calls these
members only, never "which body are you?". A new body is a subclass in a module of its own plus one
:func:`torchcap.bodies.register` line (a test does it with a toy body in ``tests/test_bodies.py``).

What a subclass implements (abstract below):

* layout: :attr:`name`, :attr:`segment_names`, :meth:`parameter_names`, :attr:`lower_limits` and
  :attr:`upper_limits` (``(P,)``, the box the optimiser projects onto), :meth:`standing_pose`;
* kinematics: :meth:`forward` (``body(poses)``) returning a skeleton, a dataclass of tensors with at least
  ``starts`` and ``ends`` ``(B, J, 3)`` (each segment's axis, metres) and ``frames`` ``(B, J, 3, 3)`` (local
  coordinates ``frames^T (x - starts)``: the frame :meth:`surface_samples` are written in);
* what a camera sees and what is true: :meth:`render` (binary silhouettes), :meth:`true_volume`;
* built-in motions: :meth:`motion_names`, :meth:`motion`;
* the fit's view of the surface: :meth:`hull_distance` (distances from hull centres to the posed
  surface, :class:`HullDistance`), :meth:`surface_samples`, :attr:`axis_radii`;
* error measures: :attr:`error_columns` (result columns, the paper's measure :attr:`error_column` among
  them) and :meth:`errors`.

The rest have defaults that a body may override: :meth:`clamp`, :meth:`part_errors` and
:meth:`posture_error` (the paper's section 4.2 measures over segment axes), :meth:`first_frame_starts`,
:attr:`limbs` (the alternative limb configurations the tracker tries, :class:`Limb`), :meth:`heading`,
:meth:`posed_mesh`, :meth:`lowest_point`, and :attr:`chain` (recorded clips are retargeted through it; a body
without one takes built-in motions only).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, ClassVar, Self

import torch

if TYPE_CHECKING:
    from torchcap.bodies.shape import ShapeLayout


@dataclass(frozen=True)
class Limb:
    """A chain of segments whose folding a hull can leave ambiguous, and the configurations a tracker tries.

    Attributes:
        name: e.g. ``"right arm"``.
        segments: indices of its segments (their surface tells whether the limb is lost).
        parameters: indices of the posture parameters that place it.
        configurations: ``(K, len(parameters))`` alternative values of those parameters (forward and back,
            bent and straight, abducted or not), each a start the tracker fits from.
    """

    name: str
    segments: tuple[int, ...]
    parameters: tuple[int, ...]
    configurations: torch.Tensor

    def apply(self, poses: torch.Tensor) -> torch.Tensor:
        """``(B, P)`` postures to ``(K, B, P)``: each with the limb in each configuration, the rest kept."""
        out = poses[None].repeat(len(self.configurations), 1, 1)
        out[:, :, list(self.parameters)] = self.configurations.to(poses.dtype)[:, None]
        return out


@dataclass
class Closest:
    """Each hull centre's distance to the segment it is assigned to (``P`` centres, flat over the rows).

    Attributes:
        sq_distance: ``(P,)`` squared distance (m^2) to the assigned segment's surface.
        segment: ``(P,)`` long, the assigned segment (the paper's ``S_j``).
        signed: ``(P,)`` signed distance (m, positive outside), where the body computes one; else None.
        outside: ``(P,)`` booleans, centre outside the surface, where the body gives a flag instead.
    """

    sq_distance: torch.Tensor
    segment: torch.Tensor
    signed: torch.Tensor | None = None
    outside: torch.Tensor | None = None

    def huber(self, tau: float) -> torch.Tensor:
        """``(P,)`` squared distance, linear beyond ``tau`` (m) for centres outside the body (:func:`huber_square`)."""
        if self.signed is not None:
            return huber_square(self.signed, tau)
        assert self.outside is not None, "a Closest carries either signed distances or outside flags"
        d2 = self.sq_distance
        far = self.outside & (d2 > tau * tau)
        root = torch.sqrt(torch.where(far, d2, torch.ones_like(d2)))
        return torch.where(far, tau * (2 * root - tau), d2)


def huber_square(x: torch.Tensor, tau: float) -> torch.Tensor:
    """``x^2`` up to ``tau``, then linear with the same value and slope: ``tau (2 x - tau)`` (elementwise)."""
    return torch.where(x > tau, tau * (2 * x - tau), x * x)


class HullDistance(abc.ABC):
    """Distances from one frame's hull centres to a body's posed surface, for the fit's objectives.

    Built by :meth:`Body.hull_distance` for the flat centres of ``B`` fit rows; it may keep state between
    calls (the mesh dummy keeps each centre's triangle), which :meth:`carry_to` hands to a subset.
    """

    @abc.abstractmethod
    def closest(self, skeleton, exact: bool = False) -> Closest:
        """Each centre's assigned segment and distance for a posed ``skeleton`` (with gradients).

        ``exact``: no shortcut a stateful implementation may take between its searches (final values).
        """

    def linearised(self, skeleton) -> tuple[Closest, torch.Tensor]:
        """Each centre's assigned segment and signed distance (no gradients), and ``(P, 6)`` the distance's
        derivative with respect to a twist of that segment (rotation ``omega`` about the world origin, then shift
        ``v``): what a Levenberg-Marquardt fit needs (:mod:`torchcap.fitting.lm`). Bodies that have it set
        :attr:`Body.linearises`."""
        from torchcap.errors import TorchcapError

        raise TorchcapError("this body's hull distances have no linearisation: fit it with optimiser = \"adam\"")

    def carry_to(self, other: Self, keep: torch.Tensor) -> None:  # noqa: B027 optional hook; default: no state
        """Hand the state of the centres ``keep`` ``(P,)`` (booleans) on to ``other``, built for them only."""

    def search_densely(self) -> None:  # noqa: B027 optional hook; default: nothing to refresh
        """Refresh any per-centre state more often: for the large steps of a first frame's coarse stage."""

    def with_body(self, body) -> HullDistance:
        """The same centres' distances to ``body``, another shape of this one (the shape estimate's steps)."""
        from torchcap.errors import TorchcapError

        raise TorchcapError(f"the {body.name} body's hull distances do not follow a change of its shape")


def detached(skeleton):
    """The same skeleton with every tensor detached (any skeleton dataclass)."""
    return type(skeleton)(**{f.name: getattr(skeleton, f.name).detach() for f in fields(skeleton)})


class Body(abc.ABC):
    """An articulated body (module docstring). Tensors are float64 unless a posture brings another dtype."""

    name: ClassVar[str]
    """Registry name (:func:`torchcap.bodies.make`), also written into sweep configs and results."""
    segment_names: ClassVar[tuple[str, ...]]
    """The ``J`` segments in order (one weight, one part error per segment)."""
    error_columns: ClassVar[tuple[str, ...]] = ("posture_error_mm",)
    """The error measures :meth:`errors` returns, in result-column order."""
    error_column: ClassVar[str] = "posture_error_mm"
    """The one the paper reports for this body (report tables, summaries)."""
    error_description: ClassVar[str] = "Posture errors are the paper's (section 4.2), in mm. "
    """One sentence for reports saying what :attr:`error_column` measures."""
    lower_limits: torch.Tensor
    upper_limits: torch.Tensor
    lengths: torch.Tensor
    """``(J,)`` segment (axis) lengths, m: the posture error's weights."""

    # --- layout -------------------------------------------------------------------------------
    @property
    def n_params(self) -> int:
        return int(self.lower_limits.shape[0])

    @property
    def n_segments(self) -> int:
        return len(self.segment_names)

    @abc.abstractmethod
    def parameter_names(self) -> list[str]:
        """The ``P`` posture parameters' names (CSV columns)."""

    @abc.abstractmethod
    def standing_pose(self, position_xy=(0.0, 0.0), heading: float = 0.0) -> torch.Tensor:
        """``(P,)`` the posture every capture starts from, standing at ``position_xy`` facing ``heading`` (rad)."""

    def clamp(self, poses: torch.Tensor) -> torch.Tensor:
        """Project ``(B, P)`` postures onto the joint limits (box clamp)."""
        lo, hi = self.lower_limits.to(poses.dtype), self.upper_limits.to(poses.dtype)
        return torch.maximum(torch.minimum(poses, hi), lo)

    def heading(self, poses: torch.Tensor) -> torch.Tensor:
        """``(T,)`` the subject's facing direction (rad), the one prior a capture may use (section 3.5)."""
        return poses[:, 3]

    # --- shape --------------------------------------------------------------------------------
    shape_layout: ClassVar[ShapeLayout | None] = None
    """The body's shape dimensions (:class:`torchcap.bodies.shape.ShapeLayout`); None: a body of one size."""

    @property
    def shape(self) -> torch.Tensor:
        """``(S,)`` this body's dimensions (m) in :attr:`shape_layout`'s order."""
        from torchcap.errors import TorchcapError

        raise TorchcapError(f"the {self.name} body has one size (no shape_layout)")

    def with_shape(self, shape: torch.Tensor) -> Body:
        """The same body with the dimensions ``shape`` ``(S,)`` (m); a shape that requires gradients gives a body
        differentiable in it where the body supports that (:attr:`estimates_shape`)."""
        from torchcap.errors import TorchcapError

        raise TorchcapError(f"the {self.name} body has one size (no shape_layout)")

    def dressed(self, shape: torch.Tensor) -> Body:
        """This body's skeleton with the surface of the dimensions ``shape`` ``(S,)`` (m) that differ from its own
        only in widths: what the cameras see of it wearing clothes (:mod:`torchcap.conditions.clothing`). Where
        a body's widths carry no joint (the simple dummy's) that is :meth:`with_shape`; a body whose widths move
        the joints they carry overrides it."""
        return self.with_shape(shape)

    @classmethod
    def with_height(cls, height: float) -> Body:
        """The nominal body scaled to a subject ``height`` m tall (proportions kept; the nominal subject is 1.80 m)."""
        from torchcap.bodies.shape import subject_shape
        from torchcap.errors import TorchcapError

        if cls.shape_layout is None:
            raise TorchcapError(f"the {cls.name} body has one size (no shape_layout)")
        return cls().with_shape(subject_shape(cls.shape_layout, {"height": float(height)}))

    estimates_shape: ClassVar[bool] = False
    """Its forward kinematics, hull distances and surface samples are differentiable in a shape that requires
    gradients (the shape estimate, :mod:`torchcap.fitting.shape`)."""

    # --- kinematics ---------------------------------------------------------------------------
    @abc.abstractmethod
    def forward(self, poses: torch.Tensor):
        """Forward kinematics of ``(B, P)`` postures: a skeleton (module docstring) in their dtype."""

    def __call__(self, poses: torch.Tensor):
        return self.forward(poses)

    # --- cameras and truth --------------------------------------------------------------------
    @abc.abstractmethod
    def render(self, poses: torch.Tensor, rigs) -> torch.Tensor:
        """``(T, C, H, W)`` binary silhouettes of ``(T, P)`` postures seen by one rig or a list of ``T`` rigs
        (``H, W`` the largest image size; pixels beyond a smaller camera's own size are False)."""

    @abc.abstractmethod
    def true_volume(self, poses: torch.Tensor) -> torch.Tensor:
        """``(T,)`` the body's true volume (m^3) in each posture."""

    def posed_mesh(self, pose: torch.Tensor):
        """One posture ``(P,)`` as a ``trimesh.Trimesh`` (``torchcap mesh``)."""
        raise NotImplementedError(f"the {self.name} body has no mesh export")

    def lowest_point(self, poses: torch.Tensor) -> torch.Tensor:
        """``(T,)`` the height of the body's lowest surface point (m); by default its lowest segment end."""
        sk = self.forward(poses)
        return torch.minimum(sk.starts[..., 2].amin(-1), sk.ends[..., 2].amin(-1))

    # --- motions ------------------------------------------------------------------------------
    @property
    def chain(self):
        """The kinematic chain recorded clips are retargeted through (:class:`torchcap.bodies.chain.Chain`)."""
        from torchcap.errors import TorchcapError

        raise TorchcapError(f"the {self.name} body has no kinematic chain (torchcap.bodies.chain): recorded motions "
                            "cannot be retargeted to it")

    @abc.abstractmethod
    def motion_names(self) -> tuple[str, ...]:
        """The built-in motions."""

    @abc.abstractmethod
    def motion(self, name: str) -> torch.Tensor:
        """``(T, P)`` the true postures of a built-in motion."""

    # --- fitting ------------------------------------------------------------------------------
    @abc.abstractmethod
    def hull_distance(self, points: torch.Tensor, rows: torch.Tensor, homog: torch.Tensor,
                      slots: torch.Tensor) -> HullDistance:
        """Distances to the surface for hull centres: flat ``points`` ``(P, 3)`` of rows ``rows`` ``(P,)``, and
        the same centres padded, ``homog`` ``(B, N, 4)`` (homogeneous), with ``slots`` ``(P,)`` their flat
        positions in ``(B * N)``."""

    @abc.abstractmethod
    def surface_samples(self, per_segment: int) -> torch.Tensor:
        """``(J, M, 3)`` points spread evenly on each segment's surface, in its local frame (deterministic)."""

    @property
    @abc.abstractmethod
    def axis_radii(self) -> torch.Tensor:
        """``(J,)`` the radius the axis objective subtracts from distances to each segment's axis (m)."""

    linearises: ClassVar[bool] = False
    """Its :meth:`hull_distance` gives :meth:`HullDistance.linearised`, so it can be fitted with
    ``optimiser = "lm"``."""

    def segment_twists(self, poses: torch.Tensor) -> torch.Tensor:
        """``(B, J, 6, P)`` each segment's motion per posture parameter, as a twist: the world angular velocity
        ``omega`` and the velocity ``v`` of the point at the world origin, so that a point ``x`` moving with the
        segment moves by ``omega x x + v``. This default differentiates :meth:`forward` in forward mode
        (``torch.func.jacfwd``); a body may write it out."""
        from torch.func import jacfwd, vmap

        def frames_and_starts(pose):
            skeleton = self(pose[None])
            return skeleton.frames[0], skeleton.starts[0]

        d_frames, d_starts = vmap(jacfwd(frames_and_starts))(poses)  # (B, J, 3, 3, P), (B, J, 3, P)
        skeleton = self(poses)
        spin = torch.einsum("bjikp,bjlk->bjilp", d_frames, skeleton.frames)  # dF F^T: skew, omega in it
        omega = torch.stack([spin[:, :, 2, 1], spin[:, :, 0, 2], spin[:, :, 1, 0]], 2)  # (B, J, 3, P)
        velocity = d_starts - torch.linalg.cross(omega, skeleton.starts[..., None].expand_as(omega), dim=2)
        return torch.cat([omega, velocity], 2)

    def first_frame_starts(self, start: torch.Tensor) -> list[torch.Tensor]:
        """Further ``(B, P)`` starts of a capture's first frame besides ``start`` (the standing posture)."""
        return []

    @property
    def limbs(self) -> tuple[Limb, ...]:
        """The limbs whose alternative foldings the multi-hypothesis tracker tries (none: it tracks the
        hypotheses of the first frame's starts only)."""
        return ()

    # --- errors -------------------------------------------------------------------------------
    @abc.abstractmethod
    def errors(self, true_poses: torch.Tensor, fitted_poses: torch.Tensor,
               fitted_body: Body | None = None) -> dict[str, torch.Tensor]:
        """Each of :attr:`error_columns` (mm) ``(T,)`` for ``(T, P)`` true postures of this body (the subject)
        and fitted ones of ``fitted_body`` (the shape the fit used; None: this one)."""

    def part_errors(self, true_poses: torch.Tensor, fitted_poses: torch.Tensor,
                    fitted_body: Body | None = None) -> torch.Tensor:
        """``(T, J)`` mean distance (mm) between each segment's true and fitted axis (section 4.2)."""
        from torchcap.metrics import part_errors

        return part_errors(self, true_poses, fitted_poses, fitted_body)

    def posture_error(self, true_poses: torch.Tensor, fitted_poses: torch.Tensor,
                      fitted_body: Body | None = None) -> torch.Tensor:
        """``(T,)`` the paper's posture error (mm): part errors weighted by segment length (section 4.2)."""
        from torchcap.metrics import posture_error

        return posture_error(self, true_poses, fitted_poses, fitted_body)


def render_by_rig(poses: torch.Tensor, rigs, chunk: int, draw) -> torch.Tensor:
    """The frame bookkeeping of :meth:`Body.render`: ``(T, C, H, W)`` silhouettes of ``(T, P)`` postures.

    ``rigs`` is one rig for every frame or a list of ``T``; frames that share a rig object are drawn together,
    ``chunk`` at a time, by ``draw(frames (K,), rig) -> (K, C, h, w)`` booleans (``h, w`` up to the rig's
    largest image).
    """
    n = poses.shape[0]
    rig_list = rigs if isinstance(rigs, list) else [rigs] * n
    if len(rig_list) != n:
        raise ValueError(f"{len(rig_list)} rigs for {n} frames")
    w_max = int(max(int(r.sizes[:, 0].max()) for r in rig_list))
    h_max = int(max(int(r.sizes[:, 1].max()) for r in rig_list))
    out = torch.zeros(n, len(rig_list[0]), h_max, w_max, dtype=torch.bool)
    groups: dict[int, list[int]] = {}
    for i, r in enumerate(rig_list):
        groups.setdefault(id(r), []).append(i)
    for frame_ids in groups.values():
        for part in torch.tensor(frame_ids).split(chunk):
            sil = draw(part, rig_list[frame_ids[0]])
            out[part, :, :sil.shape[2], :sil.shape[3]] = sil
    return out
