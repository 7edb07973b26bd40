"""The commands for real cameras: ``calibrate`` (cameras from known points), ``masks`` (silhouettes from pictures),
and what ``render --images`` adds to a render folder (the pictures, plates and calibration object of a shoot).

Kept apart from :mod:`torchcap.cli`, which registers them, so that each command imports only what it needs.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from torchcap.errors import TorchcapError

#: how noisy the detections of the calibration object's markers are (pixels; the object: imaging.target)
TARGET_NOISE_PX = 0.2


# --- render --images ---------------------------------------------------------------------------


class ShootWriter:
    """Writes a render folder's ``images/``, ``background/`` and ``target/`` (``render --images``)."""

    def __init__(self, out: Path, body, rig, poses, seed: int = 0):
        from torchcap.imaging.studio import Studio

        self.out, self.rig = out, rig
        self.studio = Studio(body, rig, seed)
        for name in rig.names:
            (out / "images" / name).mkdir(parents=True, exist_ok=True)
        (out / "background").mkdir(exist_ok=True)
        for name, plate in zip(rig.names, self.studio.backgrounds()):
            _write_rgb(plate, out / "background" / f"{name}.png")
        self.markers = self._write_target(poses, seed)

    def _write_target(self, poses, seed: int) -> int:
        from torchcap.imaging.target import detect, studio_object, write_target

        middle = poses[:, :2].mean(0)  # the object stands where the subject moves
        points = studio_object((float(middle[0]), float(middle[1])))
        write_target(self.out / "target", points, self.rig, detect(points, self.rig, TARGET_NOISE_PX, seed))
        return len(points)

    def write(self, silhouettes, poses, rigs, frames: list[int]) -> None:
        """Photograph one chunk: ``silhouettes`` ``(T, C, H, W)`` exact, of ``poses`` ``(T, P)``."""
        from torchcap.io import frame_name

        images = self.studio.photographs(poses, silhouettes, rigs, frames)
        for t, frame in enumerate(frames):
            for c, name in enumerate(self.rig.names):
                w, h = (int(s) for s in self.rig.sizes[c])
                _write_rgb(images[t, c, :h, :w], self.out / "images" / name / f"{frame_name(frame)}.png")

    def summary(self) -> str:
        return (f"  images: shaded pictures in {self.out / 'images'}, empty plates in {self.out / 'background'}, a "
                f"calibration object of {self.markers} markers in {self.out / 'target'} (detections with "
                f"{TARGET_NOISE_PX:g} px noise)")


def _write_rgb(image, path: Path) -> None:
    import cv2

    if not cv2.imwrite(str(path), image[..., ::-1], [cv2.IMWRITE_PNG_COMPRESSION, 1]):
        raise TorchcapError(f"cannot write {path}")


def render_rigs(args: argparse.Namespace, poses) -> tuple[list, bool]:
    """The rig at every frame of ``render``'s ``--rig`` (a preset, or a calibration file: its sizes, not
    ``--size``) and whether it moves."""
    from torchcap.cameras import presets
    from torchcap.sweep.config import _is_path, fixed_rig

    if _is_path(args.rig):
        if args.size is not None:
            raise TorchcapError(f"--size: the calibration {args.rig} gives each camera's image size; leave --size out")
        return [fixed_rig(args.rig)] * poses.shape[0], False
    size = (512, 512) if args.size is None else tuple(args.size)
    return presets.preset_rigs(args.rig, poses, size), presets.is_moving(args.rig)


# --- calibrate ------------------------------------------------------------------------------------


