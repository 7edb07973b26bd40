"""Side-by-side timing of Open3D's VoxelGrid.carve_silhouette on a torchcap render layout.

Not part of torchcap or its tests, and it does not import torchcap; run it in any environment with
``open3d-cpu``, numpy and Pillow:

    torchcap render --motion walk --rig P1+top --out /tmp/walk --frames 0:1
    python diagnostics/open3d_side_by_side.py /tmp/walk [--frame 0 --voxels-mm 50 35 20 --repeats 3]
    # and the `torchcap carve` command on the same files, per frame, start-up excluded by differencing:
    torchcap render --motion walk --rig P1+top --size 640 480 --out /tmp/walk640 --frames 0:24
    python diagnostics/open3d_side_by_side.py /tmp/walk640 --voxels-mm 20 --frames 24 --torchcap torchcap

It prints a markdown table, one row per voxel size: the median wall time of carving the studio's dense grid with
every camera's silhouette of one frame (reading each mask included), and how many voxels Open3D kept. With
``--frames N`` Open3D carves frames 0 to N-1 (a fresh grid each, as a user would) and the median per frame is
printed; with ``--torchcap EXE`` the command ``EXE carve`` runs on the same folder for 1 and N frames, alternated
``--repeats`` times, and its time per frame is the difference of the medians over N - 1. Open3D keeps
a voxel when its projected centre falls on the silhouette, a different rule from the paper's vertex
classification, so only the time is comparable. Masks are passed as float images (uint8 masks are misread by
Open3D and carve everything away).
"""

import argparse
import statistics
import subprocess
import time
import tomllib
from pathlib import Path

import numpy as np
from PIL import Image

STUDIO_BOUNDS = (-2.0, -2.0, 0.0, 2.0, 2.0, 2.2)  # torchcap.cameras.presets.STUDIO_BOUNDS, not imported (see above)


def rodrigues(r):
    """The rotation matrix ``(3, 3)`` of a rotation vector ``(3,)``."""
    theta = np.linalg.norm(r)
    if theta < 1e-12:
        return np.eye(3)
    k = r / theta
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * kx + (1 - np.cos(theta)) * kx @ kx


def cameras(layout: Path) -> list[dict]:
    """The layout's cameras (``calibration.toml``, anipose style) in name order: ``name``, image ``size`` (w, h),
    intrinsic matrix ``K`` ``(3, 3)`` and world-to-camera ``extrinsic`` ``(4, 4)``."""
    cal = tomllib.loads((layout / "calibration.toml").read_text())
    out = []
    for key in sorted(k for k in cal if k.startswith("cam_")):
        cam = cal[key]
        extrinsic = np.eye(4)
        extrinsic[:3, :3] = rodrigues(np.array(cam["rotation"]))
        extrinsic[:3, 3] = cam["translation"]
        out.append({"name": cam["name"], "size": tuple(int(v) for v in cam["size"]), "K": np.array(cam["matrix"]),
                    "extrinsic": extrinsic})
    return out


def carve_once(layout: Path, cams: list[dict], frame: int, voxel_size: float, bounds=STUDIO_BOUNDS):
    """Carve a dense grid over ``bounds`` with every camera's mask of ``frame``: (seconds, voxels kept)."""
    import open3d as o3d  # imported here, so that --help and the camera reading work without it

    low, high = np.array(bounds[:3]), np.array(bounds[3:])
    width, height, depth = (high - low).tolist()
    grid = o3d.geometry.VoxelGrid.create_dense(origin=low.tolist(), color=[1, 1, 1], voxel_size=voxel_size,
                                               width=width, height=height, depth=depth)
    start = time.perf_counter()
    for cam in cams:
        (w, h), K = cam["size"], cam["K"]
        params = o3d.camera.PinholeCameraParameters()
        params.intrinsic = o3d.camera.PinholeCameraIntrinsic(w, h, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
        params.extrinsic = cam["extrinsic"]
        mask = np.asarray(Image.open(layout / "masks" / cam["name"] / f"{frame:06d}.png")) > 127
        grid.carve_silhouette(o3d.geometry.Image(mask.astype(np.float32)), params, keep_voxels_outside_image=False)
    return time.perf_counter() - start, len(grid.get_voxels())


def command_ms_per_frame(exe: str, layout: Path, voxel_mm: float, frames: int, repeats: int) -> float:
    """``exe carve`` on ``layout``'s first ``frames`` frames, per frame (ms), start-up excluded: the difference of
    the median wall times of 1 and ``frames`` frames, the two alternated ``repeats`` times."""
    times: dict[int, list[float]] = {1: [], frames: []}
    for _ in range(repeats):
        for n in times:
            start = time.perf_counter()
            subprocess.run([exe, "carve", "--calib", str(layout / "calibration.toml"), "--masks",
                            str(layout / "masks"), "--voxel", f"{voxel_mm:g}", "--frames", f"0:{n}"],
                           check=True, stdout=subprocess.DEVNULL)
            times[n].append(time.perf_counter() - start)
    return 1000 * (statistics.median(times[frames]) - statistics.median(times[1])) / (frames - 1)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("layout", type=Path, help="a `torchcap render` output folder (calibration.toml, masks/)")
    p.add_argument("--frame", type=int, default=0, help="frame number carved (default: 0)")
    p.add_argument("--voxels-mm", type=float, nargs="+", default=[50, 35, 20], help="voxel sizes (default: 50 35 20)")
    p.add_argument("--repeats", type=int, default=3, help="carves per voxel size; the median is printed (default: 3)")
    p.add_argument("--frames", type=int, default=1, help="carve frames 0..N-1 from --frame on (default: 1)")
    p.add_argument("--torchcap", metavar="EXE", help="also time the `EXE carve` command per frame (needs --frames > 1)")
    return p


def main(argv: list[str] | None = None) -> None:
    args = parser().parse_args(argv)
    cams = cameras(args.layout)
    if args.torchcap and args.frames < 2:
        raise SystemExit("--torchcap needs --frames 2 or more (its start-up is excluded by differencing)")
    frames = range(args.frame, args.frame + args.frames)
    head = f"| voxel (mm) | Open3D carve_silhouette, {len(cams)} cameras (ms per frame, median) | voxels kept |"
    rule = "| --- | --- | --- |"
    if args.torchcap:
        head += " torchcap carve command (ms per frame) | Open3D / torchcap |"
        rule += " --- | --- |"
    print(head + "\n" + rule)
    for mm in args.voxels_mm:
        runs = [carve_once(args.layout, cams, f, mm / 1000) for _ in range(args.repeats) for f in frames]
        open3d_ms = statistics.median(t for t, _ in runs) * 1000
        line = f"| {mm:g} | {open3d_ms:.0f} | {runs[-1][1]} |"
        if args.torchcap:
            ours = command_ms_per_frame(args.torchcap, args.layout, mm, args.frames, args.repeats)
            line += f" {ours:.1f} | {open3d_ms / ours:.0f} |"
        print(line, flush=True)


if __name__ == "__main__":
    main()
