"""What a rig sees: each camera's position, viewing direction and field of view, the point its optical axes pass
nearest, and the volume every camera sees (what can be carved, since outside an image is outside the hull).

Conventions as in :mod:`torchcap.cameras.rig`; points are seen by a camera where they are in front of it and
project (through :func:`torchcap.cameras.projection.project`, as the carver does) onto its image.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from torchcap.cameras.presets import STUDIO_BOUNDS
from torchcap.cameras.projection import project
from torchcap.cameras.rig import DTYPE, Rig
from torchcap.errors import TorchcapError


def viewing_directions(rig: Rig) -> torch.Tensor:
    """``(C, 3)`` unit world directions of the optical axes (the camera frame's +z: the third row of ``R``)."""
    return rig.R[:, 2, :]


def fields_of_view(rig: Rig) -> torch.Tensor:
    """``(C, 2)`` horizontal and vertical fields of view (degrees) from the principal point to both image edges:
    of the undistorted pinhole, or for a fisheye camera through its lens (the angle whose image is the edge)."""
    from torchcap.cameras.projection import undistort_fisheye

    w, h = rig.sizes[:, 0].to(DTYPE), rig.sizes[:, 1].to(DTYPE)
    fx, fy, cx, cy = rig.K[:, 0, 0], rig.K[:, 1, 1], rig.K[:, 0, 2], rig.K[:, 1, 2]
    edges = torch.stack([(cx + 0.5) / fx, (w - 0.5 - cx) / fx, (cy + 0.5) / fy, (h - 0.5 - cy) / fy], -1)  # (C, 4)
    angles = torch.atan(edges)
    if bool(rig.fisheye_mask.any()):  # an edge at distorted radius d is theta off the axis, theta_d(theta) = d
        on_axis = torch.stack([edges, torch.zeros_like(edges)], -1)  # (C, 4, 2)
        wide = torch.atan(undistort_fisheye(on_axis, rig.dist)[..., 0]).nan_to_num(torch.pi / 2)
        angles = torch.where(rig.fisheye_mask[:, None], wide, angles)
    return torch.rad2deg(torch.stack([angles[:, 0] + angles[:, 1], angles[:, 2] + angles[:, 3]], -1))


def axes_meeting_point(rig: Rig) -> tuple[torch.Tensor, float] | None:
    """The point nearest all optical axes (least squares over the cameras' perpendicular distances) ``(3,)`` and
    the RMS of those distances (m); None for fewer than two cameras or axes (near) parallel."""
    if len(rig) < 2:
        return None
    d = viewing_directions(rig)
    centres = rig.centres
    across = torch.eye(3, dtype=DTYPE) - d[:, :, None] * d[:, None, :]  # (C, 3, 3) projections across each axis
    a, b = across.sum(0), (across @ centres[..., None]).sum(0)[:, 0]
    if float(torch.linalg.eigvalsh(a)[0]) < 1e-6 * len(rig):
        return None
    point = torch.linalg.solve(a, b)
    gaps = (across @ (point - centres)[..., None])[..., 0].norm(dim=-1)
    return point, float(gaps.pow(2).mean().sqrt())


def rig_point(rig: Rig, name: str) -> tuple[float, float]:
    """``(x, y)`` of :func:`axes_meeting_point`, where motions are placed under a fixed rig (``place = "rig"``);
    refused, naming the rig ``name``, where the axes do not meet."""
    meeting = axes_meeting_point(rig)
    if meeting is None:
        raise TorchcapError(f"rig {name}: its optical axes do not meet (one camera, or parallel axes); a motion "
                            "cannot be placed where they look")
    return float(meeting[0][0]), float(meeting[0][1])


def area_at(point_xy: tuple[float, float], bounds: tuple[float, ...] = STUDIO_BOUNDS) -> tuple[float, ...]:
    """The carving bounds of a motion placed under ``point_xy``: ``bounds`` (the active area, centred on the
    origin) moved there, heights unchanged."""
    x, y = point_xy
    return (bounds[0] + x, bounds[1] + y, bounds[2], bounds[3] + x, bounds[4] + y, bounds[5])


def seen_by(rig: Rig, points: torch.Tensor, margin_px: float = 0.0) -> torch.Tensor:
    """``(C, N)`` booleans: each of ``points`` ``(N, 3)`` in front of each camera and on its image (at least
    ``margin_px`` inside its edges)."""
    uv, depth = project(points[None].to(DTYPE), rig.batch())
    uv, depth = uv[0], depth[0]
    w, h = rig.sizes[:, 0, None].to(DTYPE), rig.sizes[:, 1, None].to(DTYPE)
    lo = margin_px - 0.5
    u, v = uv[..., 0], uv[..., 1]
    inside = (u >= lo) & (u <= w - 0.5 - margin_px) & (v >= lo) & (v <= h - 0.5 - margin_px)
    return inside & (depth > 0)


def touching_edge(masks: torch.Tensor, sizes: torch.Tensor) -> torch.Tensor:
    """``(T, C)`` booleans: the silhouette ``masks`` ``(T, C', H, W)`` (``C' >= C``: padded cameras are left out)
    reaches the border of its camera's own image (``sizes`` ``(C, 2)``, width and height): part of the subject may
    be outside the view, and carving cuts it."""
    out = torch.zeros(masks.shape[0], len(sizes), dtype=torch.bool)
    for c, (w, h) in enumerate(sizes.tolist()):
        m = masks[:, c, :h, :w]
        out[:, c] = m[:, 0].any(-1) | m[:, -1].any(-1) | m[:, :, 0].any(-1) | m[:, :, -1].any(-1)
    return out


def edge_warnings(names: list[str], touching: torch.Tensor) -> list[str]:
    """One line per camera whose silhouettes reach its image's edge, from :func:`touching_edge` ``(T, C)``."""
    frames = touching.shape[0]
    return [f"  warning: the silhouette reaches the edge of camera {name}'s image in {int(n)} of {frames} frames: the "
            "subject leaves its view there, and carving cuts away what it does not see (torchcap rig-info)"
            for name, n in zip(names, touching.sum(0).tolist()) if n]


@dataclass
class CommonView:
    """The volume every camera sees, sampled on a lattice.

    Attributes:
        box: ``(6,)`` ``(x0, y0, z0, x1, y1, z1)`` metres, the bounds of the seen lattice points (None if none).
        volume_m3: the seen lattice points' volume.
        floor_box: ``(4,)`` ``(x0, y0, x1, y1)`` the bounds of the floor area over which every camera sees a
            column up to a standing person's height (a subject standing there is wholly in every view), or None.
        floor: ``(X, Y)`` booleans, that area on the lattice; extent: ``(x0, x1, y0, y1)`` the lattice's (m).
        spacing: the lattice spacing (m).
    """

    box: torch.Tensor | None
    volume_m3: float
    floor_box: torch.Tensor | None
    floor: torch.Tensor
    extent: tuple[float, float, float, float]
    spacing: float


#: the most lattice points :func:`common_view` is asked for from the command line (about 2 GB of work)
MAX_LATTICE = 5e7


def default_region(rig: Rig, height: float = 1.8) -> tuple[float, ...]:
    """``(x0, y0, z0, x1, y1, z1)``: the cameras' horizontal extent (at least 1 m across), floor to the highest
    camera or ``height``."""
    c = rig.centres
    lo, hi = c[:, :2].amin(0), c[:, :2].amax(0)
    middle, half = (lo + hi) / 2, ((hi - lo) / 2).clamp_min(0.5)
    return (float(middle[0] - half[0]), float(middle[1] - half[1]), 0.0, float(middle[0] + half[0]),
            float(middle[1] + half[1]), max(float(c[:, 2].max()), height))


def common_view(rig: Rig, region: tuple[float, ...] | None = None, spacing: float = 0.05,
                height: float = 1.8) -> CommonView:
    """The volume all cameras see, on a lattice of ``spacing`` metres over ``region`` ``(x0, y0, z0, x1, y1, z1)``
    (default: :func:`default_region`), and the floor area over which a column of ``height`` metres is seen
    whole."""
    if region is None:
        region = default_region(rig, height)
    axes = [torch.arange(region[k] + spacing / 2, region[k + 3], spacing, dtype=DTYPE) for k in range(3)]
    grid = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1)  # (X, Y, Z, 3)
    seen = torch.cat([seen_by(rig, chunk).all(0) for chunk in grid.reshape(-1, 3).split(200_000)])
    seen = seen.reshape(grid.shape[:3])
    points = grid[seen]
    box = None if points.numel() == 0 else torch.cat([points.amin(0) - spacing / 2, points.amax(0) + spacing / 2])
    column = seen[:, :, axes[2] <= height].all(-1)  # (X, Y): every height up to a person's seen
    floor = grid[:, :, 0, :2][column]
    floor_box = None if floor.numel() == 0 else torch.cat([floor.amin(0) - spacing / 2, floor.amax(0) + spacing / 2])
    extent = (region[0], region[0] + spacing * len(axes[0]), region[1], region[1] + spacing * len(axes[1]))
    return CommonView(box, float(seen.sum()) * spacing ** 3, floor_box, column, extent, spacing)