def cmd_calibrate(args: argparse.Namespace) -> int:
    """Estimate every camera from a calibration object's known points and write the calibration."""
    from torchcap.cameras.calibration import write_calibration
    from torchcap.cameras.estimate import as_rig, calibrate, pixel_files, read_pixels, read_world
    from torchcap.outputs import output_file

    out = output_file(args.out, (".toml",))
    world = read_world(args.points)
    files = pixel_files(args.pixels)
    pixels = {name: read_pixels(path, world) for name, path in files.items()}
    sizes = _sizes(args, list(files))
    intrinsics = _intrinsics(args.intrinsics) if args.intrinsics else None
    fits = calibrate(world, pixels, sizes, args.distortion, intrinsics, args.principal)
    rows: list[dict] = [{"camera": f.name, "points": len(f.used), "dropped": f.dropped, "rms_px": round(f.rms, 4),
             "max_px": round(f.max_px, 4), "focal_px": [round(float(f.K[0, 0]), 3), round(float(f.K[1, 1]), 3)],
             "principal_px": [round(float(f.K[0, 2]), 3), round(float(f.K[1, 2]), 3)],
             "distortion": [round(float(d), 6) for d in f.dist], "centre_m": [round(float(v), 5) for v in f.centre]}
            for f in fits]
    if args.json:
        print(json.dumps(rows, indent=1))
    else:
        print(f"calibrated {len(fits)} camera(s) from {len(world)} known points ({args.points}); distortion "
              f"{args.distortion}, principal point {args.principal}")
        print(f"{'camera':>12} {'points':>6} {'rms_px':>7} {'max_px':>7} {'focal_px':>9} {'centre (m)':>26}  dropped")
        for r in rows:
            c = r["centre_m"]
            print(f"{r['camera']:>12} {r['points']:>6} {r['rms_px']:>7.3f} {r['max_px']:>7.3f} "
                  f"{r['focal_px'][0]:>9.2f} {f'({c[0]:.3f}, {c[1]:.3f}, {c[2]:.3f})':>26}  "
                  f"{', '.join(r['dropped']) or '-'}")
    bad = [f for f in fits if f.rms > args.max_rms]
    if bad:
        raise TorchcapError("reprojection RMS above --max-rms " + f"{args.max_rms:g} px: "
                            + ", ".join(f"camera {f.name} {f.rms:.3g} px" for f in bad)
                            + f"; {out} not written (check the pixel ids, or allow more with --max-rms)")
    write_calibration(as_rig(fits), out)
    if not args.json:
        print(f"wrote {out}")
    return 0


def _sizes(args: argparse.Namespace, names: list[str]) -> dict[str, tuple[int, int]]:
    """Each camera's image size: ``--size`` for all, or its first picture in ``--images``."""
    if args.size is not None:
        return {n: (args.size[0], args.size[1]) for n in names}
    if args.images is None:
        raise TorchcapError("give the image size: --size W H, or --images DIR (a folder of pictures or a video per "
                            "camera)")
    from torchcap.imaging.sources import find_images

    cameras = find_images(args.images)
    missing = [n for n in names if n not in cameras]
    if missing:
        raise TorchcapError(f"camera(s) {', '.join(missing)} have pixels but no pictures in --images {args.images}")
    return {n: cameras[n].size() for n in names}


def _intrinsics(path: str) -> dict:
    """``{camera: (K, dist, fisheye)}`` of a calibration file (cameras matched by name)."""
    from torchcap.cameras.formats import read_rig_file

    rig = read_rig_file(path)
    wide = rig.fisheye_mask.tolist()
    return {n: (rig.K[i].numpy().copy(), rig.dist[i].numpy().copy(), bool(wide[i])) for i, n in enumerate(rig.names)}


