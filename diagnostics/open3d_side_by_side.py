"""Side-by-side timing of Open3D's VoxelGrid.carve_silhouette on a torchcap render layout.

Not part of torchcap or its tests; run it in any environment with ``open3d-cpu``:

    torchcap render --motion walk --rig P1+top --out /tmp/walk --frames 0:1
    python sweeps/open3d_side_by_side.py /tmp/walk

Open3D keeps a voxel when its projected centre falls on the silhouette, a
different rule from the paper's vertex classification, so only the time is
comparable. Masks are passed as float images (uint8 masks are misread by
Open3D and carve everything away).
"""

import statistics
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import open3d as o3d
from PIL import Image


def rodrigues(r):
    theta = np.linalg.norm(r)
    if theta < 1e-12:
        return np.eye(3)
    k = r / theta
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * kx + (1 - np.cos(theta)) * kx @ kx


def main(layout: Path, frame: int = 0) -> None:
    cal = tomllib.loads((layout / "calibration.toml").read_text())
    cams = [cal[k] for k in sorted(k for k in cal if k.startswith("cam_"))]
    for size in (0.05, 0.035, 0.02):
        times = []
        for _ in range(3):
            grid = o3d.geometry.VoxelGrid.create_dense(origin=[-2, -2, 0], color=[1, 1, 1], voxel_size=size,
                                                       width=4, height=4, depth=2.2)
            start = time.perf_counter()
            for cam in cams:
                w, h = (int(v) for v in cam["size"])
                K = np.array(cam["matrix"])
                params = o3d.camera.PinholeCameraParameters()
                params.intrinsic = o3d.camera.PinholeCameraIntrinsic(w, h, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
                ext = np.eye(4)
                ext[:3, :3] = rodrigues(np.array(cam["rotation"]))
                ext[:3, 3] = cam["translation"]
                params.extrinsic = ext
                mask = np.asarray(Image.open(layout / "masks" / cam["name"] / f"{frame:06d}.png")) > 127
                grid.carve_silhouette(o3d.geometry.Image(mask.astype(np.float32)), params, keep_voxels_outside_image=False)
            times.append(time.perf_counter() - start)
        print(f"| {size * 1000:.0f} | {statistics.median(times) * 1000:.0f} | {len(grid.get_voxels())} |")


if __name__ == "__main__":
    print("| voxel (mm) | Open3D carve_silhouette, 5 cameras (ms, median of 3) | voxels kept |")
    print("| --- | --- | --- |")
    main(Path(sys.argv[1]))
