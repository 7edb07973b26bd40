"""Camera arrangements of the paper's studio (a 4 m x 4 m active area centred on the origin).

Presets (names combine with ``+``, e.g. ``P1+top`` is five cameras):

* ``P1``, ``P2``: four cameras 1 m above the floor, on a 1 m grid, well spread
  (their viewing lines are about 45 degrees apart over a half-turn, no two facing
  each other), optical axes converging at the centre of the gait cycle (0, 0, 1).
* ``P3``: like P1 but two of the optical axes only 9.5 degrees apart, the kind of
  arrangement the paper found worse.
* ``ORT``: the paper's ORT (its section 4.2): P1's cameras, lenses and
  geometry translated with the subject at every frame, so the optical axes
  always converge on the model ("equivalent to moving the cameras, the center
  of the model being always in the same position"); a *moving* rig, one
  :class:`Rig` per frame.
* ``ORT90``: our earlier reading of ORT: four cameras 90 degrees apart, 6 m from
  the subject and 1 m high, following the subject, with one wide lens for the
  whole area (two opposite pairs see nearly the same outlines).
* ``TRI``: three cameras 120 degrees apart.
* ``top``: one camera 4 m above the floor over the centre, optical axis vertical.

Every camera's focal length is chosen so that the whole active area up to
2.2 m high (:data:`STUDIO_BOUNDS`) projects inside its image with a 4-pixel
margin. ORT keeps P1's focal lengths (the subject stays where P1 sees it
best); ORT90's one focal length is the largest that keeps the area in view at
every frame of the motion it follows.
"""

from __future__ import annotations

import itertools
import math

import torch

from torchcap.cameras import DTYPE, Rig, RigBatch, look_at_rotation, make_rig, perspective, project
from torchcap.errors import TorchcapError

#: (x0, y0, z0, x1, y1, z1) of the active volume, metres.
STUDIO_BOUNDS = (-2.0, -2.0, 0.0, 2.0, 2.0, 2.2)
GAIT_CENTRE = (0.0, 0.0, 1.0)
CAMERA_HEIGHT = 1.0
IMAGE_SIZE = (512, 512)
MARGIN_PX = 4.0

# Fixed rigs: camera positions on a 1 m grid in the plane z = 1 m.
_PLANAR = {
    "P1": [(6, 0), (0, 6), (-4, -4), (4, -4)],
    "P2": [(6, 2), (-2, 6), (-3, -6), (6, -3)],
    "P3": [(6, 0), (6, 1), (0, 6), (-4, -4)],
    "TRI": [(6, 0), (-3, 5), (-3, -5)],
}
ORT_DISTANCE = 6.0
ORT_ANGLES = (math.pi / 4, 3 * math.pi / 4, 5 * math.pi / 4, 7 * math.pi / 4)
TOP_HEIGHT = 4.0


def box_corners(bounds=STUDIO_BOUNDS) -> torch.Tensor:
    """``(8, 3)`` corners of an axis-aligned box ``(x0, y0, z0, x1, y1, z1)``."""
    lo, hi = bounds[:3], bounds[3:]
    return torch.tensor(list(itertools.product(*zip(lo, hi, strict=True))), dtype=DTYPE)


def fit_focal(centres: torch.Tensor, R: torch.Tensor, points: torch.Tensor, size=IMAGE_SIZE,
              margin=MARGIN_PX) -> torch.Tensor:
    """Largest focal length (pixels) per camera that keeps ``points`` inside the image.

    Args:
        centres: ``(C, 3)``; R: ``(C, 3, 3)`` world-to-camera; points: ``(N, 3)``, all in front.

    Returns:
        ``(C,)`` focal lengths for a centred principal point.
    """
    cam = torch.einsum("cij,cnj->cni", R, points[None] - centres[:, None])  # (C, N, 3)
    if bool((cam[..., 2] <= 0).any()):
        raise ValueError("a point to fit lies behind a camera")
    xy = perspective(cam).abs().amax(1)  # (C, 2)
    half = torch.tensor([(size[0] - 1) / 2 - margin, (size[1] - 1) / 2 - margin], dtype=DTYPE)
    return (half / xy).amin(-1)


def _planar(name: str, size) -> Rig:
    xy = _PLANAR[name]
    centres = torch.tensor([(x, y, CAMERA_HEIGHT) for x, y in xy], dtype=DTYPE)
    targets = torch.tensor([GAIT_CENTRE] * len(xy), dtype=DTYPE)
    ups = torch.tensor([(0.0, 0.0, 1.0)] * len(xy), dtype=DTYPE)
    R = look_at_rotation(centres, targets, ups)
    focals = fit_focal(centres, R, box_corners(), size)
    names = [f"{name}_{i}" for i in range(len(xy))]
    return make_rig(names, centres, targets, ups, focals.tolist(), size)


def _top(size) -> Rig:
    centre = torch.tensor([[0.0, 0.0, TOP_HEIGHT]], dtype=DTYPE)
    target = torch.tensor([[0.0, 0.0, 0.0]], dtype=DTYPE)
    up = torch.tensor([[1.0, 0.0, 0.0]], dtype=DTYPE)
    focal = fit_focal(centre, look_at_rotation(centre, target, up), box_corners(), size)
    return make_rig(["top"], centre, target, up, focal.tolist(), size)