#: the most lattice points :func:`carving_bounds` looks at (a coarser lattice over a larger hall: a fraction of a
#: second for the command line)
CARVING_LATTICE = 4e6


def carving_bounds(rig: Rig, voxel_size: float, spacing: float = 0.1) -> tuple[float, ...] | None:
    """Carving bounds ``(x0, y0, z0, x1, y1, z1)`` from what every camera sees: the box of :func:`common_view`
    over the cameras' extent and the active area under the axes' meeting point (where a subject is placed, in front
    of cameras that stand on one side), from the floor to the highest camera or the active area's top; padded by one
    lattice spacing (cells are judged at their centres) and rounded outward to whole voxels of ``voxel_size`` counted
    from the active area's corner (:data:`~torchcap.cameras.presets.STUDIO_BOUNDS`), so the voxels fall where a
    sweep's do. None where no point is seen by every camera."""
    meeting = axes_meeting_point(rig)
    area = STUDIO_BOUNDS if meeting is None else area_at((float(meeting[0][0]), float(meeting[0][1])))
    region = default_region(rig, area[5])
    region = tuple(min(region[k], area[k]) for k in range(3)) + tuple(max(region[k], area[k]) for k in range(3, 6))
    volume = (region[3] - region[0]) * (region[4] - region[1]) * (region[5] - region[2])
    spacing = max(spacing, (volume / CARVING_LATTICE) ** (1 / 3))  # a bounded cost in a large hall
    view = common_view(rig, region, spacing, area[5])
    if view.box is None:
        return None
    lo, hi, corner = view.box[:3] - view.spacing, view.box[3:] + view.spacing, STUDIO_BOUNDS[:3]
    lower = [c + math.floor((float(v) - c) / voxel_size + 1e-9) * voxel_size for v, c in zip(lo, corner)]
    upper = [c + math.ceil((float(v) - c) / voxel_size - 1e-9) * voxel_size for v, c in zip(hi, corner)]
    lower[2] = max(lower[2], region[2])  # nothing below the floor
    return (*lower, *upper)


