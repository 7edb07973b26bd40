"""The simple dummy's distances from hull centres to its posed solids, as the fit's objectives use them."""

from __future__ import annotations

import torch

from torchcap.bodies.base import Closest, HullDistance, detached
from torchcap.bodies.frames import to_local_padded
from torchcap.bodies.simple.distances import (
    assigned_sdf_local_with_gradient,
    assigned_sdf_rows,
    assigned_sdf_rows_reference,
    nearest_surface_local,
)


class SimpleHullDistance(HullDistance):
    """Each centre assigned to the solid whose surface is nearest, reassigned at every call (section 3.4).

    The assignment is found without gradients over all segments; the signed distance to the assigned
    segment alone is then recomputed with its gradient written out (:func:`assigned_sdf_rows`): the same
    value with 14 times less autograd.
    """

    def __init__(self, body, points: torch.Tensor, rows: torch.Tensor, homog: torch.Tensor, slots: torch.Tensor):
        self.body, self.points, self.rows, self.homog, self.slots = body, points, rows, homog, slots

    def closest(self, skeleton, exact: bool = False) -> Closest:
        with torch.no_grad():
            local = to_local_padded(self.homog, self.slots, detached(skeleton))  # (P, J, 3)
            j = nearest_surface_local(self.body, local)
            local = local.gather(1, j[:, None, None].expand(-1, 1, 3))[:, 0]
        if self.body.lengths.requires_grad:  # a shape being estimated: autograd reaches the dimensions too
            s = assigned_sdf_rows_reference(self.body, self.points, self.rows, skeleton, j)
        else:
            s = assigned_sdf_rows(self.body, self.points, self.rows, skeleton, j, local)
        return Closest(s * s, j, signed=s)

    def linearised(self, skeleton) -> tuple[Closest, torch.Tensor]:
        """As :meth:`closest`, without gradients, with each distance's twist derivative (the written-out local
        gradient turned into the world: a twist of the segment moves the centre, relative to it, the opposite way)."""
        from torchcap.fitting.lm import point_twists

        local = to_local_padded(self.homog, self.slots, skeleton)  # (P, J, 3)
        j = nearest_surface_local(self.body, local)
        local = local.gather(1, j[:, None, None].expand(-1, 1, 3))[:, 0]
        s, gradient = assigned_sdf_local_with_gradient(self.body, local, j)
        world = (skeleton.frames[self.rows, j] @ gradient[..., None])[..., 0]  # (P, 3)
        return Closest(s * s, j, signed=s), -point_twists(self.points, world)

    def with_body(self, body) -> SimpleHullDistance:
        return SimpleHullDistance(body, self.points, self.rows, self.homog, self.slots)