def add_calibrate(p) -> None:
    from torchcap.cameras.estimate import MODELS

    p.add_argument("--points", required=True, metavar="WORLD.csv",
                   help="id,x,y,z (metres) of the calibration object's feature points")
    p.add_argument("--pixels", required=True, metavar="DIR",
                   help="DIR/<camera>.csv: id,u,v (pixels) of the points each camera sees (at least 6)")
    p.add_argument("--out", required=True, help="the calibration to write (.toml, anipose format)")
    size = p.add_mutually_exclusive_group()
    size.add_argument("--size", nargs=2, type=int, metavar=("W", "H"), help="every camera's image size")
    size.add_argument("--images", metavar="DIR", help="take each camera's image size from its pictures (as masks "
                                                      "reads them)")
    p.add_argument("--distortion", choices=list(MODELS), default="k1",
                   help="lens terms estimated: none, k1 (Tsai's one radial term, the default), k1k2, or full "
                        "(k1, k2, p1, p2, k3)")
    p.add_argument("--principal", choices=["centre", "free"], default="centre",
                   help="centre: the principal point at the image centre, as Tsai's model has it (the default: one "
                        "view of a calibration object pins it poorly, costing tenths of a degree of rotation); "
                        "free: estimated")
    p.add_argument("--intrinsics", metavar="FILE",
                   help="a calibration whose cameras' intrinsics and distortion are known (matched by name): only "
                        "the poses are estimated, which also allows a flat calibration object")
    p.add_argument("--max-rms", type=float, default=2.0, help="refuse a camera whose reprojection RMS exceeds this "
                                                               "(pixels, default 2)")
    p.add_argument("--json", action="store_true", help="print JSON instead of the table")
    p.set_defaults(func=cmd_calibrate)


# --- masks -----------------------------------------------------------------------------------------


def cmd_masks(args: argparse.Namespace) -> int:
    """Cut every camera's pictures into silhouette masks by background subtraction."""
    from torchcap.imaging.masks import run_masks
    from torchcap.imaging.segment import THRESHOLD, Segmentation
    from torchcap.outputs import output_folder

    out = output_folder(args.out)
    calib = None
    if args.calib is not None:
        from torchcap.io import first_rig

        calib = first_rig(args.calib)
    how = Segmentation(threshold=args.threshold, shadows=args.shadows, min_area=args.min_area,
                       max_hole=args.max_hole, largest=args.largest)
    run = run_masks(args.images, args.background, out, how, calib, args.frames, not args.quiet)
    threshold = THRESHOLD[args.shadows] if args.threshold is None else args.threshold
    total = sum(run.frames.values())
    print(f"cut {total} picture(s) of {len(run.frames)} camera(s) into {out} in {run.seconds:.1f} s "
          f"({total / max(run.seconds, 1e-9):.0f} per second); "
          + ("brightness and chromaticity distortion (shadows are background)" if args.shadows
             else "colour distance") + f", threshold {threshold:g}")
    for name, frames in run.frames.items():
        print(f"  {name}: {frames} frame(s), silhouette {run.area[name]:.0f} pixels on average")
    return 0


def add_masks(p) -> None:
    p.add_argument("--images", required=True, metavar="DIR",
                   help="DIR/<camera>/<frame>.png|jpg (frames numbered by file name) or DIR/<camera>.mp4|avi")
    p.add_argument("--background", required=True, metavar="DIR|median:N",
                   help="DIR/<camera>.png: an empty-studio plate per camera; or median:N, the per-pixel median of "
                        "N frames spread over each camera's sequence")
    p.add_argument("--out", required=True, help="the mask folder to write (OUT/<camera>/<frame>.png), created if "
                                                "missing")
    p.add_argument("--threshold", type=float,
                   help="colour distance (8-bit levels) beyond which a pixel is foreground (default 30), or with "
                        "--shadows the chromaticity distortion (default 18)")
    p.add_argument("--shadows", action="store_true",
                   help="tell shadows from the subject (Horprasert et al. 1999): a pixel darker than the "
                        "background but of its colour is background")
    p.add_argument("--min-area", type=int, default=20, help="drop components smaller than this (pixels, default 20)")
    p.add_argument("--max-hole", type=int, default=50, help="fill holes smaller than this (pixels, default 50)")
    p.add_argument("--largest", type=int, default=0, metavar="N",
                   help="keep only the N largest components of each mask (default: all)")
    p.add_argument("--calib", metavar="FILE", help="a calibration: refuse pictures of another size than it says")
    p.add_argument("--frames", help="frame range a:b[:step] (frame numbers; a video's are numbered from 0)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_masks)
