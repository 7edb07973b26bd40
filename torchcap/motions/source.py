"""A recorded clip as its file holds it: a joint tree with rest offsets, each joint's rotation per frame, the root's
path, and the frame rate.

Convention (BVH's, which :mod:`torchcap.motions.asf` converts ASF/AMC into): joint ``k`` sits at
``p_k = p_parent + W_parent @ offset_k`` and turns by ``W_k = W_parent @ R_k``; the root sits at its translation
(or its offset when the file has no position channels). End sites are joints of their own, named
``<joint>_end``, that never turn. Units and up axis are the file's (:mod:`torchcap.motions.retarget` scales the
clip to the body and turns its up axis to +z).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp


@dataclass(frozen=True)
class SourceSkeleton:
    """The joint tree: ``names`` ``(J,)``, ``parents`` ``(J,)`` (-1: the root, which comes first; parents precede
    their children), ``offsets`` ``(J, 3)`` in the parent's frame, and ``lines`` the line of the file ``path``
    that declares each joint (for messages: an ASF's, for an AMC clip)."""

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray
    lines: tuple[int, ...]
    path: str = ""

    def index(self, name: str) -> int:
        return self.names.index(name)

    def rest_positions(self) -> np.ndarray:
        """``(J, 3)`` joint positions at zero rotations, the root at its offset."""
        out = np.zeros((len(self.names), 3))
        for k, parent in enumerate(self.parents):
            out[k] = self.offsets[k] if parent < 0 else out[parent] + self.offsets[k]
        return out


@dataclass(frozen=True)
class SourceClip:
    """A clip: ``rotations`` ``(T, J, 3, 3)`` each joint's ``R_k``, ``root`` ``(T, 3)`` the root's position,
    ``fps`` frames per second, and where it came from (``path``, ``kind``: "bvh" or "amc")."""

    skeleton: SourceSkeleton
    rotations: np.ndarray
    root: np.ndarray
    fps: float
    path: str
    kind: str
    channels: tuple[tuple[str, ...], ...] = ()
    """Per joint, its channel names as the file lists them (BVH), for recognising our own skeletons."""
    values: np.ndarray | None = None
    """``(T, C)`` the file's channel values in file order (BVH), or None."""

    @property
    def n_frames(self) -> int:
        return int(self.rotations.shape[0])

    def positions(self) -> np.ndarray:
        """``(T, J, 3)`` every joint's world position (forward kinematics, one joint at a time over all frames)."""
        t, j = self.rotations.shape[:2]
        world = np.empty_like(self.rotations)
        pos = np.empty((t, j, 3))
        for k, parent in enumerate(self.skeleton.parents):
            if parent < 0:
                world[:, k] = self.rotations[:, k]
                pos[:, k] = self.root
            else:
                world[:, k] = world[:, parent] @ self.rotations[:, k]
                pos[:, k] = pos[:, parent] + world[:, parent] @ self.skeleton.offsets[k]
        return pos

    def resampled(self, fps: float) -> SourceClip:
        """The clip at ``fps``: rotations interpolated on the sphere (slerp per joint), the root linearly; the
        last frame is the last whole step of the new rate within the clip. The same clip when ``fps`` is its own."""
        if abs(fps - self.fps) < 1e-4 * self.fps or self.n_frames < 2:  # a frame time printed to 5 digits
            return self
        old = np.arange(self.n_frames) / self.fps
        new = np.arange(int(np.floor(old[-1] * fps + 1e-9)) + 1) / fps
        t, j = self.rotations.shape[:2]
        rotations = np.empty((len(new), j, 3, 3))
        for k in range(j):
            rotations[:, k] = Slerp(old, Rotation.from_matrix(self.rotations[:, k]))(new).as_matrix()
        root = np.stack([np.interp(new, old, self.root[:, c]) for c in range(3)], -1)
        return SourceClip(self.skeleton, rotations, root, fps, self.path, self.kind)


def axis_matrices(axis: str, degrees: np.ndarray) -> np.ndarray:
    """``(T, 3, 3)`` rotations about ``"x"``, ``"y"`` or ``"z"`` by ``(T,)`` angles in degrees."""
    a = np.radians(degrees)
    c, s = np.cos(a), np.sin(a)
    one, zero = np.ones_like(a), np.zeros_like(a)
    if axis == "x":
        rows = [[one, zero, zero], [zero, c, -s], [zero, s, c]]
    elif axis == "y":
        rows = [[c, zero, s], [zero, one, zero], [-s, zero, c]]
    else:
        rows = [[c, -s, zero], [s, c, zero], [zero, zero, one]]
    return np.stack([np.stack(r, -1) for r in rows], -2)
