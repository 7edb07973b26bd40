"""Pinhole cameras with OpenCV lens distortion (or OpenCV's fisheye model), held as batched tensors.

Conventions (the one place they are written down)
-------------------------------------------------
* Extrinsics are world to camera: ``x_cam = R @ X + t``; the camera centre is ``-R^T t``.
* Camera axes are OpenCV's: x right, y down, z forward (the optical axis).
* Projection: ``(x, y) = x_cam[:2] / x_cam[2]``, then distortion with OpenCV's
  ``(k1, k2, p1, p2, k3)``, then ``(u, v, 1) = K @ (x_d, y_d, 1)``
  (:mod:`torchcap.cameras.projection` implements it, once). A *fisheye* camera
  (anipose's ``fisheye = true``, OpenCV's ``cv2.fisheye`` model) distorts instead by the
  angle off its axis: ``theta = atan(r)``, ``theta_d = theta (1 + k1 theta^2 + k2 theta^4
  + k3 theta^6 + k4 theta^8)``, ``(x_d, y_d) = (theta_d / r) (x, y)``, its ``(k1, k2, k3, k4)``
  held in the first four entries of ``dist`` (the fifth zero); like every camera here it
  sees only points in front of it (less than 90 degrees off its axis).
* Pixel (i, j) covers the unit square centred at u = i, v = j; image ``(H, W)``
  arrays are indexed ``[v, u]``. The pixel a point falls on is
  :func:`~torchcap.cameras.projection.nearest_pixel`: ``floor(u + 0.5), floor(v + 0.5)``.
* Image sizes are ``(width, height)`` as in calibration files.

Tensors are float64: calibration round trips and carving decisions at pixel
edges must not depend on float32 rounding.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

DTYPE = torch.float64


@dataclass
class Rig:
    """A set of ``C`` cameras.

    Attributes:
        names: ``C`` camera names (also the mask folder names).
        K: ``(C, 3, 3)`` intrinsics.
        R: ``(C, 3, 3)`` world-to-camera rotations.
        t: ``(C, 3)`` world-to-camera translations, metres.
        dist: ``(C, 5)`` OpenCV distortion ``(k1, k2, p1, p2, k3)``.
        sizes: ``(C, 2)`` integer image sizes ``(width, height)``.
        rvec: optional ``(C, 3)`` Rodrigues vectors of ``R`` as read from a file, kept so
            that writing the rig back reproduces the file's values exactly.
        fisheye: optional ``(C,)`` booleans, the cameras of OpenCV's fisheye model (None: none).
    """

    names: list[str]
    K: torch.Tensor
    R: torch.Tensor
    t: torch.Tensor
    dist: torch.Tensor
    sizes: torch.Tensor
    rvec: torch.Tensor | None = None
    fisheye: torch.Tensor | None = None

    def __len__(self) -> int:
        return len(self.names)

    @property
    def fisheye_mask(self) -> torch.Tensor:
        """``(C,)`` booleans: which cameras have the fisheye model."""
        return torch.zeros(len(self), dtype=torch.bool) if self.fisheye is None else self.fisheye.to(torch.bool)

    def __getitem__(self, index) -> Rig:
        if isinstance(index, int):
            idx = [index]
        elif isinstance(index, slice):
            idx = list(range(len(self)))[index]
        else:
            idx = list(index)
        sel = torch.as_tensor(idx, dtype=torch.long)
        rvec = None if self.rvec is None else self.rvec[sel]
        fisheye = None if self.fisheye is None else self.fisheye[sel]
        return Rig([self.names[i] for i in idx], self.K[sel], self.R[sel], self.t[sel], self.dist[sel],
                   self.sizes[sel], rvec, fisheye)

    def __add__(self, other: Rig) -> Rig:
        return Rig(
            self.names + other.names,
            torch.cat([self.K, other.K]),
            torch.cat([self.R, other.R]),
            torch.cat([self.t, other.t]),
            torch.cat([self.dist, other.dist]),
            torch.cat([self.sizes, other.sizes]),
            None if self.rvec is None or other.rvec is None else torch.cat([self.rvec, other.rvec]),
            None if self.fisheye is None and other.fisheye is None
            else torch.cat([self.fisheye_mask, other.fisheye_mask]),
        )

    def rotation_vectors(self) -> torch.Tensor:
        """``(C, 3)`` Rodrigues vectors of ``R`` (the file's own values when read from one)."""
        if self.rvec is not None:
            return self.rvec
        from torchcap.rotations import matrix_to_rodrigues

        return matrix_to_rodrigues(self.R)

    @property
    def centres(self) -> torch.Tensor:
        """``(C, 3)`` camera centres in the world."""
        return -(self.R.transpose(-1, -2) @ self.t[..., None])[..., 0]

    @property
    def has_distortion(self) -> bool:
        """Whether any camera has a non-zero distortion coefficient or the fisheye model (``rig[c].has_distortion``
        for one camera)."""
        return bool((self.dist != 0).any()) or bool(self.fisheye_mask.any())

    def batch(self) -> RigBatch:
        """This rig as a batch of one."""
        return RigBatch.stack([self])


@dataclass
class RigBatch:
    """``B`` rigs padded to ``C`` cameras; ``camera_mask`` marks the real ones.

    Padded cameras carry identity extrinsics and size 0 and must be ignored by
    every consumer through ``camera_mask``.
    """

    K: torch.Tensor  # (B, C, 3, 3)
    R: torch.Tensor  # (B, C, 3, 3)
    t: torch.Tensor  # (B, C, 3)
    dist: torch.Tensor  # (B, C, 5)
    sizes: torch.Tensor  # (B, C, 2) long
    camera_mask: torch.Tensor  # (B, C) bool
    names: list[list[str]] = field(default_factory=list)
    fisheye: torch.Tensor | None = None  # (B, C) bool, the fisheye cameras (None: none)

    def __len__(self) -> int:
        return self.K.shape[0]

    @property
    def n_cameras(self) -> int:
        return self.K.shape[1]

    @property
    def has_distortion(self) -> bool:
        """Whether any camera of any rig has a non-zero distortion coefficient or the fisheye model (padding has
        neither)."""
        return bool((self.dist != 0).any()) or (self.fisheye is not None and bool(self.fisheye.any()))

    @staticmethod
    def stack(rigs: list[Rig], missing=None) -> RigBatch:
        """Stack rigs of possibly different camera counts, padding to the largest; ``missing`` (per rig, ``(C_k,)``
        booleans, or a ``(B, C)`` tensor) marks cameras whose masks are missing: they are masked out as padding is,
        so the carver and the fit leave them out."""
        c_max = max(len(r) for r in rigs)
        b = len(rigs)
        K = torch.eye(3, dtype=DTYPE).repeat(b, c_max, 1, 1)
        R = torch.eye(3, dtype=DTYPE).repeat(b, c_max, 1, 1)
        t = torch.zeros(b, c_max, 3, dtype=DTYPE)
        t[..., 2] = 1.0
        dist = torch.zeros(b, c_max, 5, dtype=DTYPE)
        sizes = torch.zeros(b, c_max, 2, dtype=torch.long)
        mask = torch.zeros(b, c_max, dtype=torch.bool)
        fisheye = torch.zeros(b, c_max, dtype=torch.bool)
        for i, rig in enumerate(rigs):
            c = len(rig)
            K[i, :c], R[i, :c], t[i, :c], dist[i, :c] = rig.K, rig.R, rig.t, rig.dist
            sizes[i, :c] = rig.sizes
            fisheye[i, :c] = rig.fisheye_mask
            mask[i, :c] = True if missing is None else ~torch.as_tensor(missing[i], dtype=torch.bool)[:c]
        return RigBatch(K, R, t, dist, sizes, mask, [list(r.names) for r in rigs],
                        fisheye if bool(fisheye.any()) else None)

    def index(self, rows: torch.Tensor) -> RigBatch:
        """Rows ``rows`` (``(B',)`` long) of the batch."""
        names = [self.names[i] for i in rows.tolist()] if self.names else []
        return RigBatch(self.K[rows], self.R[rows], self.t[rows], self.dist[rows], self.sizes[rows],
                        self.camera_mask[rows], names, None if self.fisheye is None else self.fisheye[rows])


# --- construction ------------------------------------------------------------------------------


def look_at_rotation(centre: torch.Tensor, target: torch.Tensor, up: torch.Tensor) -> torch.Tensor:
    """World-to-camera rotation ``(*, 3, 3)`` of a camera at ``centre`` looking at ``target``.

    ``up`` (world) maps to image up (camera -y). All inputs ``(*, 3)``.
    """
    z = target - centre
    z = z / z.norm(dim=-1, keepdim=True)
    down = -(up - (up * z).sum(-1, keepdim=True) * z)
    norm = down.norm(dim=-1, keepdim=True)
    if bool((norm < 1e-9).any()):
        raise ValueError("up vector is parallel to the optical axis")
    y = down / norm
    x = torch.linalg.cross(y, z, dim=-1)
    return torch.stack([x, y, z], dim=-2)


def intrinsics(focal: float, size: tuple[int, int], principal=None) -> torch.Tensor:
    """``(3, 3)`` pinhole matrix; the principal point defaults to the image centre ``((W-1)/2, (H-1)/2)``."""
    w, h = size
    cx, cy = principal if principal is not None else ((w - 1) / 2.0, (h - 1) / 2.0)
    return torch.tensor([[focal, 0.0, cx], [0.0, focal, cy], [0.0, 0.0, 1.0]], dtype=DTYPE)


def make_rig(names, centres, targets, ups, focals, size=(512, 512)) -> Rig:
    """A rig of undistorted cameras from view centres, targets and up vectors.

    Args:
        names: ``C`` names; ``centres``, ``targets``, ``ups``: ``(C, 3)``; ``focals``: ``C`` pixels.
    """
    centres = torch.as_tensor(centres, dtype=DTYPE)
    R = look_at_rotation(centres, torch.as_tensor(targets, dtype=DTYPE), torch.as_tensor(ups, dtype=DTYPE))
    t = -(R @ centres[..., None])[..., 0]
    K = torch.stack([intrinsics(float(f), size) for f in focals])
    c = len(names)
    sizes = torch.tensor([list(size)] * c, dtype=torch.long)
    return Rig(list(names), K, R, t, torch.zeros(c, 5, dtype=DTYPE), sizes)
