"""The ``torchcap`` command: thin wrappers that parse, call the library and write.

A user's mistake (bad file, option or value) ends with ``torchcap: error: ...``
and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings
from pathlib import Path

from torchcap.errors import TorchcapError


def _positive_rate(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number of frames per second, got {text!r}") from None
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a positive number of frames per second, got {text!r}")
    return value


def _positive_size(text: str) -> int:
    value = int(text)
    if value <= 0:
        raise argparse.ArgumentTypeError("must be positive")
    return value


def _pixels(text: str) -> float:
    value = float(text)
    if not value >= 0 or value == float("inf"):
        raise argparse.ArgumentTypeError("must be a number of pixels, 0 or more")
    return value


# --- render ---------------------------------------------------------------------------------


def _motion(body, body_name: str, name: str, args: argparse.Namespace | None = None):
    """``(T, P)`` the built-in motion ``name`` of the body, or the clip file it names (brought in with the
    command's ``--fps``, ``--skeleton``, ``--place`` and ``--joints``), moved under the rig with ``--place rig``;
    an unknown name lists the body's motions."""
    from torchcap import bodies, motions

    if motions.is_file(name):
        return _placed(motions.poses(body, _motion_spec(name, args)), body, args)
    known = bodies.motion_names(body_name)
    if name not in known:
        raise TorchcapError(f"unknown motion {name!r} for the {body_name} body; choose from {', '.join(known)} "
                            "or give a .bvh or .amc file")
    return _placed(body.motion(name), body, args)


def _placed(poses, body, args: argparse.Namespace | None):
    """``poses`` with ``--place rig`` moved as a sweep's ``place = "rig"`` moves them: the path centred under the
    point the ``--rig``'s optical axes pass nearest, heights unchanged; otherwise as they are."""
    if args is None or getattr(args, "place", None) != "rig":
        return poses
    from torchcap.cameras.coverage import rig_point
    from torchcap.motions import at_rig
    from torchcap.sweep.config import fixed_rig

    if getattr(args, "rig", None) is None:  # mesh, export: no cameras to place the motion under
        raise TorchcapError("--place rig moves a motion under a rig's cameras: it is for render (with --rig)")
    try:
        point = rig_point(fixed_rig(args.rig, ".", tuple(getattr(args, "size", None) or (512, 512))), args.rig)
    except TorchcapError as err:
        raise TorchcapError(f"--place rig: {err}") from None
    return at_rig(poses, point, body.chain.position_params)


def _clip_summary(args: argparse.Namespace, body) -> list[str]:
    """What retargeting did to a clip given as ``--motion`` (error, clamped joints), for a command's summary."""
    from torchcap import motions

    if getattr(args, "motion", None) is None or not motions.is_file(args.motion):
        return []
    result = motions.load(body, _motion_spec(args.motion, args))
    if result.exact:
        return ["  a torchcap BVH of this body: postures read from its channels"]
    clamped = (f"{result.clamped_frames} of {result.poses.shape[0]} frames clamped to the joint limits (by up to "
               f"{max(deg for _, deg in result.clamped.values()):.1f} degrees; torchcap motion-info says which)"
               if result.clamped else "every posture within the joint limits")
    return [f"  retargeted by the {result.scheme} names: error {float(result.error_mm.mean()):.1f} mm, {clamped}"]


def _motion_spec(path: str, args: argparse.Namespace | None):
    """The :class:`torchcap.motions.MotionSpec` of a clip named on the command line."""
    from torchcap import motions

    table: dict = {"file": path}
    for key in ("fps", "skeleton", "place"):
        if args is not None and getattr(args, key, None) is not None:
            table[key] = getattr(args, key)
    if args is not None and getattr(args, "joints", None) is not None:
        table["joints"] = _joints_file(args.joints)
    return motions.parse(table, ".", "--motion")


def _joints_file(path: str) -> dict:
    """``--joints FILE.toml``: a table ``landmark = "joint name"``."""
    import tomllib

    try:
        raw = tomllib.loads(Path(path).read_text())
    except OSError as err:
        raise TorchcapError(f"--joints: cannot read {path}: {err.strerror or err}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise TorchcapError(f"--joints: {path} is not valid TOML: {err}") from None
    return raw.get("joints", raw)


def _postures(args: argparse.Namespace, body):
    """What ``--motion`` or ``--poses`` names, cut to ``--frames``: a label, the frame numbers and ``(T, P)``."""
    from torchcap.io import parse_frames, read_poses, select_frames

    if args.poses is not None:
        if getattr(args, "place", None) == "rig":  # written postures are where they were: moving them is a new motion
            raise TorchcapError(f"--place rig moves a --motion; the postures of --poses {args.poses} stay "
                                "where they are")
        frame_ids, poses = read_poses(args.poses, args.body)
        if not frame_ids:
            raise TorchcapError(f"--poses {args.poses} holds no frame")
        if len(set(frame_ids)) != len(frame_ids):
            twice = sorted({f for f in frame_ids if frame_ids.count(f) > 1})
            raise TorchcapError(f"--poses {args.poses} holds frame(s) {', '.join(map(str, twice[:5]))} twice")
        chosen = select_frames(frame_ids, args.frames)
        return str(args.poses), chosen, poses[[frame_ids.index(f) for f in chosen]]
    poses = _motion(body, args.body, args.motion, args)
    frame_ids = list(range(poses.shape[0]))
    sel = parse_frames(args.frames)
    if sel is not None:
        frame_ids = frame_ids[sel]
        if not frame_ids:
            raise TorchcapError(f"--frames {args.frames} selects no frame of {args.motion} ({poses.shape[0]} frames)")
        poses = poses[frame_ids]
    return args.motion, frame_ids, poses


def cmd_render(args: argparse.Namespace) -> int:
    """Render a motion (or a poses file) into the layout of :mod:`torchcap.io` and print a summary."""
    import torch

    from torchcap import conditions
    from torchcap.bodies import make
    from torchcap.cameras.calibration import write_calibration
    from torchcap.cameras.coverage import edge_warnings, touching_edge
    from torchcap.cli_real import ShootWriter, render_rigs
    from torchcap.io import frame_name, write_mask, write_poses
    from torchcap.outputs import output_folder
    from torchcap.progress import bar

    out = output_folder(args.out)
    body = make(args.body)
    source, frame_ids, poses = _postures(args, body)
    condition = _render_condition(args)
    rigs, moving = render_rigs(args, poses)
    if args.images and moving:
        raise TorchcapError(f"--images: the rig {args.rig} follows the subject, so its cameras have no background "
                            "plate; take a fixed rig")
    given = conditions.calibrated(rigs, condition, args.rig)  # what the studio's calibration says
    (out / "masks").mkdir(parents=True, exist_ok=True)
    write_calibration(given[0], out / "calibration.toml")
    if given is not rigs:
        write_calibration(rigs[0], out / "calibration_true.toml")
    shoot = ShootWriter(out, body, rigs[0], poses) if args.images else None
    if moving:
        (out / "calibration").mkdir(exist_ok=True)
        for f, rig in zip(frame_ids, given):
            write_calibration(rig, out / "calibration" / f"{frame_name(f)}.toml")
    motion, at = _whole_motion(args, body, frame_ids)  # an unsynchronised camera sees between the frames
    write_poses(poses, out / "poses.csv", frame_ids, body=args.body)
    for name in rigs[0].names:
        (out / "masks" / name).mkdir(exist_ok=True)
    start = time.perf_counter()
    seconds = 0.0
    pixels, edges = [], []
    missing = 0
    with bar(len(frame_ids), "render", not args.quiet) as shown:
        for i in range(0, len(frame_ids), 8):  # render and write in chunks: memory stays small
            t0 = time.perf_counter()
            sil = conditions.render(body, motion, at[i:i + 8], rigs[i:i + 8], condition, args.rig)
            clean = sil
            seen = conditions.apply(sil, rigs[i:i + 8], condition, args.rig, source, frame_ids[i:i + 8])
            sil = seen.masks
            seconds += time.perf_counter() - t0
            if shoot is not None:  # photographed before the mask conditions: they model segmentation's errors
                shoot.write(clean, poses[i:i + 8], rigs[i:i + 8], frame_ids[i:i + 8])
            missing += int(seen.missing.sum())
            for k in range(sil.shape[0]):
                for c, name in enumerate(rigs[0].names):
                    if seen.missing[k, c]:
                        continue  # a missing mask is a missing file, as a real studio's would be
                    w, h = (int(s) for s in rigs[i + k].sizes[c])
                    write_mask(sil[k, c, :h, :w], out / "masks" / name / f"{frame_name(frame_ids[i + k])}.png")
            pixels.append(sil.sum((2, 3)).to(torch.float64))
            edges.append(touching_edge(sil, rigs[i].sizes) & ~seen.missing)
            shown.update(sil.shape[0])
    total = time.perf_counter() - start
    volume = body.true_volume(poses)
    pix = torch.cat(pixels)
    print(f"rendered {source} ({args.body} body): {len(frame_ids)} frames x {len(rigs[0])} cameras ({args.rig}) "
          f"at {_sizes_text(rigs[0])} into {out}")
    print(f"  render {1000 * seconds / len(frame_ids):.1f} ms per frame (all cameras), {total:.1f} s with PNG writing")
    print(f"  silhouette pixels per camera: mean {pix.mean():.0f}, min {pix.min():.0f}, max {pix.max():.0f}")
    print(f"  true dummy volume: mean {volume.mean():.5f} m^3 (min {volume.min():.5f}, max {volume.max():.5f})")
    for line in _clip_summary(args, body) + edge_warnings(rigs[0].names, torch.cat(edges)):
        print(line)
    if shoot is not None:
        print(shoot.summary())
    if not condition.is_ideal:
        changed = ", ".join(f"{k} {v:g}" for k, v in condition.to_dict().items() if v and k != "seed")
        print(f"  condition {args.condition} ({changed}; seed {condition.seed}): {missing} mask(s) missing"
              + ("; calibration.toml is the calibration as estimated, calibration_true.toml the true one"
                 if given is not rigs else ""))
    return 0


def _sizes_text(rig) -> str:
    """``512x512``, or each size where the cameras differ."""
    sizes = sorted({f"{int(w)}x{int(h)}" for w, h in rig.sizes.tolist()})
    return ", ".join(sizes)


def _render_condition(args: argparse.Namespace):
    """The condition set ``render`` applies (``--conditions FILE --condition NAME``; ideal without them)."""
    from torchcap import conditions

    if (args.conditions is None) != (args.condition is None):
        raise TorchcapError("--conditions FILE and --condition NAME go together")
    if args.conditions is None:
        return conditions.IDEAL
    return conditions.load_condition(args.conditions, args.condition)


def _whole_motion(args: argparse.Namespace, body, frame_ids: list[int]):
    """The whole motion ``(N, P)`` the chosen frames come from and their positions in it."""
    from torchcap.io import read_poses

    if args.poses is not None:
        ids, poses = read_poses(args.poses, args.body)
        return poses, [ids.index(f) for f in frame_ids]
    return _motion(body, args.body, args.motion, args), frame_ids


def cmd_mesh(args: argparse.Namespace) -> int:
    from torchcap.bodies import make
    from torchcap.io import frame_runs, read_poses
    from torchcap.outputs import MESH_SUFFIXES, output_file

    out = output_file(args.out, MESH_SUFFIXES)
    body = make(args.body)
    if args.poses is not None:
        frame_ids, poses = read_poses(args.poses, args.body)
        if args.frame not in frame_ids:
            raise TorchcapError(f"--frame {args.frame} is not in {args.poses}, whose frames are "
                                f"{frame_runs(sorted(set(frame_ids))) or 'none'}")
        pose = poses[frame_ids.index(args.frame)]
    else:
        poses = _motion(body, args.body, args.motion, args)
        if not 0 <= args.frame < poses.shape[0]:
            raise TorchcapError(f"--frame must be in 0..{poses.shape[0] - 1} for {args.motion}")
        pose = poses[args.frame]
    mesh = body.posed_mesh(pose)
    try:
        mesh.export(str(out))
    except OSError as err:
        raise TorchcapError(f"cannot write {out}: {err}") from None
    print(f"wrote {out}: {len(mesh.vertices)} vertices, {len(mesh.faces)} triangles")
    return 0


# --- carve --------------------------------------------------------------------------------


def _bounds(values) -> tuple[float, ...]:
    """``--bounds`` as given, else the active area (``view``; carve and capture default to :func:`_layout_bounds`)."""
    from torchcap.cameras.presets import STUDIO_BOUNDS

    return STUDIO_BOUNDS if values is None else tuple(values)


def _ply_path(out: str, frame: int, several: bool) -> Path:
    path = Path(out)
    return path.with_name(f"{path.stem}_{frame:06d}{path.suffix or '.ply'}") if several else path


def _warn(text: str) -> None:
    print(f"torchcap: warning: {text}", file=sys.stderr)


def _warn_blind_cameras(rig, bounds) -> None:
    from torchcap.carving.carve import cameras_seeing

    seen = cameras_seeing(rig, bounds)
    for name, ok in zip(rig.names, seen.tolist()):
        if not ok:
            _warn(f"camera {name} sees none of the carving bounds {list(bounds)}; every voxel will be carved away")


def _warn_skipped(masks) -> None:
    """Name the files of a mask folder that are not masks (the first few), and why."""
    if masks.skipped:
        shown = [f"{path.relative_to(masks.folder)}: {why}" for path, why in masks.skipped[:5]]
        more = len(masks.skipped) - len(shown)
        _warn(f"skipped {len(masks.skipped)} file(s) in {masks.folder}: {'; '.join(shown)}"
              + (f"; and {more} more" if more else ""))


def _warn_gaps(present: list[int], chosen: list[int], spec: str | None, folder) -> None:
    """Name the frame numbers ``--frames`` would take between the first and last chosen that have no masks."""
    from torchcap.io import frame_runs, select_frames

    have = set(present)
    gaps = [f for f in select_frames(list(range(chosen[0], chosen[-1] + 1)), spec) if f not in have]
    if gaps:
        _warn(f"frames {frame_runs(gaps)} are missing from {folder} (no camera has masks for them); "
              f"using the {len(chosen)} frames present")


def _read_ahead(found, rig, frames: list[int], batch: int):
    """Yield ``(start, frames, masks (T, C, H, W), formats)`` batch by batch (``start``: the batch's first position
    in ``frames``), the next batch read in a thread while the caller carves this one (image decoding releases the
    GIL); a reading error surfaces at its batch."""
    from concurrent.futures import ThreadPoolExecutor

    from torchcap.io import read_masks

    starts = range(0, len(frames), batch)
    if not starts:
        return
    with ThreadPoolExecutor(max_workers=1) as pool:
        pending = pool.submit(read_masks, found, rig, frames[:batch])
        for start in starts:
            masks, formats = pending.result()
            if start + batch < len(frames):
                pending = pool.submit(read_masks, found, rig, frames[start + batch:start + 2 * batch])
            yield start, frames[start:start + batch], masks, formats


def cmd_carve(args: argparse.Namespace) -> int:
    from torchcap.cameras import RigBatch
    from torchcap.carving.carve import carve
    from torchcap.outputs import output_file
    from torchcap.progress import bar, echo

    if args.out:
        output_file(args.out, (".ply",))
    grid, rig0, found, frames, rigs, why = _read_layout(args)
    if not args.json:
        print(_layout_line("carving", grid, len(rig0), frames, args.voxel, why))
        print(f"{'frame':>6} {'inner_voxels':>12} {'boundary_voxels':>15} {'volume_m3':>10} "
              f"{'connected_m3':>12} {'components':>10}", flush=True)
    formats = None
    with bar(len(frames), "carve", not args.quiet) as shown:
        for start, part, masks, fmt in _read_ahead(found, rig0, frames, args.batch):
            masks = _cleaned(masks, args.clean_px)
            formats = fmt if formats is None else formats + fmt
            batch = RigBatch.stack(rigs[start:start + len(part)], found.missing(rig0.names, part))
            hulls = carve(masks, batch, [grid])
            for frame, hull in zip(part, hulls):
                connected = hull.connected()
                n_comp = int(hull.component_labels().max()) + 1 if hull.boundary_voxels else 0
                gone = _missing_names(found, rig0.names, frame)
                row = {"frame": frame, "inner_voxels": hull.inner_voxels, "boundary_voxels": hull.boundary_voxels,
                       "volume_m3": round(hull.volume_m3, 9), "connected_volume_m3": round(connected.volume_m3, 9),
                       "components": n_comp, "missing_cameras": gone}
                if args.json:
                    echo(json.dumps(row))
                else:
                    echo(f"{frame:>6} {hull.inner_voxels:>12} {hull.boundary_voxels:>15} {hull.volume_m3:>10.5f} "
                         f"{connected.volume_m3:>12.5f} {n_comp:>10}" + (f"  without {', '.join(gone)}" if gone
                                                                         else ""))
                if args.out:
                    (connected if args.connected_only else hull).to_ply(_ply_path(args.out, frame, len(frames) > 1))
                shown.update()
    if formats and not args.json:
        print("masks read: " + ", ".join(f"{n} {name}" for name, n in sorted(formats.items())))
    return 0


def _add_layout_arguments(p) -> None:
    """The options that name a studio layout on disk and the carving grid (carve, capture)."""
    p.add_argument("--calib", required=True, help="calibration: anipose TOML, EasyMocap folder (intri.yml, extri.yml), "
                                                  "or a folder of per-frame <frame>.toml files")
    p.add_argument("--masks", required=True,
                   help="folder with one sub-folder of masks per camera, named by frame number (000007.png, 7.jpg): "
                        "PNG, JPEG, TIFF, BMP or any image pillow reads; other files are skipped with a warning")
    p.add_argument("--voxel", required=True, type=float, help="voxel size in mm")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--bounds", nargs=6, type=float, metavar=("X0", "Y0", "Z0", "X1", "Y1", "Z1"),
                       help="carving bounds in metres (default: the box every camera of --calib sees, as torchcap "
                            "rig-info finds it, rounded outward to whole voxels; for a per-frame calibration folder, "
                            "a rig that follows the subject, the active area of --place origin)")
    where.add_argument("--place", choices=("origin", "rig"),
                       help="where the subject was put (render --place, a sweep's place): the carving bounds are the "
                            "sweep's, a 4 m x 4 m active area 0 to 2.2 m high centred on the origin, or under the "
                            "point the rig's optical axes pass nearest")
    p.add_argument("--frames", help="frame range a:b[:step] (frame numbers, b excluded)")
    p.add_argument("--clean-px", type=_pixels, default=0.0, metavar="R",
                   help="clean every mask by a majority filter of radius R pixels before carving (1.5: the 3 x 3 "
                        "median), against ragged outlines and specks; default 0, the masks as read")


def _cleaned(masks, radius: float):
    """``masks`` ``(T, C, H, W)`` through the majority filter of ``--clean-px`` (unchanged at 0)."""
    from torchcap.conditions.masks import majority

    return majority(masks, radius) if radius else masks


def _read_layout(args: argparse.Namespace):
    """Grid, first rig, mask folder, frame numbers and per-frame rigs named by the layout options."""
    from torchcap.carving.grid import VoxelGrid
    from torchcap.io import find_masks, first_rig, read_rigs, select_frames

    VoxelGrid.from_bounds(_bounds(args.bounds), args.voxel / 1000.0)  # the voxel size checked before files are read
    rig0 = first_rig(args.calib)
    bounds, why = _layout_bounds(args, rig0)
    grid = VoxelGrid.from_bounds(bounds, args.voxel / 1000.0)
    found = find_masks(args.masks, rig0)
    frames = select_frames(found.frames, args.frames)
    _warn_skipped(found)
    _warn_gaps(found.frames, frames, args.frames, found.folder)
    _warn_missing(found, rig0.names, frames)
    rigs = read_rigs(args.calib, frames)
    _warn_blind_cameras(rigs[0], bounds)
    return grid, rig0, found, frames, rigs, why


def _layout_line(doing: str, grid, cameras: int, frames: list[int], voxel_mm: float, why: str) -> str:
    """The header of carve and capture: frames, cameras, the grid and the bounds it covers (and whence)."""
    extent = [o + n * grid.voxel_size for o, n in zip(grid.origin, grid.shape)]
    box = ", ".join(f"{v:.2f}" for v in (*grid.origin, *extent))
    return (f"{doing} {len(frames)} frame(s), {cameras} cameras, {voxel_mm:g} mm voxels ({grid.shape[0]} x "
            f"{grid.shape[1]} x {grid.shape[2]}) within [{box}] m ({why})")


def _layout_bounds(args: argparse.Namespace, rig) -> tuple[tuple[float, ...], str]:
    """The carving bounds of carve and capture, and where they come from: ``--bounds``; ``--place``: the sweep's
    (the active area, at the origin or under the rig's axes); else the common view of ``rig`` (the calibration
    file's), or the active area for a per-frame calibration folder."""
    from torchcap.cameras.coverage import area_at, rig_point
    from torchcap.cameras.presets import STUDIO_BOUNDS

    if args.bounds is not None:
        return tuple(args.bounds), "as given"
    # <frame>.toml files (torchcap.io.first_rig), not a folder of one rig: a rig that follows the subject, its view too
    moving = Path(args.calib).is_dir() and any(p.stem.isdigit() for p in Path(args.calib).glob("*.toml"))
    if args.place == "rig":
        if moving:
            raise TorchcapError(f"--place rig: the rig of {args.calib} (a per-frame calibration folder) follows the "
                                "subject: its cameras have no fixed place")
        try:
            return area_at(rig_point(rig, args.calib)), "the active area under the rig's axes"
        except TorchcapError as err:
            raise TorchcapError(f"--place rig: {err}") from None
    if args.place == "origin" or moving:
        return STUDIO_BOUNDS, "the active area"
    return _common_view_bounds(rig, args.calib, args.voxel / 1000.0), "the rig's common view"


def _common_view_bounds(rig, calib: str, voxel_size: float) -> tuple[float, ...]:
    """The box every camera of ``rig`` sees, in whole voxels counted from the active area's corner
    (:func:`torchcap.cameras.coverage.carving_bounds`); refused where it is empty."""
    from torchcap.cameras.coverage import carving_bounds

    bounds = carving_bounds(rig, voxel_size)
    if bounds is None:
        raise TorchcapError(f"no point is seen by every camera of {calib} (torchcap rig-info {calib}): the default "
                            "carving bounds, their common view, are empty; give --bounds X0 Y0 Z0 X1 Y1 Z1 (m)")
    return bounds


def _warn_missing(found, cameras: list[str], frames: list[int]) -> None:
    """Name the cameras that lack some of the frames: each such frame is carved and fitted without them."""
    from torchcap.io import frame_runs

    missing = found.missing(cameras, frames)
    for c, name in enumerate(cameras):
        lacking = [f for f, gone in zip(frames, missing[:, c].tolist()) if gone]
        if lacking:
            _warn(f"camera {name} has no mask of frame(s) {frame_runs(lacking)}; those frames are carved from the "
                  "other cameras")


def _missing_names(found, cameras: list[str], frame: int) -> list[str]:
    return [c for c in cameras if frame not in found.files[c]]


def _add_carve(p) -> None:
    _add_layout_arguments(p)
    p.add_argument("--out", help="write the hull's boundary surface to this .ply file (NAME_<frame>.ply when several "
                                 "frames); its folder must exist")
    p.add_argument("--connected-only", action="store_true",
                   help="write only the component the paper's tracker keeps (the largest) to --out")
    p.add_argument("--json", action="store_true", help="print JSON lines instead of a table")
    p.add_argument("--batch", type=_positive_size, default=16,
                   help="frames read and carved per call; the next batch is read while one carves (default 16)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_carve)


# --- capture ------------------------------------------------------------------------------


def cmd_capture(args: argparse.Namespace) -> int:
    import math

    import torch

    from torchcap.bodies import make, parameter_names
    from torchcap.cameras import RigBatch
    from torchcap.cameras.coverage import edge_warnings, touching_edge
    from torchcap.carving.carve import carve
    from torchcap.fitting import FitConfig, capture, make_targets, objective
    from torchcap.io import read_masks
    from torchcap.outputs import output_file
    from torchcap.progress import bar, echo

    config = FitConfig(objective=args.objective, tracking=args.tracking, direction=args.direction,
                       optimiser=args.optimiser)
    config.validate()
    out = output_file(args.out, (".csv",))
    needs_silhouettes = objective(args.objective).needs_silhouettes
    if args.tolerance_px and not needs_silhouettes:
        raise TorchcapError(f"--tolerance-px: the {args.objective} objective reads no silhouette; it applies to an "
                            "objective that does (--objective improved)")
    body = make(args.body)
    if args.optimiser == "lm" and not body.linearises:
        raise TorchcapError(f"--optimiser lm: the {args.body} body's hull distances do not linearise; use "
                            "--optimiser adam")
    grid, rig0, found, frames, rigs, why = _read_layout(args)
    print(_layout_line("capturing", grid, len(rig0), frames, args.voxel, why), flush=True)

    edges = []

    def targets():
        for frame, rig in zip(frames, rigs):
            masks = _cleaned(read_masks(found, rig0, [frame])[0], args.clean_px)
            edges.append(touching_edge(masks, rig.sizes))
            batch = RigBatch.stack([rig], found.missing(rig0.names, [frame]))
            hull = carve(masks, batch, [grid])[0]
            if hull.boundary_voxels == 0:
                raise TorchcapError(f"frame {frame}: the carved hull is empty; nothing to fit "
                                    "(check masks and --bounds)")
            connected = not args.all_components
            if needs_silhouettes:
                yield make_targets([hull], masks, batch, [0], connected=connected, tolerance_px=args.tolerance_px)
            else:
                yield make_targets([hull], connected=connected)

    if args.estimate_shape:
        return _capture_estimating_shape(args, body, targets, frames, config, out, rig0, edges)
    # rows are written as frames finish: an error later loses nothing
    with out.open("w") as handle, bar(len(frames), "capture", not args.quiet) as shown:
        handle.write(",".join(["frame"] + parameter_names(args.body)) + "\n")
        iterations = []

        def write(t, fitted, _ms):
            handle.write(",".join([str(frames[t])] + [f"{v:.9g}" for v in fitted.poses[0].tolist()]) + "\n")
            handle.flush()
            iterations.append(float(fitted.iterations[0]))
            shown.set_postfix_str(f"{sum(iterations) / len(iterations):.0f} iterations per frame", refresh=False)
            shown.update()
            if not args.quiet:
                echo(f"frame {frames[t]}: fitted")

        result = capture(body, targets(), math.radians(args.heading), config, progress=write)
    its = result.iterations.double().mean()
    recoveries = int(result.recoveries.sum()) if result.recoveries is not None else 0
    print(f"captured {len(frames)} frames with objective {args.objective} at {args.voxel:g} mm: "
          f"{sum(result.fit_ms) / len(frames):.0f} ms and {its:.0f} iterations per frame, {recoveries} lost limbs "
          f"recovered; wrote {out}")
    for line in edge_warnings(rig0.names, torch.cat(edges)):
        print(line)
    return 0


def _capture_estimating_shape(args, body, targets, frames, config, out, rig0, edges) -> int:
    """``capture --estimate-shape``: the subject's dimensions estimated from the sequence (the frames are read once
    per pass), the postures written once refitted with them, the dimensions to ``OUT-shape.csv``."""
    import math

    import torch

    from torchcap.bodies import parameter_names
    from torchcap.cameras.coverage import edge_warnings
    from torchcap.fitting.shape import capture_estimating_shape

    if body.shape_layout is None or not body.estimates_shape:
        raise TorchcapError(f"the {args.body} body cannot estimate its shape (--estimate-shape takes --body simple)")

    def frames_again():
        edges.clear()
        for t in targets():
            yield torch.zeros(1, dtype=torch.long), t

    result = capture_estimating_shape(body, frames_again, math.radians(args.heading), config)
    with out.open("w") as handle:
        handle.write(",".join(["frame"] + parameter_names(args.body)) + "\n")
        for t, frame in enumerate(frames):
            handle.write(",".join([str(frame)] + [f"{v:.9g}" for v in result.poses[t, 0].tolist()]) + "\n")
    shape_out = out.with_name(out.stem + "-shape.csv")
    layout = body.shape_layout
    with shape_out.open("w") as handle:
        handle.write("dimension,nominal_m,estimated_m\n")
        for name, nominal, value in zip(layout.names, layout.nominal, result.shapes[0].tolist()):
            handle.write(f"{name},{nominal:.6g},{value:.6g}\n")
    stature = float(layout.stature(result.shapes[0]))
    print(f"captured {len(frames)} frames with objective {args.objective} at {args.voxel:g} mm estimating the "
          f"subject's shape ({stature:.3f} m tall; frames {', '.join(str(frames[t]) for t in result.chosen[0])} "
          f"fitted with it): {sum(result.fit_ms) / len(frames):.0f} ms per frame, of which "
          f"{result.estimate_ms / len(frames):.0f} ms the estimate; wrote {out} and {shape_out}")
    for line in edge_warnings(rig0.names, torch.cat(edges)):
        print(line)
    return 0


def _add_capture(p) -> None:
    from torchcap.fitting import objective_names
    from torchcap.fitting.config import DIRECTIONS, OPTIMISERS, TRACKERS

    _add_layout_arguments(p)
    p.add_argument("--heading", required=True, type=float, help="the subject's initial heading in degrees (0 = +x)")
    p.add_argument("--out", required=True, help="CSV of frame + the posture parameters (.csv, in an existing folder)")
    p.add_argument("--objective", choices=objective_names(), default="paper",
                   help="what the fit minimises (default: paper, section 3.4's D)")
    p.add_argument("--tracking", choices=TRACKERS, default="hypotheses",
                   help="hypotheses: several postures per frame, lost limbs re-fitted, the path decided over the "
                        "sequence (frames are written once decided); paper: the paper's procedure, one posture, "
                        "each frame from the last (default: hypotheses)")
    p.add_argument("--optimiser", choices=OPTIMISERS, default=None,
                   help="lm: Levenberg-Marquardt once near the answer (the paper and improved objectives, simple "
                        "body); adam: Adam's steps (default: the objective's preset)")
    p.add_argument("--direction", choices=DIRECTIONS, default="forward",
                   help="both: start at the frame whose hull spreads furthest and track forwards and backwards "
                        "(default: forward)")
    p.add_argument("--tolerance-px", type=_pixels, default=0.0, metavar="T",
                   help="with --objective improved: how far (pixels) the masks and calibration may be off; the "
                        "dummy may reach this far outside a silhouette free of cost (default 0: the strict term)")
    p.add_argument("--all-components", action="store_true",
                   help="fit every component of each hull (default: its largest, as the paper's tracker)")
    p.add_argument("--estimate-shape", action="store_true",
                   help="estimate the subject's dimensions from the sequence (the simple body; frames are read "
                        "several times and written at the end) and write them to OUT-shape.csv")
    _add_body_argument(p)
    p.add_argument("--quiet", action="store_true", help="do not print a line per fitted frame, no progress bar")
    p.set_defaults(func=cmd_capture)


# --- bench --------------------------------------------------------------------------------


def cmd_bench(args: argparse.Namespace) -> int:
    from torchcap import bench
    from torchcap.outputs import output_file
    from torchcap.progress import bar, echo

    out = output_file(args.out, (".md",)) if args.out else None
    names = list(bench.BENCHES) if args.which == "all" else [args.which]
    sections = {}
    with bar(len(names), "bench", not args.quiet, unit="section") as shown:
        for name in names:
            shown.set_postfix_str(name)
            kwargs = {"repeats": args.repeats} if args.repeats else {}
            if name == "carve" and args.no_reference:
                kwargs["reference"] = False
            table = bench.BENCHES[name](**kwargs)
            title = f"{name} ({bench._machine()})"
            sections[title] = table
            echo(f"## {title}\n\n{table}\n")
            shown.update()
    if out is not None:
        bench.write_report(sections, out)
        print(f"wrote {args.out}")
    return 0


def _add_bench(p) -> None:
    from torchcap import bench

    p.add_argument("which", choices=["all"] + list(bench.BENCHES), help="the benchmark to run, or all of them")
    p.add_argument("--out", help="update this markdown report (.md, e.g. reports/bench.md; its folder must exist)")
    p.add_argument("--repeats", type=_positive_size, help="timed repetitions per figure")
    p.add_argument("--no-reference", action="store_true", help="skip the slow dense reference carve")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_bench)


# --- sweep and report -------------------------------------------------------------------------


def _print_summary(table, body: str) -> None:
    from torchcap.report.summary import error_column, summary_table

    summary = summary_table(table, body)
    if summary.empty:
        print("no results")
        return
    columns = ["motion", "subject", "rig", "voxel_mm", "condition", "objective", "shape", "frames", "mean", "std",
               "min", "max", "paper_mean", "volume_ratio", "iterations", "fit_ms"]
    for column, plain in (("condition", "ideal"), ("subject", "nominal"), ("shape", "nominal")):
        if (summary[column] == plain).all():
            columns.remove(column)
    shown = summary[columns]
    shown = shown.rename(columns={"paper_mean": "paper", "fit_ms": "fit ms"})
    shown["voxel_mm"] = shown["voxel_mm"].map(lambda v: f"{v:g}")
    measure = error_column(body).replace("_mm", "").replace("_", " ")
    print(f"{measure} (mm) per configuration; 'paper' is the published mean where the paper ran it")
    print(shown.to_string(index=False, float_format=lambda v: f"{v:.2f}", na_rep="-"))


def cmd_sweep(args: argparse.Namespace) -> int:
    from torchcap.outputs import output_folder
    from torchcap.sweep import Store, load_config

    output_folder(args.out)
    config = load_config(args.config)
    store = Store(args.out, config)
    store.open()  # takes the folder's lock: a second sweep into it is refused while this one runs
    try:
        return _sweep(args, config, store)
    finally:
        store.close()


def _sweep(args: argparse.Namespace, config, store) -> int:
    from torchcap.report import write_report
    from torchcap.sweep import plan, run

    done = store.done()
    tasks = plan(config, done)
    rows = sum(len(t.groups) * len(t.objectives) for t in tasks)
    axes = f" x {len(config.conditions)} condition(s)" if config.conditions != ("ideal",) else ""
    if len(config.subjects) > 1 or config.subjects[0][0] != "nominal":
        axes = f" x {len(config.subjects)} subject(s)" + axes
    shapes = f" x {len(config.shapes)} shape(s)" if config.shapes != ("nominal",) else ""
    print(f"sweep {args.config}: {len(config.motions)} motion(s) x {len(config.rigs)} rig(s) x {len(config.voxel_mm)} "
          f"voxel size(s){axes} x {len(config.objectives)} objective(s){shapes}; {len(done)} finished, {rows} to run "
          f"in {len(tasks)} batch(es); results in {args.out}", flush=True)
    start = time.perf_counter()
    try:
        table = run(config, args.out, scheduler=args.scheduler, workers=args.workers, progress=not args.quiet)
    except KeyboardInterrupt:
        print(f"torchcap: interrupted; finished groups and the last frame of the batch in progress are kept in "
              f"{args.out}; rerun the same command to resume", file=sys.stderr)
        return 130
    print(f"sweep done in {time.perf_counter() - start:.1f} s")
    _print_summary(table, config.body)
    from torchcap.report.summary import edge_notes, failure_notes

    for line in edge_notes(table) + failure_notes(table):
        print(f"warning: {line}")
    if not args.no_report:
        t0 = time.perf_counter()
        path = write_report(args.out)
        print(f"wrote {path} ({time.perf_counter() - t0:.1f} s)")
    return 0


def _add_sweep(p) -> None:
    p.add_argument("config", help="sweep config TOML (see torchcap.sweep)")
    p.add_argument("--out", required=True, help="output folder, created if missing (rerun the same command to "
                                                "resume; one sweep at a time writes into it)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--scheduler", help="Dask scheduler address, e.g. tcp://HOST:8786 (needs torchcap[dask])")
    where.add_argument("--workers", type=_positive_size, help="start a local Dask cluster with N worker processes")
    p.add_argument("--no-report", action="store_true", help="do not write report.md and views.html at the end")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_sweep)


