"""Cameras from known points: the paper's provision for real cameras (Tsai's model, calibrated from surveyed points).

Each camera is estimated on its own from the world positions of a calibration object's markers and the pixels
where it sees them:

1. a linear estimate (DLT, Hartley-normalised) of its projection matrix, inside RANSAC over minimal samples of 6,
   so that a mislabelled marker cannot pull the estimate (:func:`dlt`, :func:`ransac`), split into intrinsics and
   extrinsics by an RQ decomposition (:func:`decompose`);
2. OpenCV's ``calibrateCamera`` seeded with those intrinsics refines focal lengths, principal point, the chosen
   distortion terms and the pose together by Levenberg-Marquardt (:func:`refine`);
3. the marker with the largest residual is dropped while it exceeds :func:`outlier_threshold`, refitting each
   time.

With known intrinsics (``--intrinsics``) only the pose is estimated (``solvePnPRansac`` then ``solvePnPRefineLM``),
which also serves coplanar objects; a known fisheye lens's pixels are undistorted first. The conventions are
OpenCV's, as everywhere in :mod:`torchcap.cameras`.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from torchcap.cameras.rig import DTYPE, Rig
from torchcap.errors import TorchcapError

MIN_POINTS = 6
#: distortion models: which of OpenCV's (k1, k2, p1, p2, k3) are estimated
MODELS = {"none": (), "k1": ("k1",), "k1k2": ("k1", "k2"), "full": ("k1", "k2", "p1", "p2", "k3")}
#: world points whose spread across their plane is this small a fraction of their extent are coplanar
COPLANAR = 1e-3
#: RANSAC: minimal-sample draws, and the inlier threshold as a fraction of the image diagonal (loose: the
#: linear model has no distortion)
RANSAC_DRAWS = 300
RANSAC_FRACTION = 0.01


@dataclass
class CameraFit:
    """One camera's estimate and how well it explains its markers."""

    name: str
    size: tuple[int, int]
    K: np.ndarray  # (3, 3)
    dist: np.ndarray  # (5,) k1, k2, p1, p2, k3
    rvec: np.ndarray  # (3,) Rodrigues, world to camera
    tvec: np.ndarray  # (3,) world to camera, metres
    used: list[str]
    dropped: list[str] = field(default_factory=list)
    residuals: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (N,) pixels, of the used markers
    fisheye: bool = False  # OpenCV's fisheye model (known intrinsics only)

    @property
    def rms(self) -> float:
        return float(np.sqrt(np.mean(self.residuals ** 2)))

    @property
    def max_px(self) -> float:
        return float(self.residuals.max())

    @property
    def centre(self) -> np.ndarray:
        import cv2

        R, _ = cv2.Rodrigues(self.rvec)
        return -R.T @ self.tvec


# --- files -----------------------------------------------------------------------------------


def _rows(path: Path, columns: tuple[str, ...]) -> list[tuple[str, list[float], int]]:
    """``(id, numbers, line)`` of a CSV file with a header naming ``columns`` (id first)."""
    if not path.is_file():
        raise TorchcapError(f"{path} not found")
    try:
        with path.open(newline="") as handle:
            reader = csv.reader(handle)
            header = [h.strip().lower() for h in next(reader, [])]
            if header[:len(columns)] != list(columns):
                raise TorchcapError(f"{path}: the header must be {','.join(columns)}, got {','.join(header)}")
            out = []
            for line, row in enumerate(reader, start=2):
                if not row or not "".join(row).strip():
                    continue
                if len(row) < len(columns):
                    raise TorchcapError(f"{path} line {line}: expected {len(columns)} values, got {len(row)}")
                try:
                    numbers = [float(v) for v in row[1:len(columns)]]
                except ValueError:
                    raise TorchcapError(f"{path} line {line}: {row[1:len(columns)]} are not numbers") from None
                if not all(math.isfinite(v) for v in numbers):
                    raise TorchcapError(f"{path} line {line}: point {row[0].strip()!r} has a non-finite value")
                out.append((row[0].strip(), numbers, line))
    except UnicodeDecodeError:
        raise TorchcapError(f"{path} is not a text CSV file") from None
    return out


