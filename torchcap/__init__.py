"""torchcap: batched evaluation of silhouette-based, marker-free motion capture.

The pipeline, one module per stage::

    motions -> body -> cameras/rigs -> silhouettes -> carve -> fit -> metrics -> sweep -> report

with a second body beside the first: ``mesh_body`` (its ``mesh_motions``, ``mesh_render``,
``mesh_distances``); ``bodies`` names both.

Conventions used throughout (each is defined once, in the module named):

* World frame (:mod:`torchcap.bodies.simple.model`): metres, z up, floor at z = 0. The active
  area is 4 m x 4 m centred on the origin (x, y in [-2, 2] m).
* Camera frame and pixels (:mod:`torchcap.cameras`): OpenCV axes (x right,
  y down, z forward), world-to-camera ``x_cam = R X + t``; pixel (i, j) has its
  centre at u = i, v = j.
* Angles are radians. The 32 posture parameters are laid out in
  :mod:`torchcap.bodies.simple.model`.
* Voxel lattices (:mod:`torchcap.carving.grid`): vertex (i, j, k) sits at
  ``bounds_min + voxel_size * (i, j, k)``, index order x, y, z.

Batch letters in shape docstrings:

* ``B`` batch (postures, rig-frames, fit rows)
* ``C`` cameras
* ``T`` frames
* ``N`` points
* ``J`` segments (14 for the simple dummy, 15 for the mesh dummy)
* ``H x W`` image height and width
* ``X x Y x Z`` voxels along x, y, z
"""

from torchcap import metrics
from torchcap.bodies.simple.model import SimpleDummy
from torchcap.cameras import Rig, RigBatch, project
from torchcap.errors import TorchcapError
from torchcap.bodies.mesh.model import MeshDummy

__all__ = ["SimpleDummy", "MeshDummy", "Rig", "RigBatch", "project", "TorchcapError", "metrics"]
__version__ = "0.1.0"