def cmd_report(args: argparse.Namespace) -> int:
    from torchcap.report import write_report

    if (Path(args.dir) / "plan.toml").is_file():  # a plan folder
        from torchcap.report.plan import write_plan_report

        print(f"wrote {write_plan_report(args.dir)}")
        return 0
    views = Path(args.dir) / "views.html"
    before = views.stat().st_mtime_ns if views.is_file() else None
    path = write_report(args.dir, views=not args.no_views)
    fresh = views.is_file() and views.stat().st_mtime_ns != before  # (no page for rows a body cannot draw)
    print(f"wrote {path}" + (f" and {views}" if fresh else ""))
    return 0


# --- view ---------------------------------------------------------------------------------


def cmd_view(args: argparse.Namespace) -> int:
    """One self-contained HTML page of a sweep row or a render folder (hull, true and fitted dummies, cameras)."""
    from torchcap.outputs import output_file
    from torchcap.view import sources, write_page

    folder = Path(args.dir)
    if not folder.is_dir():
        raise TorchcapError(f"{folder} not found: give a sweep folder or a render folder")
    out = output_file(args.out, (".html", ".htm"))
    if (folder / "sweep.toml").is_file():
        if args.fitted:
            raise TorchcapError("--fitted is for render folders; a sweep folder holds its own fitted postures")
        config, wide = sources.load_sweep(folder)
        row = sources.pick_row(sources.sweep_rows(wide), args.row)
        seq = sources.sweep_sequence(config, wide, row, args.frames)
    else:
        if args.row:
            raise TorchcapError("--row picks a row of a sweep folder; a render folder has one sequence")
        seq = sources.render_sequence(folder, args.fitted, args.frames, args.voxel, _view_bounds(args, folder))
    path = write_page([seq], seq.title, out)
    size = path.stat().st_size
    print(f"wrote {path}: {len(seq.frames)} frame(s) of {seq.title}, {size / 2**20:.1f} MB; open it in a browser "
          "(it works offline)")
    return 0


