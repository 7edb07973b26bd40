"""The search space of a studio plan: a candidate rig as ``D`` numbers in ``[0, 1]`` with no infeasible region
in the mounting (every point of the unit cube is a place on the allowed surfaces, an aim point inside the active
area and, with a lens range, a focal length).

Per camera, in order:

* ``u, v``, its place: on the walls only, ``u`` runs once round the room's perimeter (0 and 1 meet) and ``v`` from
  the lowest to the highest allowed height; on the ceiling only, ``u, v`` are its x and y; on both, the unit square
  is a concentric chart of the room seen from above: its inner square (the ceiling's share of the surface area) is
  the ceiling, its outer ring the walls, the height falling from the highest allowed at the ring's inner edge to
  the lowest at its outer edge (:func:`surface_points`);
* ``aim_x, aim_y, aim_z`` (``aim = "free"``), its aim point in the active box;
* ``focal`` (a lens range), its focal length, logarithmic between ``f_min`` and ``f_max``.

A camera is feasible when every corner of the active box is at least :data:`MIN_DEPTH_M` in front of it and it
can keep all of them in its image with a field of view of at most :data:`MAX_FOV_DEG` (with a lens range: with a
focal length of at least ``f_min``); a searched focal length too long for that is shortened to the longest that
keeps the area in view (a repair, not a rejection). Shapes: ``N`` candidates, ``C`` cameras, ``D`` parameters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from torchcap.cameras import DTYPE, Rig, look_at_rotation, make_rig
from torchcap.cameras.presets import box_corners, fit_focal
from torchcap.planner.config import PlanConfig

MIN_DEPTH_M = 0.1
MAX_FOV_DEG = 120.0


@dataclass
class Layout:
    """Decoded candidates: where each camera is, where it looks and its searched focal length."""

    centres: torch.Tensor  # (N, C, 3)
    aims: torch.Tensor  # (N, C, 3)
    focals: torch.Tensor | None  # (N, C) pixels, the searched focal lengths (None: fitted)


def perimeter_points(u: torch.Tensor, room) -> torch.Tensor:
    """``(*, 2)`` points on the room's floor-plan rectangle at fractions ``u`` ``(*)`` of its perimeter,
    counter-clockwise from ``(x0, y0)`` (``u`` is taken modulo 1)."""
    x0, y0, _, x1, y1, _ = room
    w, d = x1 - x0, y1 - y0
    s = torch.remainder(u, 1.0) * 2 * (w + d)  # distance along the perimeter
    x = torch.where(s < w, x0 + s, torch.where(s < w + d, x1 + 0 * s, torch.where(s < 2 * w + d, x1 - (s - w - d),
                                                                                  x0 + 0 * s)))
    y = torch.where(s < w, y0 + 0 * s, torch.where(s < w + d, y0 + (s - w), torch.where(s < 2 * w + d, y1 + 0 * s,
                                                                                     y1 - (s - 2 * w - d))))
    return torch.stack([x, y], -1)


def ceiling_share(room, heights) -> float:
    """The inner square's side in the concentric chart: the ceiling's share of the mountable area, as a square."""
    x0, y0, _, x1, y1, _ = room
    ceiling = (x1 - x0) * (y1 - y0)
    walls = 2 * ((x1 - x0) + (y1 - y0)) * (heights[1] - heights[0])
    return math.sqrt(ceiling / (ceiling + walls))


def surface_points(uv: torch.Tensor, room, mount: tuple[str, ...], heights) -> torch.Tensor:
    """``(*, 3)`` camera places of chart coordinates ``uv`` ``(*, 2)`` in ``[0, 1]`` on the allowed surfaces."""
    x0, y0, _, x1, y1, z1 = room
    lo, hi = heights
    u, v = uv[..., 0], uv[..., 1]
    if mount == ("walls",):
        return torch.cat([perimeter_points(u, room), (lo + v * (hi - lo))[..., None]], -1)
    if mount == ("ceiling",):
        return torch.stack([x0 + u * (x1 - x0), y0 + v * (y1 - y0), torch.full_like(u, z1)], -1)
    r0 = ceiling_share(room, heights)
    sx, sy = 2 * u - 1, 2 * v - 1
    r = torch.maximum(sx.abs(), sy.abs())
    centre = torch.tensor([(x0 + x1) / 2, (y0 + y1) / 2], dtype=uv.dtype)
    half = torch.tensor([(x1 - x0) / 2, (y1 - y0) / 2], dtype=uv.dtype)
    square = torch.stack([sx, sy], -1)
    on_ceiling = r <= r0
    inner = centre + square / r0 * half
    ring = centre + square / r.clamp_min(1e-12)[..., None] * half  # the ray's point on the perimeter
    height = hi - (r - r0) / (1 - r0) * (hi - lo)
    xy = torch.where(on_ceiling[..., None], inner, ring)
    z = torch.where(on_ceiling, torch.full_like(r, z1), height)
    return torch.cat([xy, z[..., None]], -1)


class Space:
    """The parameters of a plan's candidates and their decoding into rigs."""

    def __init__(self, config: PlanConfig):
        self.config = config
        self.per_camera = ["u", "v"] + (["aim_x", "aim_y", "aim_z"] if config.aim == "free" else []) + (
            [] if config.lens == "fit" else ["focal"])

    @property
    def dims(self) -> int:
        return self.config.cameras * len(self.per_camera)

    @property
    def names(self) -> list[str]:
        """The ``D`` parameter names, ``cam{i}_{name}``."""
        return [f"cam{i}_{p}" for i in range(self.config.cameras) for p in self.per_camera]

    def start(self) -> list[float]:
        """The search's first mean: the cameras spread evenly round the room at mid height, aimed at the centre."""
        c = self.config.cameras
        out = []
        for i in range(c):
            angle = 2 * math.pi * (i + 0.5) / c
            if self.config.mount == ("walls",):
                place = [(i + 0.5) / c, 0.5]
            elif self.config.mount == ("ceiling",):
                place = [0.5 + 0.35 * math.cos(angle), 0.5 + 0.35 * math.sin(angle)]
            else:  # the middle of the wall ring, spread by angle (on the unit square's ring)
                r0 = ceiling_share(self.config.room, self.config.wall_heights)
                radius = (r0 + 1) / 2 / max(abs(math.cos(angle)), abs(math.sin(angle)))
                place = [0.5 + 0.5 * radius * math.cos(angle), 0.5 + 0.5 * radius * math.sin(angle)]
            aim = [0.5] * 3 if self.config.aim == "free" else []
            out += place + aim + ([0.5] if self.config.lens != "fit" else [])
        return out

    def decode(self, x: torch.Tensor) -> Layout:
        """Candidates ``x`` ``(N, D)`` in ``[0, 1]`` as a :class:`Layout`."""
        cfg = self.config
        p = x.to(DTYPE).clamp(0, 1).reshape(x.shape[0], cfg.cameras, len(self.per_camera))
        centres = surface_points(p[..., 0:2], cfg.room, cfg.mount, cfg.wall_heights)
        lo = torch.tensor(cfg.active[:3], dtype=DTYPE)
        hi = torch.tensor(cfg.active[3:], dtype=DTYPE)
        if cfg.aim == "free":
            aims = lo + p[..., 2:5] * (hi - lo)
        else:
            aims = ((lo + hi) / 2).expand_as(centres).clone()
        focals = None
        if cfg.lens_range is not None:
            f_min, f_max = cfg.lens_range
            focals = f_min * (f_max / f_min) ** p[..., -1]
        return Layout(centres, aims, focals)

    def rigs(self, x: torch.Tensor) -> tuple[list[Rig], torch.Tensor]:
        """The ``N`` rigs of candidates ``x`` ``(N, D)`` and ``(N, C)`` whether each camera is feasible (an
        infeasible camera is still built, looking at its aim point with the fitted or searched focal length)."""
        layout = self.decode(x)
        n, c = layout.centres.shape[:2]
        rigs, ok = [], torch.zeros(n, c, dtype=torch.bool)
        for k in range(n):
            rig, ok[k] = camera_rig(layout.centres[k], layout.aims[k],
                                    None if layout.focals is None else layout.focals[k], self.config)
            rigs.append(rig)
        return rigs, ok


