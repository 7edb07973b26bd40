"""torchcap: batched evaluation of silhouette-based, marker-free motion capture.

The pipeline, one subpackage per stage::

    bodies (motions, silhouettes) -> cameras -> carving -> fitting -> metrics -> sweep -> report

* :mod:`torchcap.bodies`: the body interface (:class:`torchcap.bodies.base.Body`) and its registry; the
  paper's simple dummy (``bodies/simple``) and its mesh dummy (``bodies/mesh``), each with its motions,
  renderer and the fit's distances to its surface;
* :mod:`torchcap.cameras`: rig containers, the one projection path, the paper's rigs, calibration files;
* :mod:`torchcap.carving`: voxel grids and volume intersection;
* :mod:`torchcap.fitting`: the objectives (one object each), their presets, the batched Adam fit, tracking;
* :mod:`torchcap.metrics`: the paper's error measures;
* :mod:`torchcap.sweep` and :mod:`torchcap.report`: experiments from TOML configs, and their reports.

Conventions used throughout (each is defined once, in the module named):

* World frame (:mod:`torchcap.bodies.simple.model`): metres, z up, floor at z = 0. The active
  area is 4 m x 4 m centred on the origin (x, y in [-2, 2] m).
* Camera frame and pixels (:mod:`torchcap.cameras.rig`): OpenCV axes (x right, y down, z forward),
  world-to-camera ``x_cam = R X + t``; pixel (i, j) has its centre at u = i, v = j.
* Angles are radians. Each body lays out its posture parameters in its model module (both built-in
  dummies have 32).
* Voxel lattices (:mod:`torchcap.carving.grid`): vertex (i, j, k) sits at
  ``bounds_min + voxel_size * (i, j, k)``, index order x, y, z.

Batch letters in shape docstrings:

* ``B`` batch (postures, rig-frames, fit rows)
* ``C`` cameras
* ``T`` frames
* ``N`` points
* ``J`` segments (14 for the simple dummy, 15 for the mesh dummy)
* ``P`` posture parameters in posture shapes (``(B, P)``; 32 for both dummies), flat points over several
  rows in point shapes (``(P, 3)``)
* ``H x W`` image height and width
* ``X x Y x Z`` voxels along x, y, z
"""

from importlib import import_module

from torchcap.errors import TorchcapError

#: the public names and the modules that define them, imported on first use (PEP 562), so that a command
#: loads only the stages it runs
_LAZY = {"SimpleDummy": "torchcap.bodies.simple.model", "MeshDummy": "torchcap.bodies.mesh.model",
         "Rig": "torchcap.cameras", "RigBatch": "torchcap.cameras", "project": "torchcap.cameras"}

__all__ = ["SimpleDummy", "MeshDummy", "Rig", "RigBatch", "project", "TorchcapError", "metrics"]


def version() -> str:
    """The installed package's version, from its metadata (``pyproject.toml``, the one place it is written)."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as installed

    try:
        return installed("torchcap")
    except PackageNotFoundError:  # imported from a source tree that was never installed
        return "0+unknown"


def __getattr__(name: str):
    if name == "__version__":
        return version()
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    if name == "metrics":
        return import_module("torchcap.metrics")
    raise AttributeError(f"module 'torchcap' has no attribute {name!r}")