def _view_bounds(args: argparse.Namespace, folder: Path) -> tuple[float, ...]:
    """``--bounds``, else as carve and capture: the common view of the folder's fixed rig (the active area for a
    rig that follows the subject, whose per-frame files are in ``calibration/``)."""
    from torchcap.io import first_rig

    calib = folder / "calibration.toml"
    if args.bounds is not None or (folder / "calibration").is_dir() or not calib.is_file():
        return _bounds(args.bounds)
    return _common_view_bounds(first_rig(calib), str(calib), args.voxel / 1000.0)


def _add_view(p) -> None:
    p.add_argument("dir", help="a sweep folder (its rows) or a render folder (calibration, masks, poses.csv)")
    p.add_argument("--fitted", metavar="FILE.csv",
                   help="a capture result (CSV of frame + posture parameters) to show beside a render folder's truth")
    p.add_argument("--row", help="the sweep row to show: its number in the listing, or "
                                 "motion[,rig[,voxel[,objective]]] (e.g. walk,P1+top,35,improved; default: the first)")
    p.add_argument("--frames", help="frame range a:b[:step] (frame numbers, b excluded; default: all)")
    p.add_argument("--voxel", type=float, default=35.0,
                   help="voxel size in mm of the hull carved from a render folder's masks (default: 35; a sweep "
                        "row has its own)")
    p.add_argument("--bounds", nargs=6, type=float, metavar=("X0", "Y0", "Z0", "X1", "Y1", "Z1"),
                   help="carving bounds of a render folder in metres (default: as carve, the box its cameras all "
                        "see; the active area for a rig that follows the subject)")
    p.add_argument("--out", default="view.html", help="the HTML page to write (default: view.html)")
    p.set_defaults(func=cmd_view)