def _unique(rows, path: Path) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for ident, numbers, line in rows:
        if not ident:
            raise TorchcapError(f"{path} line {line}: empty id")
        if ident in out:
            raise TorchcapError(f"{path} line {line}: point {ident!r} appears twice")
        out[ident] = np.asarray(numbers, float)
    return out


def read_world(path: str | Path) -> dict[str, np.ndarray]:
    """``{id: (3,) metres}`` from an ``id,x,y,z`` CSV file."""
    path = Path(path)
    points = _unique(_rows(path, ("id", "x", "y", "z")), path)
    if not points:
        raise TorchcapError(f"{path} holds no point")
    return points


def read_pixels(path: str | Path, world: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``{id: (2,) pixels}`` of one camera from an ``id,u,v`` CSV file; every id must be in ``world``."""
    path = Path(path)
    pixels = _unique(_rows(path, ("id", "u", "v")), path)
    unknown = sorted(set(pixels) - set(world))
    if unknown:
        raise TorchcapError(f"{path}: point(s) {', '.join(unknown[:5])} are not in the world points")
    return pixels


def pixel_files(folder: str | Path) -> dict[str, Path]:
    """``{camera name: file}`` of ``folder/<camera>.csv``, in name order."""
    folder = Path(folder)
    if not folder.is_dir():
        raise TorchcapError(f"--pixels {folder} is not a folder")
    files = {p.stem: p for p in sorted(folder.glob("*.csv"))}
    if not files:
        raise TorchcapError(f"--pixels {folder} holds no <camera>.csv file")
    return files


# --- the linear estimate ------------------------------------------------------------------------


def _normaliser(points: np.ndarray) -> np.ndarray:
    """Hartley's similarity taking ``points`` ``(N, d)`` to zero mean and mean distance sqrt(d)."""
    d = points.shape[1]
    mean = points.mean(0)
    scale = math.sqrt(d) / max(float(np.linalg.norm(points - mean, axis=1).mean()), 1e-12)
    T = np.eye(d + 1)
    T[:d, :d] *= scale
    T[:d, d] = -scale * mean
    return T


def dlt(world: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """The ``(3, 4)`` projection matrix best explaining ``pixels`` ``(N, 2)`` of ``world`` ``(N, 3)``, N >= 6,
    by the direct linear transform on normalised coordinates, scaled so that points lie in front (depth > 0)."""
    Tw, Tp = _normaliser(world), _normaliser(pixels)
    X = (Tw @ np.c_[world, np.ones(len(world))].T).T
    x = (Tp @ np.c_[pixels, np.ones(len(pixels))].T).T
    rows = []
    for Xi, (u, v, _) in zip(X, x):
        rows.append(np.r_[Xi, np.zeros(4), -u * Xi])
        rows.append(np.r_[np.zeros(4), Xi, -v * Xi])
    _, _, vt = np.linalg.svd(np.asarray(rows))
    P = np.linalg.inv(Tp) @ vt[-1].reshape(3, 4) @ Tw
    depth = (P @ np.c_[world, np.ones(len(world))].T)[2]
    return P if np.sum(depth > 0) >= np.sum(depth < 0) else -P


def decompose(P: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``K`` (positive diagonal, ``K[2, 2] = 1``), ``R`` (a rotation) and ``t`` with ``P ~ K [R | t]``."""
    from scipy.linalg import rq

    M = P[:, :3]
    scale = 1.0 if np.linalg.det(M) > 0 else -1.0  # P's sign makes depths positive; R must be proper
    K, R = rq(scale * M)
    signs = np.diag(np.sign(np.diag(K)))
    K, R = K @ signs, signs @ R
    t = np.linalg.solve(K, scale * P[:, 3])
    if np.linalg.det(R) < 0:  # the depth sign and a proper rotation disagree: a mirrored camera
        R, t = -R, -t
    return K / K[2, 2], R, t


def _reprojection(P: np.ndarray, world: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    x = P @ np.c_[world, np.ones(len(world))].T
    with np.errstate(divide="ignore", invalid="ignore"):
        err = np.linalg.norm((x[:2] / x[2]).T - pixels, axis=1)
    return np.where(x[2] > 0, err, np.inf)


def ransac(world: np.ndarray, pixels: np.ndarray, threshold: float, seed: int = 0) -> np.ndarray:
    """``(N,)`` the inliers of the DLT model with most of them over :data:`RANSAC_DRAWS` samples of 6 (ties: the
    lowest total residual), seeded; all points if no sample does better than ``MIN_POINTS`` inliers."""
    n = len(world)
    rng = np.random.default_rng(seed)
    best, best_cost = np.ones(n, bool), np.inf
    best_count = 0
    for _ in range(RANSAC_DRAWS if n > MIN_POINTS else 0):
        sample = rng.choice(n, MIN_POINTS, replace=False)
        if _flat(world[sample]):
            continue
        err = _reprojection(dlt(world[sample], pixels[sample]), world, pixels)
        inliers = err < threshold
        cost = float(np.minimum(err, threshold).sum())
        count = int(inliers.sum())
        if count > best_count or (count == best_count and cost < best_cost):
            best, best_count, best_cost = inliers, count, cost
    return best if best_count >= MIN_POINTS else np.ones(n, bool)


def _flat(points: np.ndarray) -> bool:
    s = np.linalg.svd(points - points.mean(0), compute_uv=False)
    return bool(s[0] <= 0 or s[-1] / s[0] < COPLANAR)


# --- refinement ------------------------------------------------------------------------------


def _flags(model: str, principal: str) -> int:
    import cv2

    flags = cv2.CALIB_USE_INTRINSIC_GUESS | (cv2.CALIB_FIX_PRINCIPAL_POINT if principal == "centre" else 0)
    free = MODELS[model]
    if "p1" not in free:
        flags |= cv2.CALIB_ZERO_TANGENT_DIST
    for name, fix in (("k1", cv2.CALIB_FIX_K1), ("k2", cv2.CALIB_FIX_K2), ("k3", cv2.CALIB_FIX_K3)):
        if name not in free:
            flags |= fix
    return flags


def refine(world: np.ndarray, pixels: np.ndarray, K: np.ndarray, size: tuple[int, int], model: str,
           principal: str = "centre") -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Intrinsics ``K``, distortion ``(5,)``, ``rvec`` and ``tvec`` by OpenCV's ``calibrateCamera`` (one view,
    seeded with ``K``; the terms outside ``model`` held at zero)."""
    import cv2

    K = K.copy()
    K[0, 1] = 0.0  # OpenCV's model has no skew
    if principal == "centre":  # Tsai's: the image centre (pixel centres at integers)
        K[0, 2], K[1, 2] = (size[0] - 1) / 2, (size[1] - 1) / 2
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    _, K, dist, rvecs, tvecs = cv2.calibrateCamera(
        [world.astype(np.float32)], [pixels.astype(np.float32).reshape(-1, 1, 2)], size, K,
        np.zeros(5), flags=_flags(model, principal), criteria=criteria)
    return K, np.asarray(dist, float).reshape(-1)[:5], np.asarray(rvecs[0], float).reshape(3), \
        np.asarray(tvecs[0], float).reshape(3)


def pose(world: np.ndarray, pixels: np.ndarray, K: np.ndarray, dist: np.ndarray, threshold: float
         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``rvec``, ``tvec`` and the inliers ``(N,)`` of a camera whose intrinsics are known (RANSAC, then LM)."""
    import cv2

    # SQPnP: a global solver, for flat objects (where EPnP may take the mirrored pose) and solid ones alike
    ok, rvec, tvec, inliers = cv2.solvePnPRansac(world, pixels, K, dist, reprojectionError=threshold,
                                                 iterationsCount=RANSAC_DRAWS, flags=cv2.SOLVEPNP_SQPNP)
    mask = np.zeros(len(world), bool)
    if not ok or inliers is None or len(inliers) < MIN_POINTS:
        mask[:] = True
        ok, rvec, tvec = cv2.solvePnP(world, pixels, K, dist, flags=cv2.SOLVEPNP_SQPNP)
    else:
        mask[np.asarray(inliers, dtype=np.int64).reshape(-1)] = True
    rvec, tvec = cv2.solvePnPRefineLM(world[mask], pixels[mask], K, dist, rvec, tvec)
    return np.asarray(rvec, float).reshape(3), np.asarray(tvec, float).reshape(3), mask


def residuals(world: np.ndarray, pixels: np.ndarray, K, dist, rvec, tvec) -> np.ndarray:
    """``(N,)`` reprojection errors in pixels (OpenCV's projection: the model torchcap carves with)."""
    import cv2

    projected, _ = cv2.projectPoints(world, rvec, tvec, K, dist)
    return np.linalg.norm(projected.reshape(-1, 2) - pixels, axis=1)


def fisheye_residuals(world: np.ndarray, pixels: np.ndarray, K, dist, rvec, tvec) -> np.ndarray:
    """:func:`residuals` through OpenCV's fisheye model (``dist[:4]``; its skew is ``K[0, 1] / K[0, 0]``)."""
    import cv2

    projected, _ = cv2.fisheye.projectPoints(world.reshape(-1, 1, 3), rvec, tvec, K, dist[:4],
                                             alpha=float(K[0, 1] / K[0, 0]))
    return np.linalg.norm(projected.reshape(-1, 2) - pixels, axis=1)


def normalised(pixels: np.ndarray, K: np.ndarray, dist: np.ndarray, fisheye: bool, name: str) -> np.ndarray:
    """``(N, 2)`` undistorted normalised coordinates of ``pixels`` through a known lens (torchcap's inverse).

    Raises:
        TorchcapError: a pixel the lens cannot have made (naming the camera)."""
    from torchcap.cameras.projection import pixels_to_normalised, undistort

    xy = pixels_to_normalised(torch.tensor(pixels, dtype=DTYPE)[None], torch.tensor(K, dtype=DTYPE)[None])
    try:
        xy = undistort(xy, torch.tensor(dist, dtype=DTYPE)[None], fisheye=torch.tensor([fisheye]))
    except TorchcapError as err:
        raise TorchcapError(f"camera {name}: its pixels cannot be undistorted by the --intrinsics lens: {err}"
                            ) from None
    return xy[0].numpy()


def outlier_threshold(errors: np.ndarray) -> float:
    """A marker is an outlier beyond 5 robust standard deviations of the residuals (1.4826 times their median),
    and never within 1 pixel."""
    return max(1.0, 5.0 * 1.4826 * float(np.median(errors)))


def depths(world: np.ndarray, rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    import cv2

    R, _ = cv2.Rodrigues(rvec)
    return (world @ R.T + tvec)[:, 2]


# --- one camera ----------------------------------------------------------------------------


def calibrate_camera(name: str, world: dict[str, np.ndarray], pixels: dict[str, np.ndarray], size: tuple[int, int],
                     model: str = "k1", intrinsics: tuple[np.ndarray, np.ndarray, bool] | None = None, seed: int = 0,
                     principal: str = "centre") -> CameraFit:
    """Estimate one camera (module docstring) from its ``pixels`` of the ``world`` markers.

    Args:
        size: ``(width, height)``; model: a key of :data:`MODELS`; intrinsics: ``K`` ``(3, 3)``, distortion
            ``(5,)`` and whether the lens is a fisheye, known beforehand (then only the pose is estimated; a
            fisheye camera's pixels are undistorted first and its pose found as a pinhole's without a lens).

    Raises:
        TorchcapError: too few markers, coplanar markers without intrinsics, markers all behind the camera.
    """
    ids = list(pixels)
    if len(ids) < MIN_POINTS:
        raise TorchcapError(f"camera {name}: {len(ids)} point(s) seen, at least {MIN_POINTS} are needed")
    X = np.asarray([world[i] for i in ids], float)
    x = np.asarray([pixels[i] for i in ids], float)
    threshold = RANSAC_FRACTION * math.hypot(*size)
    if intrinsics is None and _flat(X):
        raise TorchcapError(f"camera {name}: its {len(ids)} points are coplanar; a flat object calibrates a camera "
                            "only with its intrinsics known (--intrinsics FILE)")
    keep = np.ones(len(ids), bool)
    while True:
        if intrinsics is None:
            if keep.all():
                keep = ransac(X, x, threshold, seed)
            K0, _, _ = decompose(dlt(X[keep], x[keep]))
            K, dist, rvec, tvec = refine(X[keep], x[keep], K0, size, model, principal)
        elif not intrinsics[2]:
            K, dist, _ = intrinsics
            rvec, tvec, inliers = pose(X[keep], x[keep], K, dist, threshold)
            keep[np.flatnonzero(keep)[~inliers]] = False
        else:
            K, dist, _ = intrinsics
            xn = normalised(x[keep], K, dist, True, name)
            rvec, tvec, inliers = pose(X[keep], xn, np.eye(3), np.zeros(5), threshold / float(K[0, 0]))
            keep[np.flatnonzero(keep)[~inliers]] = False
        err = (fisheye_residuals if intrinsics is not None and intrinsics[2] else residuals)(
            X[keep], x[keep], K, dist, rvec, tvec)
        worst = int(np.argmax(err))
        if err[worst] <= outlier_threshold(err) or keep.sum() <= MIN_POINTS:
            break
        keep[np.flatnonzero(keep)[worst]] = False
    if keep.sum() * 2 < len(ids):  # most markers disagree with the estimate: it explains a subset by chance
        raise TorchcapError(f"camera {name}: {len(ids) - int(keep.sum())} of its {len(ids)} points disagree with the "
                            "best estimate; check the pixel ids against the world points")
    if not (depths(X[keep], rvec, tvec) > 0).any():
        raise TorchcapError(f"camera {name}: after estimation all its points lie behind it; check the pixel ids "
                            "against the world points")
    return CameraFit(name, size, K, dist, rvec, tvec, [i for i, k in zip(ids, keep) if k],
                     [i for i, k in zip(ids, keep) if not k], err, intrinsics is not None and bool(intrinsics[2]))


def calibrate(world: dict[str, np.ndarray], pixels: dict[str, dict[str, np.ndarray]],
              sizes: dict[str, tuple[int, int]], model: str = "k1",
              intrinsics: dict[str, tuple[np.ndarray, np.ndarray, bool]] | None = None, principal: str = "centre"
              ) -> list[CameraFit]:
    """Every camera of ``pixels`` (``{camera: {id: (u, v)}}``), each with its image size in ``sizes``."""
    if model not in MODELS:
        raise TorchcapError(f"--distortion must be one of {', '.join(MODELS)}, got {model!r}")
    fits = []
    for c, (name, seen) in enumerate(pixels.items()):
        known = None
        if intrinsics is not None:
            if name not in intrinsics:
                raise TorchcapError(f"camera {name}: not in the --intrinsics file (it has {', '.join(intrinsics)})")
            known = intrinsics[name]
        fits.append(calibrate_camera(name, world, seen, sizes[name], model, known, seed=c, principal=principal))
    return fits


def as_rig(fits: list[CameraFit]) -> Rig:
    """The cameras of ``fits`` as a :class:`Rig`."""
    from torchcap.rotations import rodrigues_to_matrix

    rvec = torch.tensor(np.asarray([f.rvec for f in fits]), dtype=DTYPE)
    return Rig([f.name for f in fits], torch.tensor(np.asarray([f.K for f in fits]), dtype=DTYPE),
               rodrigues_to_matrix(rvec), torch.tensor(np.asarray([f.tvec for f in fits]), dtype=DTYPE),
               torch.tensor(np.asarray([f.dist for f in fits]), dtype=DTYPE),
               torch.tensor([list(f.size) for f in fits], dtype=torch.long), rvec,
               torch.tensor([f.fisheye for f in fits]) if any(f.fisheye for f in fits) else None)
