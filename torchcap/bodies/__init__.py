"""The two dummies by name: ``"simple"`` (:mod:`torchcap.bodies.simple.model`, the paper's first model, 14 segments)
and ``"mesh"`` (:mod:`torchcap.bodies.mesh.model`, section 4.4's, 15 segments and a triangle surface).

Commands and sweeps name a body; everything that differs between the two (motions, segment and
parameter names, true volume, the error measures reported) is looked up here.
"""

from __future__ import annotations

from functools import lru_cache

import torch

from torchcap.errors import TorchcapError

BODIES = ("simple", "mesh")


def make(name: str):
    """A new dummy by name."""
    if name == "simple":
        from torchcap.bodies.simple.model import SimpleDummy

        return SimpleDummy()
    if name == "mesh":
        from torchcap.bodies.mesh.model import MeshDummy

        return MeshDummy()
    raise TorchcapError(f"unknown body {name!r}; choose from {', '.join(BODIES)}")


def name_of(body) -> str:
    from torchcap.bodies.mesh.model import MeshDummy

    return "mesh" if isinstance(body, MeshDummy) else "simple"


def _motions_module(body_name: str):
    if body_name == "mesh":
        from torchcap.bodies.mesh import motions as mesh_motions

        return mesh_motions
    from torchcap.bodies.simple import motions

    return motions


def motion_names(body_name: str = "simple") -> tuple[str, ...]:
    """The built-in motions of a body."""
    return tuple(_motions_module(body_name).MOTIONS)


def motion(name: str, body) -> torch.Tensor:
    """A built-in motion of ``body``, ``(T, 32)`` in its layout."""
    return _motions_module(name_of(body)).motion(name, body)


@lru_cache(maxsize=None)
def _heading_and_length(body_name: str, name: str) -> tuple[tuple[float, ...], int]:
    poses = motion(name, make(body_name))
    return tuple(poses[:, 3].tolist()), poses.shape[0]


def initial_heading(body_name: str, name: str, frame: int = 0) -> float:
    """The subject's facing direction (rad) at ``frame`` of a built-in motion (parameter 3 of both layouts).

    The one prior knowledge a capture may use (section 3.5): it starts the first frame's fit only.
    """
    return _heading_and_length(body_name, name)[0][frame]


def motion_length(body_name: str, name: str) -> int:
    """Frames of a built-in motion (generated once per process)."""
    if name not in motion_names(body_name):
        raise TorchcapError(f"unknown motion {name!r} for the {body_name} body; choose from "
                            f"{', '.join(motion_names(body_name))}")
    return _heading_and_length(body_name, name)[1]


def segment_names(body_name: str) -> tuple[str, ...]:
    if body_name == "mesh":
        from torchcap.bodies.mesh.model import SEGMENT_NAMES
    else:
        from torchcap.bodies.simple.model import SEGMENT_NAMES
    return tuple(SEGMENT_NAMES)


def parameter_names(body_name: str) -> list[str]:
    if body_name == "mesh":
        from torchcap.bodies.mesh.model import parameter_names as names
    else:
        from torchcap.bodies.simple.model import parameter_names as names
    return names()


def true_volume(body, poses: torch.Tensor) -> torch.Tensor:
    """``(T,)`` true volume (m^3) of postures: the simple dummy's union of solids, the mesh's enclosed volume."""
    if name_of(body) == "mesh":
        return body.volume(poses)
    from torchcap.bodies.simple.volume import union_volume

    return union_volume(body, poses)
