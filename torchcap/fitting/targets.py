"""What a fit row is fitted to: one frame's boundary-voxel centres, and for objectives that need them its
silhouettes and cameras (:class:`FitTargets`, built by :func:`make_targets` from carved hulls)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from torchcap.cameras import RigBatch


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

    def select(self, rows: torch.Tensor) -> FitTargets:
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


def repeat_targets(targets: FitTargets, k: int) -> FitTargets:
    """The targets of ``B`` rows repeated ``k`` times (rows ``i * B + b``)."""
    view = None if targets.view is None else targets.view.repeat(k)
    return FitTargets(targets.points.repeat(k, 1, 1), targets.valid.repeat(k, 1), targets.distance_maps, view,
                      targets.rigs)


def hull_centroid(targets: FitTargets) -> torch.Tensor:
    """``(B, 3)`` centroid of each row's boundary centres."""
    w = targets.valid.to(torch.float64)
    return (targets.points * w[..., None]).sum(1) / w.sum(1, keepdim=True).clamp_min(1)