def describe(rig: Rig, view: CommonView) -> list[str]:
    """Lines for ``torchcap rig-info``: a table of the cameras, the axes' meeting point and the common view."""
    centres, directions, fov = rig.centres, viewing_directions(rig), fields_of_view(rig)
    lines = [f"{len(rig)} cameras", "",
             "| camera | centre (m) | looks along | focal (px) | image | field of view (deg) |",
             "| --- | --- | --- | --- | --- | --- |"]
    for c, name in enumerate(rig.names):
        x, y, z = (float(v) for v in centres[c])
        dx, dy, dz = (float(v) for v in directions[c])
        lines.append(f"| {name} | {x:.3f}, {y:.3f}, {z:.3f} | {dx:.3f}, {dy:.3f}, {dz:.3f} | "
                     f"{float(rig.K[c, 0, 0]):.1f} | {int(rig.sizes[c, 0])}x{int(rig.sizes[c, 1])} | "
                     f"{float(fov[c, 0]):.1f} x {float(fov[c, 1]):.1f} |")
    meeting = axes_meeting_point(rig)
    lines.append("")
    if meeting is None:
        lines.append("The optical axes do not meet (one camera, or parallel axes).")
    else:
        point, rms = meeting
        distance = float(point[:2].norm())
        lines.append(f"The optical axes pass nearest ({', '.join(f'{float(v):.3f}' for v in point)}) m (RMS distance "
                     f"{rms:.3f} m), {distance:.2f} m from the world's vertical axis"
                     + ("; motions made at the origin may leave the views (place = \"rig\" moves them here)"
                        if distance > 0.5 else "") + ".")
    if view.box is None:
        lines.append("No point is seen by every camera: nothing can be carved.")
        return lines
    lines.append(f"Seen by every camera: {view.volume_m3:.2f} m^3 within [{_numbers(view.box)}] (a "
                 f"{view.spacing * 100:.0f} cm lattice); "
                 + (f"a standing subject is wholly in every view on {float(view.floor.sum()) * view.spacing ** 2:.1f} "
                    f"m^2 of floor within [{_numbers(view.floor_box)}]."
                    if view.floor_box is not None else "no floor area is seen to a standing subject's height."))
    return lines