# --- demo ---------------------------------------------------------------------------------


DEMO_CONFIG = """title = "torchcap demo: walk, five cameras (P1+top), 50 mm voxels"
motions = ["walk"]
rigs = ["P1+top"]
voxel_mm = [50]

[fit]
objective = ["paper", "improved"]
"""


def cmd_demo(args: argparse.Namespace) -> int:
    """Walk, P1+top, 50 mm, both objectives: a sweep and its report, compared with the paper's Table 1."""
    from torchcap.outputs import output_folder
    from torchcap.report import write_report
    from torchcap.report.paper import TABLE1
    from torchcap.report.summary import summary_table
    from torchcap.sweep import load_config, run

    out = output_folder(args.out)
    out.mkdir(parents=True, exist_ok=True)
    config_path = out / "demo.toml"
    config_path.write_text(DEMO_CONFIG if args.frames is None else DEMO_CONFIG.replace(
        "voxel_mm = [50]", f"voxel_mm = [50]\nframes = {json.dumps(args.frames)}"))
    start = time.perf_counter()
    table = run(load_config(config_path), out, progress=not args.quiet)
    summary = summary_table(table, "simple")
    paper = TABLE1[("walk", "P1+top", 50)]
    print(f"walk, P1+top, 50 mm, {table['frame'].nunique()} frames: "
          f"volume ratio mean {table['volume_ratio'].mean():.3f}")
    print(f"{'':28} {'mean':>7} {'std':>6} {'min':>6} {'max':>6}   posture error (mm)")
    print(f"{'paper (Table 1, 42 frames)':28} {paper['mean']:7.2f} {paper['std']:6.2f} {paper['min']:6.2f} "
          f"{paper['max']:6.2f}")
    for _, row in summary.iterrows():
        print(f"{'torchcap, ' + row['objective']:28} {row['mean']:7.2f} {row['std']:6.2f} {row['min']:6.2f} "
              f"{row['max']:6.2f}   ({row['fit_ms']:.0f} ms fit per frame)")
    path = write_report(out)
    print(f"demo done in {time.perf_counter() - start:.0f} s; report {path} "
          f"(rerun: torchcap sweep {config_path} --out {out})")
    return 0