def up_vectors(centres: torch.Tensor, aims: torch.Tensor) -> torch.Tensor:
    """``(C, 3)`` world up (z) for each camera, or x for one looking (nearly) straight up or down."""
    axis = aims - centres
    axis = axis / axis.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    z = torch.tensor([0.0, 0.0, 1.0], dtype=DTYPE).expand_as(axis)
    x = torch.tensor([1.0, 0.0, 0.0], dtype=DTYPE).expand_as(axis)
    return torch.where((axis[:, 2].abs() > 0.99)[:, None], x, z)


def min_focal(width: int) -> float:
    """The shortest focal length (pixels) allowed for an image ``width`` pixels wide (:data:`MAX_FOV_DEG`)."""
    return (width / 2) / math.tan(math.radians(MAX_FOV_DEG) / 2)


def camera_rig(centres: torch.Tensor, aims: torch.Tensor, focals: torch.Tensor | None,
               config: PlanConfig) -> tuple[Rig, torch.Tensor]:
    """One candidate's rig from ``(C, 3)`` centres and aim points and ``(C,)`` searched focal lengths (None: fitted),
    and ``(C,)`` whether each camera is feasible (see the module's docstring)."""
    c = centres.shape[0]
    aims = torch.where(((aims - centres).norm(dim=-1) < 1e-6)[:, None], aims + torch.tensor([0.0, 0.0, -1.0],
                                                                                            dtype=DTYPE), aims)
    R = look_at_rotation(centres, aims, up_vectors(centres, aims))
    corners = box_corners(config.active)
    depth = torch.einsum("cj,nj->cn", R[:, 2], corners) - (R[:, 2] * centres).sum(-1, keepdim=True)  # (C, 8)
    in_front = depth.amin(-1) >= MIN_DEPTH_M
    fitted = torch.full((c,), min_focal(config.image_size[0]), dtype=DTYPE)
    if bool(in_front.any()):
        fitted[in_front] = fit_focal(centres[in_front], R[in_front], corners, config.image_size)
    if focals is None or config.lens_range is None:
        ok = in_front & (fitted >= min_focal(config.image_size[0]))
        focal = fitted
    else:
        ok = in_front & (fitted >= config.lens_range[0])
        focal = torch.minimum(focals.to(DTYPE), fitted)  # zoom out to keep the area in view
    names = [f"cam{i}" for i in range(c)]
    return make_rig(names, centres, aims, up_vectors(centres, aims), focal.clamp_min(1.0).tolist(),
                    config.image_size), ok