def _ort_geometry(subjects: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Camera centres, targets, ups ``(S, 4, 3)`` for subject root positions ``(S, 3)``."""
    dirs = torch.tensor([(math.cos(a), math.sin(a), 0.0) for a in ORT_ANGLES], dtype=DTYPE)
    targets = subjects[:, None, :].expand(-1, 4, -1).clone()
    targets[..., 2] = CAMERA_HEIGHT
    centres = targets + ORT_DISTANCE * dirs[None]
    ups = torch.tensor([0.0, 0.0, 1.0], dtype=DTYPE).expand_as(centres)
    return centres, targets, ups


def _ort_focal(subjects: torch.Tensor, size) -> float:
    """One focal for every ORT camera that sees the whole area at every subject position ``(T, 3)``."""
    centres, targets, ups = (x.reshape(-1, 3) for x in _ort_geometry(subjects))
    R = look_at_rotation(centres, targets, ups)
    return float(fit_focal(centres, R, box_corners(), size).min())


def ort90_rigs(subjects: torch.Tensor, size=IMAGE_SIZE) -> list[Rig]:
    """The following ORT90 rig at each frame, for subject (root) positions ``(T, 3)``."""
    subjects = subjects.to(DTYPE)
    focal = _ort_focal(subjects, size)
    centres, targets, ups = _ort_geometry(subjects)
    names = [f"ORT90_{i}" for i in range(4)]
    return [make_rig(names, c, tg, u, [focal] * 4, size) for c, tg, u in zip(centres, targets, ups, strict=True)]


def ort_rigs(subjects: torch.Tensor, size=IMAGE_SIZE) -> list[Rig]:
    """The paper's ORT at each frame: P1 translated in the floor plane by the subject's root ``(T, 3)`` less the
    gait centre, so its axes meet at the model; P1's focal lengths."""
    p1 = _planar("P1", size)
    shift = subjects.to(DTYPE).clone()
    shift[:, 2] = 0.0  # the cameras stay at their height
    shift[:, :2] -= torch.tensor(GAIT_CENTRE[:2], dtype=DTYPE)
    names = [f"ORT_{i}" for i in range(len(p1))]
    rigs = []
    for d in shift:
        t = p1.t - (p1.R @ d)  # centre c + d: t = -R (c + d)
        rigs.append(Rig(names, p1.K.clone(), p1.R.clone(), t, p1.dist.clone(), p1.sizes.clone()))
    return rigs


PRESETS = ("P1", "P2", "P3", "ORT", "ORT90", "TRI", "top")
MOVING = ("ORT", "ORT90")


def is_moving(spec: str) -> bool:
    """Whether the rig named ``spec`` moves with the subject (contains ``ORT`` or ``ORT90``)."""
    return any(p in MOVING for p in preset_parts(spec))


def preset_parts(spec: str) -> list[str]:
    """The preset names of a rig spec joined by "+" (``"P1+top"`` -> ``["P1", "top"]``), validated."""
    parts = [p.strip() for p in spec.split("+")]
    for p in parts:
        if p not in PRESETS:
            raise TorchcapError(f"unknown rig preset {p!r} in {spec!r}; presets are {', '.join(PRESETS)} "
                                "(combine with '+')")
    if len(set(parts)) != len(parts):
        raise TorchcapError(f"rig {spec!r} names a preset twice")
    if sum(p in MOVING for p in parts) > 1:
        raise TorchcapError(f"rig {spec!r} combines two moving rigs ({', '.join(MOVING)}); use one")
    return parts


def preset_rigs(spec: str, poses: torch.Tensor, size=IMAGE_SIZE) -> list[Rig]:
    """The rig named ``spec`` at every frame of ``poses`` ``(T, 32)``: ``T`` rigs.

    Fixed presets give the same rig ``T`` times; ``ORT`` follows the root.
    """
    frames = poses.shape[0]
    fixed: list[Rig] = []
    moving = None
    for part in preset_parts(spec):
        if part in MOVING:
            moving = (ort_rigs if part == "ORT" else ort90_rigs)(poses[:, 0:3], size)
        elif part == "top":
            fixed.append(_top(size))
        else:
            fixed.append(_planar(part, size))
    still = None
    for rig in fixed:
        still = rig if still is None else still + rig
    if moving is None:
        assert still is not None  # preset_parts gives at least one part
        return [still] * frames
    return [m if still is None else m + still for m in moving]


def preset(spec: str, size=IMAGE_SIZE) -> Rig:
    """A fixed rig by name (``ORT`` needs the subject's path: use :func:`preset_rigs`)."""
    if is_moving(spec):
        raise TorchcapError(f"rig {spec!r} follows the subject; it needs a motion (preset_rigs)")
    return preset_rigs(spec, torch.zeros(1, 32, dtype=DTYPE), size)[0]


def sees_box(rig: Rig, bounds=STUDIO_BOUNDS) -> torch.Tensor:
    """``(C,)`` booleans: the camera sees the whole box (corners in front and inside the image)."""
    uv, depth = project(box_corners(bounds)[None], RigBatch.stack([rig]))
    w, h = rig.sizes[:, 0, None].to(DTYPE), rig.sizes[:, 1, None].to(DTYPE)
    u, v = uv[0, ..., 0], uv[0, ..., 1]
    inside = (u >= -0.5) & (u < w - 0.5) & (v >= -0.5) & (v < h - 0.5) & (depth[0] > 0)
    return inside.all(-1)