def _add_demo(p) -> None:
    p.add_argument("--out", default="torchcap-demo", help="output folder, created if missing (default: torchcap-demo)")
    p.add_argument("--frames", help="a frame range a:b of the walk for a quick look (the paper's row needs all 42)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_demo)


# --- parser -----------------------------------------------------------------------------------


def _add_body_argument(p) -> None:
    from torchcap import bodies

    p.add_argument("--body", choices=bodies.names(), default="simple",
                   help="the dummy: simple (14 segments, the paper's first model) or mesh (15 segments, a triangle "
                        "surface, section 4.4)")


def _rig_help() -> str:
    from torchcap.cameras.presets import PRESETS

    return (f"rig presets joined by '+', e.g. P1+top (five cameras); presets: {', '.join(PRESETS)}; or a calibration "
            "file (anipose TOML, EasyMocap intri.yml/extri.yml folder) with its own image sizes")


def _motion_help() -> str:
    from torchcap import bodies

    per_body = {name: bodies.motion_names(name) for name in bodies.names()}
    if len({frozenset(motions) for motions in per_body.values()}) == 1:
        return ("a built-in motion of the body chosen by --body: " + ", ".join(next(iter(per_body.values())))
                + "; or a .bvh or .amc clip file")
    return "a built-in motion of the body chosen by --body: " + "; ".join(
        f"{name}: {', '.join(motions)}" for name, motions in per_body.items()) + "; or a .bvh or .amc clip file"


def _add_posture_source(p, poses_help: str) -> None:
    """``--motion NAME`` or ``--poses FILE.csv``, exactly one."""
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--motion", help=_motion_help())
    source.add_argument("--poses", metavar="FILE.csv",
                        help="postures from a CSV of frame + the body's parameters, as render and capture write "
                             "(poses.csv), instead of --motion; " + poses_help)
    _add_clip_options(p)


def _add_clip_options(p) -> None:
    """How a clip file given as ``--motion`` is brought in (:mod:`torchcap.motions`)."""
    from torchcap.motions import DEFAULT_FPS, PLACES

    group = p.add_argument_group("a clip file given as --motion (.bvh, .amc)")
    group.add_argument("--fps", type=_positive_rate, help=f"resample the clip to this rate (default: {DEFAULT_FPS:g})")
    group.add_argument("--skeleton", metavar="FILE.asf",
                       help="the skeleton of an .amc (default: <folder>/<prefix>.asf, prefix the name before the "
                            "first '_', or the only .asf)")
    group.add_argument("--place", choices=PLACES,
                       help="centre: the path centred over the origin, feet on the floor (default); keep: as "
                            "recorded (the default for a BVH torchcap wrote); rig (render, a built-in motion too): "
                            "centred, then moved under the point the --rig's optical axes pass nearest (torchcap "
                            "rig-info), as a sweep's place = \"rig\"; not with --poses, whose postures stay where "
                            "they are")
    group.add_argument("--joints", metavar="FILE.toml", help="landmark = \"joint name\" lines for a skeleton whose "
                                                            "names no built-in table knows (docs/motions.md)")


def _add_render(p) -> None:
    _add_posture_source(p, "its frame numbers name the masks")
    p.add_argument("--rig", required=True, help=_rig_help())
    p.add_argument("--out", required=True, help="output folder, created if missing")
    p.add_argument("--size", nargs=2, type=_positive_size, metavar=("W", "H"),
                   help="image size of a preset's cameras in pixels (default: 512 512; a calibration file has its "
                        "own)")
    p.add_argument("--frames", help="frame range a:b (frame numbers, b excluded)")
    _add_body_argument(p)
    p.add_argument("--conditions", metavar="FILE",
                   help="a TOML file of [condition.NAME] tables (a sweep config, say): render as a real studio "
                        "would record, with --condition")
    p.add_argument("--condition", metavar="NAME",
                   help="the condition set of --conditions to apply: degraded masks (missing ones not written) and "
                        "the calibration as estimated (the true one in calibration_true.toml)")
    p.add_argument("--images", action="store_true",
                   help="also what a real shoot gives: shaded pictures (images/<camera>/<frame>.png), empty-studio "
                        "plates (background/<camera>.png) and a calibration object's points and detected pixels "
                        "(target/world.csv, target/pixels/<camera>.csv)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_render)


def _add_mesh(p) -> None:
    from torchcap.outputs import MESH_SUFFIXES

    _add_posture_source(p, "--frame is then a frame number of the file")
    p.add_argument("--frame", type=int, default=0, help="frame of the motion, or frame number in --poses (default: 0)")
    p.add_argument("--out", required=True, help=f"mesh file in an existing folder; the suffix picks the format "
                                                f"({', '.join(MESH_SUFFIXES)})")
    _add_body_argument(p)
    p.set_defaults(func=cmd_mesh)


def cmd_export(args: argparse.Namespace) -> int:
    """Write a motion (true or fitted postures) for other tools: BVH, C3D, TRC, CSV of joint centres, GLB."""
    from torchcap.bodies import make
    from torchcap.motions import DEFAULT_FPS
    from torchcap.motions.export import WRITERS, write
    from torchcap.outputs import output_file

    out = output_file(args.out, tuple(WRITERS))
    body = make(args.body)
    source, _, poses = _postures(args, body)
    fps = DEFAULT_FPS if args.fps is None else args.fps
    try:
        write(body, poses, fps, out)
    except OSError as err:
        raise TorchcapError(f"cannot write {out}: {err.strerror or err}") from None
    print(f"wrote {out}: {poses.shape[0]} frames of {source} ({args.body} body) at {fps:g} fps")
    for line in _clip_summary(args, body):
        print(line)
    return 0


def _add_export(p) -> None:
    from torchcap.motions.export import WRITERS

    _add_posture_source(p, "its rows are the frames, at --fps")
    p.add_argument("--out", required=True, help=f"file in an existing folder; the suffix picks the format "
                                                f"({', '.join(WRITERS)})")
    p.add_argument("--frames", help="frame range a:b (frame numbers, b excluded)")
    _add_body_argument(p)
    p.set_defaults(func=cmd_export)


def cmd_motion_info(args: argparse.Namespace) -> int:
    """What a clip holds and what retargeting it to a body does."""
    from torchcap import motions
    from torchcap.bodies import make

    spec = _motion_spec(args.file, args)
    clip = motions.read_clip(spec)
    body = make(args.body)
    result = motions.load(body, spec)
    for line in motions.describe(clip, result, spec, body):
        print(line)
    return 0


def _add_motion_info(p) -> None:
    p.add_argument("file", help="a .bvh or .amc clip")
    _add_body_argument(p)
    _add_clip_options(p)
    p.set_defaults(func=cmd_motion_info)


def cmd_rig_info(args: argparse.Namespace) -> int:
    """Where a rig's cameras are and look, and what all of them see (:mod:`torchcap.cameras.coverage`)."""
    from torchcap.cameras import coverage
    from torchcap.outputs import output_file
    from torchcap.sweep.config import fixed_rig

    plot = output_file(args.plot, (".png",), "--plot") if args.plot else None
    rig = fixed_rig(args.rig)
    if args.spacing <= 0:
        raise TorchcapError(f"--spacing must be positive, got {args.spacing:g}")
    region = tuple(args.region) if args.region else coverage.default_region(rig)
    if not all(region[k] < region[k + 3] for k in range(3)):
        raise TorchcapError(f"--region needs X0 < X1, Y0 < Y1 and Z0 < Z1, got {list(region)}")
    points = 1.0
    for k in range(3):
        points *= (region[k + 3] - region[k]) / (args.spacing / 100)
    if points > coverage.MAX_LATTICE:
        raise TorchcapError(f"--spacing {args.spacing:g} cm makes {points:.3g} lattice points over the region; "
                            f"at most {coverage.MAX_LATTICE:.0e}: take a coarser spacing or a smaller --region")
    view = coverage.common_view(rig, region, args.spacing / 100)
    if args.json:
        meeting = coverage.axes_meeting_point(rig)
        print(json.dumps({
            "cameras": [{"name": n, "centre": c.tolist(), "direction": d.tolist(), "focal_px": float(rig.K[i, 0, 0]),
                         "size": rig.sizes[i].tolist(), "fov_deg": f.tolist()}
                        for i, (n, c, d, f) in enumerate(zip(rig.names, rig.centres, coverage.viewing_directions(rig),
                                                             coverage.fields_of_view(rig)))],
            "axes_meet": None if meeting is None else {"point": meeting[0].tolist(), "rms_m": meeting[1]},
            "common_view": {"box": None if view.box is None else view.box.tolist(), "volume_m3": view.volume_m3,
                            "floor_box": None if view.floor_box is None else view.floor_box.tolist()}}, indent=1))
    else:
        for line in coverage.describe(rig, view):
            print(line)
    if plot is not None:
        coverage.top_view(rig, view, plot)
        if not args.json:
            print(f"wrote {plot}")
    return 0


def _add_rig_info(p) -> None:
    p.add_argument("rig", help="a calibration (anipose / Pose2Sim TOML, EasyMocap folder), or a fixed rig preset such "
                               "as P1+top")
    p.add_argument("--plot", metavar="FILE.png", help="also a top-view figure: cameras, where they look, the floor "
                                                      "area every camera sees")
    p.add_argument("--region", nargs=6, type=float, metavar=("X0", "Y0", "Z0", "X1", "Y1", "Z1"),
                   help="where to look for the common view, metres (default: the cameras' extent, floor to the "
                        "highest camera)")
    p.add_argument("--spacing", type=float, default=5.0, help="lattice spacing of the common view, cm (default: 5)")
    p.add_argument("--json", action="store_true", help="print JSON instead of the table")
    p.set_defaults(func=cmd_rig_info)


def cmd_plan(args: argparse.Namespace) -> int:
    """Search camera placements for a camera budget (:mod:`torchcap.planner`)."""
    from torchcap.outputs import output_folder
    from torchcap.planner import load_plan, run_plan
    from torchcap.report.plan import write_plan_report

    output_folder(args.out)
    config = load_plan(args.config)
    print(f"plan {args.config}: {config.cameras} camera(s), {config.generations} generation(s) of "
          f"{config.population}, on {', '.join(config.motions)}; results in {args.out}", flush=True)
    start = time.perf_counter()
    try:
        outcome = run_plan(config, args.out, workers=args.workers, scheduler=args.scheduler,
                           progress=not args.quiet, check=args.check_screen, validate=not args.no_validate)
    except KeyboardInterrupt:
        print(f"torchcap: interrupted; finished generations and evaluations are kept in {args.out}; rerun the "
              "same command to resume", file=sys.stderr)
        return 130
    best = outcome["finalists"].iloc[0]
    print(f"plan done in {time.perf_counter() - start:.1f} s: best rig {outcome['best']} "
          f"({best['full_error_mm']:.2f} mm over {', '.join(config.motions)}), written to "
          f"{Path(args.out) / 'best.toml'}")
    print(f"wrote {write_plan_report(args.out)}")
    return 0


def _add_plan(p) -> None:
    p.add_argument("config", help="plan config TOML (see docs/planner.md)")
    p.add_argument("--out", required=True, help="output folder, created if missing (rerun the same command to "
                                                "resume; one plan at a time writes into it)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--scheduler", help="Dask scheduler address, e.g. tcp://HOST:8786 (needs torchcap[dask])")
    where.add_argument("--workers", type=_positive_size, help="start a local Dask cluster with N worker processes")
    p.add_argument("--check-screen", type=_positive_size, default=0, metavar="N",
                   help="also screen and fully evaluate N random rigs: how well the screen ranks (in the report)")
    p.add_argument("--no-validate", action="store_true", help="skip the comparison with the presets on the "
                                                              "config's validate motions")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_plan)


def _add_report(p) -> None:
    p.add_argument("dir", help="a sweep's or a plan's --out folder")
    p.add_argument("--no-views", action="store_true",
                   help="do not write views.html (the 3D page of every row's best and worst frames)")
    p.set_defaults(func=cmd_report)


def _cli_real(name: str):
    """A command's argument adder from :mod:`torchcap.cli_real`, imported when the command runs."""
    def add(p) -> None:
        from torchcap import cli_real

        getattr(cli_real, name)(p)

    return add


#: command -> (one-line help, the function adding its arguments, examples); a command's arguments (and the modules their
#: choices come from) are only built when it runs, so that ``torchcap --help`` and each command start quickly
COMMANDS = {
    "render": ("render a motion's silhouettes (built-in, or a poses CSV) in a rig: masks, calibration, poses",
               _add_render,
               ["torchcap render --motion walk --rig P1+top --out walk",
                "torchcap render --motion walk --rig P1+top --conditions sweeps/conditions.toml "
                "--condition realistic --out walk-realistic"]),
    "mesh": ("export one posture of a motion as a triangle mesh (PLY, OBJ, GLB, STL)", _add_mesh,
             ["torchcap mesh --motion walk --frame 10 --out walk10.ply",
              "torchcap mesh --body mesh --motion gymnastics --out gym.glb"]),
    "export": ("write a motion's postures (built-in, a clip, or a poses CSV, true or fitted) as BVH, C3D, TRC, a CSV "
               "of joint centres or an animated GLB", _add_export,
               ["torchcap export --poses improved.csv --body simple --fps 25 --out improved.bvh",
                "torchcap export --motion walk --body mesh --out walk.glb"]),
    "motion-info": ("what a BVH or ASF/AMC clip holds and how it retargets to a body: frames, joints mapped, "
                    "retargeting error, clamped joints", _add_motion_info,
                    ["torchcap motion-info clips/cmu/07_01.amc",
                     "torchcap motion-info dance.bvh --body mesh --fps 30"]),
    "rig-info": ("where a rig's cameras are and look, the point their axes pass nearest, and the volume every "
                 "camera sees (what can be carved)", _add_rig_info,
                 ["torchcap rig-info walk/calibration.toml --plot rig.png", "torchcap rig-info P1+top --json"]),
    "calibrate": ("estimate cameras from a calibration object's known points and their pixels (intrinsics, "
                  "distortion, pose): the calibration file every command reads", _cli_real("add_calibrate"),
                  ["torchcap calibrate --points shoot/target/world.csv --pixels shoot/target/pixels --size 512 512 "
                   "--out shoot/estimated.toml"]),
    "masks": ("cut pictures or videos into silhouette masks by background subtraction", _cli_real("add_masks"),
              ["torchcap masks --images shoot/images --background shoot/background --shadows --out shoot/cut",
               "torchcap masks --images videos --background median:25 --out videos-masks"]),
    "carve": ("carve voxel visual hulls from a calibration file and silhouette masks", _add_carve,
              ["torchcap carve --calib walk/calibration.toml --masks walk/masks --voxel 20 --frames 0:1 --out hull.ply",
               "torchcap carve --calib walk/calibration.toml --masks walk/masks --voxel 35 --json"]),
    "capture": ("carve every frame and fit the dummy over the sequence (poses.csv)", _add_capture,
                ["torchcap capture --calib walk/calibration.toml --masks walk/masks --voxel 35 --heading 0 "
                 "--out poses.csv",
                 "torchcap capture --calib walk/calibration.toml --masks walk/masks --voxel 35 --heading 0 "
                 "--objective improved --out improved.csv"]),
    "bench": ("benchmarks: render, carve, fit and command times (medians), written to a markdown report", _add_bench,
              ["torchcap bench carve", "torchcap bench all --out reports/bench.md"]),
    "sweep": ("run the cross product of a sweep config (TOML); resumable; writes a report", _add_sweep,
              ["torchcap sweep sweeps/table1.toml --out runs/table1",
               "torchcap sweep sweeps/table4-7.toml --out runs/table4-7 --workers 2"]),
    "plan": ("search camera placements for a camera budget: best.toml, plan.csv, a report; resumable", _add_plan,
             ["torchcap plan sweeps/plan3.toml --out runs/plan3",
              "torchcap plan sweeps/plan4.toml --out runs/plan4 --workers 2"]),
    "report": ("write DIR/report.md, its figures and views.html (3D) from a sweep or plan folder", _add_report,
               ["torchcap report runs/table1", "torchcap report runs/plan3"]),
    "view": ("a 3D page of a result: hull, true (blue) and fitted (red) dummies, cameras, per-frame errors",
             _add_view, ["torchcap view runs/table1 --row walk,P1+top,20 --out walk.html",
                         "torchcap view walk --fitted poses.csv --frames 0:42 --out capture.html"]),
    "demo": ("the main job on the paper's set-up (walk, P1+top, 50 mm, both objectives)", _add_demo,
             ["torchcap demo", "torchcap demo --frames 0:8 --out quick-demo"]),
}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The command line; with ``only`` the arguments of that command alone (the others are listed by name)."""
    from torchcap import version

    parser = argparse.ArgumentParser(prog="torchcap", description="Evaluate silhouette-based motion capture: "
                                     "render a dummy in a virtual studio, carve visual hulls, fit, report.")
    parser.add_argument("--version", action="version", version=f"torchcap {version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (text, add_arguments, examples) in COMMANDS.items():
        p = sub.add_parser(name, help=text, description=text, formatter_class=argparse.RawDescriptionHelpFormatter,
                           epilog="examples:\n" + "\n".join(f"  {e}" for e in examples))
        if only is None or only == name:
            add_arguments(p)
    return parser


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """torchcap's own warnings as ``torchcap: warning: ...``; others as Python shows them."""
    if Path(filename).resolve().is_relative_to(Path(__file__).resolve().parent):
        text = str(message)
        _warn(text[len("torchcap: "):] if text.startswith("torchcap: ") else text)
    else:
        sys.stderr.write(warnings.formatwarning(message, category, filename, lineno, line))


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    command = next((a for a in argv if not a.startswith("-")), "")  # no positional comes before the command
    args = build_parser(only=command).parse_args(argv)
    from torchcap.progress import show_library_bars

    try:
        with warnings.catch_warnings(), show_library_bars(not getattr(args, "quiet", False)):
            warnings.simplefilter("default")
            warnings.showwarning = _show_warning
            return args.func(args)
    except TorchcapError as err:
        print(f"torchcap: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("torchcap: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader of our output left (carve ... | head): stop quietly, as other tools do
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # Python's flush at exit would raise again
        return 141


if __name__ == "__main__":
    sys.exit(main())