def _numbers(values: torch.Tensor) -> str:
    return ", ".join(f"{float(v):.2f}" for v in values)


def top_view(rig: Rig, view: CommonView, path, region=None) -> None:
    """A top-view figure: cameras, their viewing directions, the axes' meeting point and the floor area every
    camera sees."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 6))
    centres, directions = rig.centres.numpy(), viewing_directions(rig).numpy()
    span = max(1.0, float(abs(centres[:, :2]).max()))
    ax.quiver(centres[:, 0], centres[:, 1], directions[:, 0], directions[:, 1], angles="xy", scale_units="xy",
              scale=1 / (0.25 * span), color="tab:blue", width=0.004)
    ax.scatter(centres[:, 0], centres[:, 1], color="tab:blue", zorder=3)
    for c, name in enumerate(rig.names):
        ax.annotate(name, (float(centres[c, 0]), float(centres[c, 1])), textcoords="offset points", xytext=(4, 4),
                    fontsize=8)
    if view.floor_box is not None:
        from matplotlib.colors import ListedColormap

        ax.imshow(view.floor.T.numpy().astype(float), origin="lower", extent=view.extent, alpha=0.35,
                  cmap=ListedColormap(["white", "tab:green"]), interpolation="nearest", zorder=0)
        ax.plot([], [], "s", color="tab:green", alpha=0.5, label="a standing subject seen by every camera")
    meeting = axes_meeting_point(rig)
    if meeting is not None:
        ax.scatter([float(meeting[0][0])], [float(meeting[0][1])], marker="x", color="tab:red", s=80,
                   label="nearest all optical axes", zorder=4)
    ax.scatter([0], [0], marker="+", color="black", s=80, label="world origin", zorder=4)
    ax.set_aspect("equal")
    ax.set_xlim(min(view.extent[0], -span) - 0.5, max(view.extent[1], span) + 0.5)
    ax.set_ylim(min(view.extent[2], -span) - 0.5, max(view.extent[3], span) + 1.5)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=3, fontsize=8)
    ax.set_title("rig, seen from above")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


__all__ = ["viewing_directions", "fields_of_view", "axes_meeting_point", "rig_point", "area_at", "seen_by",
           "touching_edge", "edge_warnings", "CommonView", "MAX_LATTICE", "default_region", "common_view",
           "CARVING_LATTICE", "carving_bounds", "describe", "top_view"]
