"""The bodies by name: ``"simple"`` (:mod:`torchcap.bodies.simple`, the paper's first model, 14 segments)
and ``"mesh"`` (:mod:`torchcap.bodies.mesh`, section 4.4's, 15 segments and a triangle surface).

Every body implements :class:`torchcap.bodies.base.Body`; commands and sweep configs name one, and
:func:`make` builds it. A new body is one module plus one :func:`register` call.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import cache

from torchcap.bodies.base import Body
from torchcap.errors import TorchcapError


def _simple() -> Body:
    from torchcap.bodies.simple.model import SimpleDummy

    return SimpleDummy()


def _mesh() -> Body:
    from torchcap.bodies.mesh.model import MeshDummy

    return MeshDummy()


_FACTORIES: dict[str, Callable[[], Body]] = {"simple": _simple, "mesh": _mesh}


def register(name: str, factory: Callable[[], Body]) -> None:
    """Make ``factory()`` the body called ``name`` (for commands, sweeps and :func:`make`)."""
    if name in _FACTORIES:
        raise TorchcapError(f"a body named {name!r} is already registered")
    _FACTORIES[name] = factory
    _shared.cache_clear()


def unregister(name: str) -> None:
    """Forget a body registered with :func:`register`."""
    _FACTORIES.pop(name, None)
    _shared.cache_clear()
    _heading_and_length.cache_clear()


def names() -> tuple[str, ...]:
    """The registered bodies' names."""
    return tuple(_FACTORIES)


def make(name: str) -> Body:
    """A new body by name; an unknown name is an error that lists the known ones."""
    if name not in _FACTORIES:
        raise TorchcapError(f"unknown body {name!r}; choose from {', '.join(_FACTORIES)}")
    body = _FACTORIES[name]()
    return check(body)


def check(body) -> Body:
    """``body`` itself if it implements :class:`Body`; otherwise an error naming the known bodies."""
    if not isinstance(body, Body):
        raise TorchcapError(f"{type(body).__name__} is not a torchcap body (torchcap.bodies.base.Body); "
                            f"the known bodies are {', '.join(_FACTORIES)}")
    return body


@cache
def _shared(name: str) -> Body:
    """One instance per body name, for the questions below that do not change it."""
    return make(name)


def motion_names(body_name: str = "simple") -> tuple[str, ...]:
    """The built-in motions of a body."""
    return _shared(body_name).motion_names()


def linearises(body_name: str) -> bool:
    """Can the body be fitted with ``optimiser = "lm"`` (:attr:`~torchcap.bodies.base.Body.linearises`)?"""
    return _shared(body_name).linearises


def segment_names(body_name: str) -> tuple[str, ...]:
    return tuple(_shared(body_name).segment_names)


def parameter_names(body_name: str) -> list[str]:
    return _shared(body_name).parameter_names()


@cache
def _heading_and_length(body_name: str, motion) -> tuple[tuple[float, ...], int]:
    from torchcap.motions import poses as motion_poses

    body = _shared(body_name)
    poses = motion_poses(body, motion)
    return tuple(body.heading(poses).tolist()), poses.shape[0]


def initial_heading(body_name: str, motion, frame: int = 0) -> float:
    """The subject's facing direction (rad) at ``frame`` of a motion (a built-in name or a
    :class:`torchcap.motions.MotionSpec`; :meth:`Body.heading`).

    The one prior knowledge a capture may use (section 3.5): it starts the first frame's fit only.
    """
    return _heading_and_length(body_name, motion)[0][frame]


def motion_length(body_name: str, motion) -> int:
    """Frames of a motion: a built-in name (generated once per process) or a file's
    (:class:`torchcap.motions.MotionSpec`, retargeted once per process)."""
    if isinstance(motion, str) and motion not in motion_names(body_name):
        raise TorchcapError(f"unknown motion {motion!r} for the {body_name} body; choose from "
                            f"{', '.join(motion_names(body_name))}")
    return _heading_and_length(body_name, motion)[1]


__all__ = ["Body", "register", "unregister", "names", "make", "check", "motion_names", "segment_names",
           "parameter_names", "initial_heading", "motion_length"]
