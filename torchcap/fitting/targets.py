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


def silhouette_distance_maps(masks: torch.Tensor, tolerance_px=0.0) -> torch.Tensor:
    """``(V, *, H, W)`` booleans to float32 distance (pixels) to the nearest set pixel (0 where set, 0 if none is
    set), less ``tolerance_px`` (one number, or ``(V,)`` one per view), floored at 0: a pixel within the tolerance
    of a silhouette counts as on it."""
    from scipy.ndimage import distance_transform_edt

    flat = masks.reshape(-1, *masks.shape[-2:]).numpy()
    out = np.zeros(flat.shape, dtype=np.float32)
    for i, m in enumerate(flat):
        if m.any():
            out[i] = distance_transform_edt(~m)
    maps = torch.from_numpy(out).reshape(masks.shape)
    tolerance = torch.as_tensor(tolerance_px, dtype=torch.float32).reshape(-1)
    if not bool((tolerance == 0).all()):
        maps = (maps - tolerance.reshape(-1, *(1,) * (maps.dim() - 1))).clamp_min(0)
    return maps


def make_targets(hulls: list, masks: torch.Tensor | None = None, rigs: RigBatch | None = None,
                 view: list[int] | None = None, connected: bool = True, tolerance_px=0.0) -> FitTargets:
    """Pad the boundary centres of ``B`` hulls into :class:`FitTargets`.

    ``masks`` ``(V, C, H, W)``, ``rigs`` and ``view`` (one entry per hull) are needed by the
    improved objective only; ``tolerance_px`` (one number or one per view) is how far outside a view's
    silhouettes its containment term starts to count (:func:`silhouette_distance_maps`). With ``connected``
    (the default) each hull is first cut to its component of largest volume
    (:meth:`torchcap.carving.carve.Hull.connected`): the paper's tracker grows the boundary from a seed on the
    previous frame's boundary (section 3.3), so it never sees the phantom volumes that are not joined to the
    body; ``False`` fits every component.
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
    maps = silhouette_distance_maps(masks, tolerance_px)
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


def concat_targets(parts: list[FitTargets]) -> FitTargets:
    """The rows of several targets (other frames, say) as one batch, in order: centres padded to the most, and,
    where the parts carry silhouettes, their views concatenated (their cameras and maps padded alike)."""
    n = max(p.points.shape[1] for p in parts)
    points = torch.cat([torch.nn.functional.pad(p.points, (0, 0, 0, n - p.points.shape[1])) for p in parts])
    valid = torch.cat([torch.nn.functional.pad(p.valid, (0, n - p.valid.shape[1])) for p in parts])
    if any(p.distance_maps is None for p in parts):
        return FitTargets(points, valid)
    parts = [_own_views(p) for p in parts]
    own = [p.distance_maps for p in parts if p.distance_maps is not None]
    views = [p.view for p in parts if p.view is not None]
    c, h, w = (max(m.shape[k] for m in own) for k in (1, 2, 3))
    maps = torch.cat([torch.nn.functional.pad(m, (0, w - m.shape[3], 0, h - m.shape[2], 0, c - m.shape[1]))
                      for m in own])
    offsets = torch.tensor([0] + [m.shape[0] for m in own[:-1]]).cumsum(0)
    view = torch.cat([v + int(o) for v, o in zip(views, offsets)])
    rigs = [p.rigs for p in parts]
    assert all(r is not None for r in rigs)
    return FitTargets(points, valid, maps, view, _cat_rigs(rigs, c))


def _own_views(targets: FitTargets) -> FitTargets:
    """The same targets keeping only the views their rows use (a frame's maps hold every row's)."""
    assert targets.view is not None and targets.distance_maps is not None and targets.rigs is not None
    used, view = torch.unique(targets.view, return_inverse=True)
    return FitTargets(targets.points, targets.valid, targets.distance_maps[used], view, targets.rigs.index(used))


def _cat_rigs(rigs: list, cameras: int) -> RigBatch:
    """Rig batches one after the other, padded to ``cameras`` cameras as :meth:`RigBatch.stack` pads."""
    def pad(x, value):
        extra = cameras - x.shape[1]
        if extra == 0:
            return x
        filler = value.to(x.dtype).expand(x.shape[0], extra, *x.shape[2:])
        return torch.cat([x, filler], 1)

    eye, zero3 = torch.eye(3, dtype=torch.float64), torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    fisheye = None if all(r.fisheye is None for r in rigs) else torch.cat(
        [pad(r.fisheye if r.fisheye is not None else torch.zeros_like(r.camera_mask), torch.tensor(False))
         for r in rigs])
    return RigBatch(torch.cat([pad(r.K, eye) for r in rigs]), torch.cat([pad(r.R, eye) for r in rigs]),
                    torch.cat([pad(r.t, zero3) for r in rigs]), torch.cat([pad(r.dist, torch.zeros(5)) for r in rigs]),
                    torch.cat([pad(r.sizes, torch.zeros(2, dtype=torch.long)) for r in rigs]),
                    torch.cat([pad(r.camera_mask, torch.tensor(False)) for r in rigs]),
                    [n for r in rigs for n in r.names], fisheye)
