"""The mesh dummy's distances from hull centres to its posed surface, as the fit's objectives use them.

Each centre's exact squared distance to one triangle of its segment's patch (moved rigidly with the
segment, :meth:`torchcap.bodies.mesh.model.MeshDummy.posed_patches`), with the outside flag. On the first
call, every ``SEARCH_EVERY`` calls (more often early on, ``SEARCH_EARLY``) and on exact calls (a *search*),
each centre is assigned to the segment whose patch is nearest by the lattices (the paper's ``S_j``) and
the patch's nearest triangle is searched exactly (:func:`nearest_patch_face`, its candidates pruned by
the distance to the centre's previous triangle where its segment is the same): every centre on the first
call and on exact ones, otherwise the centres whose segment changed or that moved more than
``RESEARCH_MOVE`` in their segment's frame since their triangle was found. In between, a centre keeps its
segment and triangle: its distance is an upper bound of the exact one (Adam's steps are small, so they
rarely change); the final evaluation of a fit is exact. How these were chosen: docs/accuracy.md.
"""

from __future__ import annotations

import torch

from torchcap.bodies.base import Closest, HullDistance, detached
from torchcap.bodies.frames import to_local_padded
from torchcap.bodies.mesh.distances import nearest_field_segment, nearest_patch_face, posed_face_sq_distance

#: A search every this many calls: the time of a search against the staleness of kept triangles.
SEARCH_EVERY = 8
#: ... except during the first ``calls`` calls, where Adam's steps are largest: every ``every`` calls.
SEARCH_EARLY = {"calls": 24, "every": 4}
#: ... and every this many in the coarse stage of a capture's first frame, whose steps are larger still.
FIRST_SEARCH_EVERY = 4
#: A centre keeps its triangle at a search if it stayed in its segment and moved less than this (m) in
#: the segment's frame (so the kept triangle's distance exceeds the patch's by at most twice this).
RESEARCH_MOVE = 0.002


class MeshHullDistance(HullDistance):
    """The module docstring's scheme for the flat centres of one frame's fit rows."""

    # per centre: triangle (None until the first search), segment, where it was found, flat (row, segment)
    _face: torch.Tensor | None
    _face_seg: torch.Tensor
    _anchor: torch.Tensor
    _flat: torch.Tensor
    _cols: torch.Tensor | None  # the face table's columns of ``_face`` (15, P); None until gathered

    def __init__(self, body, points: torch.Tensor, rows: torch.Tensor, homog: torch.Tensor, slots: torch.Tensor):
        self.body, self.points, self.rows, self.homog, self.slots = body, points, rows, homog, slots
        self._face, self._calls = None, 0  # the first search sets _face_seg, _anchor and _flat too
        self._cols = None
        self.search_every = SEARCH_EVERY

    def search_densely(self) -> None:
        self.search_every = FIRST_SEARCH_EVERY

    def carry_to(self, other: MeshHullDistance, keep: torch.Tensor) -> None:
        if self._face is not None:
            other._face, other._face_seg, other._calls = self._face[keep], self._face_seg[keep], self._calls
            other._anchor = self._anchor[keep]
            other._flat = other.rows * len(self.body.segment_names) + other._face_seg
        other.search_every = self.search_every

    def closest(self, skeleton, exact: bool = False) -> Closest:
        fields, table = self.body.fields, self.body.patch_table
        early = self._calls < SEARCH_EARLY["calls"] and self._calls % SEARCH_EARLY["every"] == 0
        if exact or self._face is None or early or self._calls % self.search_every == 0:
            with torch.no_grad():
                self._search(skeleton, fields, table, exact)
        self._calls += 1
        if self._cols is None:  # the faces' columns, gathered once per search
            assert self._face is not None  # set by the search above
            self._cols = table.to(self.points.dtype).index_select(1, self._face)
        d2, outside = posed_face_sq_distance(self.points, skeleton.rotations.reshape(-1, 3, 3),
                                             skeleton.joints.reshape(-1, 3), self._flat, self._cols)
        return Closest(d2, self._face_seg, outside=outside)

    def _search(self, skeleton, fields, table, exact: bool) -> None:
        local = to_local_padded(self.homog, self.slots, detached(skeleton))  # (P, J, 3)
        j = nearest_field_segment(fields, local)
        local_j = local.gather(1, j[:, None, None].expand(-1, 1, 3))[:, 0]
        if self._face is None:
            self._face, self._anchor = nearest_patch_face(fields, local_j, j, table), local_j
        else:  # a centre's previous triangle, if still of its segment, bounds its search
            hint = torch.where(j == self._face_seg, self._face, -1)
            moved = (local_j - self._anchor).square().sum(-1) > RESEARCH_MOVE ** 2
            need = torch.arange(len(j)) if exact else ((hint < 0) | moved).nonzero()[:, 0]
            found = nearest_patch_face(fields, local_j[need], j[need], table, hint[need])
            self._face = self._face.index_copy(0, need, found)
            self._anchor = self._anchor.index_copy(0, need, local_j[need])
        self._face_seg, self._cols = j, None
        self._flat = self.rows * skeleton.joints.shape[1] + j  # (P,) each centre's (row, segment)
