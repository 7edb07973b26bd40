"""The whole real-camera path on a virtual studio that behaves like a real one (``reports/real-path``).

``python -m torchcap.report.real_path OUT [--frames a:b] [--size W H]`` (``make real-path``) runs, as a user with
real cameras would and reading only what a shoot gives:

1. ``render --images`` of the walk in P1+top with a lens on every camera (:data:`LENS`): pictures, plates and
   a calibration object (the truth, calibration and exact masks, stays in ``OUT/studio`` for the comparison);
2. ``calibrate`` from the object's points and detected pixels (``--distortion k1k2``);
3. ``masks`` from the pictures and plates (``--shadows``);
4. ``capture`` with the estimated calibration and the cut masks (improved objective, 35 mm voxels);

then the ideal path (``capture`` with the true calibration and the exact masks, same grid), and writes
``OUT/report.md`` and ``OUT/results.json`` comparing both with the truth.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
import torch

from torchcap.errors import TorchcapError

#: the lens given to every camera of the studio: OpenCV's (k1, k2), a mild barrel distortion
LENS = (-0.08, 0.02)
RIG = "P1+top"
VOXEL_MM = 35
BOUNDS = ("-2", "-2", "0", "2", "2", "2.2")  # the studio's active area: the same grid for both paths
OBJECTIVE = "improved"
DISTORTION = "k1k2"


def lens_rig(path: Path, size: tuple[int, int]) -> None:
    """Write :data:`RIG` with :data:`LENS` on every camera as a calibration file."""
    from torchcap.cameras import presets
    from torchcap.cameras.calibration import write_calibration
    from torchcap.cameras.rig import Rig

    rig = presets.preset(RIG, size)
    dist = rig.dist.clone()
    dist[:, 0], dist[:, 1] = LENS
    write_calibration(Rig(rig.names, rig.K, rig.R, rig.t, dist, rig.sizes, None), path)


def _run(argv: list[str], quiet: bool = True) -> str:
    """Run one torchcap command; its printed output (shown unless ``quiet``)."""
    import contextlib
    import io

    from torchcap.cli import main

    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        code = main(argv)
    if not quiet:
        print(printed.getvalue(), end="")
    if code != 0:
        raise TorchcapError(f"torchcap {' '.join(argv)} failed with status {code}")
    return printed.getvalue()


def run_chain(out: Path, frames: str | None, size: tuple[int, int], quiet: bool = True) -> None:
    """Steps 1 to 4 and the ideal path (module docstring), each a torchcap command; ``calibrate``'s table is kept
    as ``OUT/real/calibrate.json``."""
    studio, real, ideal = out / "studio", out / "real", out / "ideal"
    for folder in (studio, real, ideal):
        folder.mkdir(parents=True, exist_ok=True)
    lens_rig(out / "lens.toml", size)
    span = ["--frames", frames] if frames else []
    q = ["--quiet"] if quiet else []
    _run(["render", "--motion", "walk", "--rig", str(out / "lens.toml"), "--images", "--out", str(studio)] + span + q,
         quiet)
    images, plates, target = str(studio / "images"), str(studio / "background"), studio / "target"
    table = _run(["calibrate", "--points", str(target / "world.csv"), "--pixels", str(target / "pixels"),
                  "--images", images, "--distortion", DISTORTION, "--out", str(real / "calibration.toml"),
                  "--json"], quiet)
    (real / "calibrate.json").write_text(table)
    _run(["masks", "--images", images, "--background", plates, "--shadows",
          "--calib", str(real / "calibration.toml"), "--out", str(real / "masks")] + q, quiet)
    fit = ["--voxel", str(VOXEL_MM), "--bounds", *BOUNDS, "--heading", "0", "--objective", OBJECTIVE, "--quiet"]
    _run(["capture", "--calib", str(real / "calibration.toml"), "--masks", str(real / "masks"),
          "--out", str(real / "poses.csv")] + fit, quiet)
    _run(["capture", "--calib", str(studio / "calibration.toml"), "--masks", str(studio / "masks"),
          "--out", str(ideal / "poses.csv")] + fit, quiet)


# --- comparison --------------------------------------------------------------------------------


def rotation_deg(a: torch.Tensor, b: torch.Tensor) -> float:
    """The angle (degrees) of the rotation between two rotation matrices ``(3, 3)``."""
    from torchcap.rotations import matrix_to_rodrigues

    return math.degrees(float(matrix_to_rodrigues(a.T @ b).norm()))


def calibration_errors(true_path: Path, estimated_path: Path) -> list[dict]:
    """Per camera: centre (mm), rotation (degrees), focal (%) and principal point (px) errors and the lens."""
    from torchcap.cameras.calibration import read_calibration

    truth, est = read_calibration(true_path), read_calibration(estimated_path)
    rows = []
    for i, name in enumerate(truth.names):
        j = est.names.index(name)
        rows.append({"camera": name,
                     "centre_mm": 1000 * float((truth.centres[i] - est.centres[j]).norm()),
                     "rotation_deg": rotation_deg(truth.R[i], est.R[j]),
                     "focal_pct": 100 * max(abs(float(est.K[j, k, k] / truth.K[i, k, k]) - 1) for k in (0, 1)),
                     "principal_px": float((truth.K[i, :2, 2] - est.K[j, :2, 2]).norm()),
                     "k1": float(est.dist[j, 0]), "k2": float(est.dist[j, 1])})
    return rows


def mask_ious(exact: Path, cut: Path, names: list[str]) -> dict[str, list[float]]:
    """Per camera, the IoU of each frame's cut mask with the exact silhouette."""
    from torchcap.imaging.segment import iou
    from torchcap.io import read_mask

    out = {}
    for name in names:
        out[name] = [iou(read_mask(cut / name / f.name)[0], read_mask(f)[0])
                     for f in sorted((exact / name).glob("*.png"))]
    return out


def posture_errors(truth: Path, fitted: Path) -> np.ndarray:
    """``(T,)`` posture error (mm) of a fitted poses file against the true one, on the fitted frames."""
    from torchcap.bodies import make
    from torchcap.io import read_poses

    ids, true = read_poses(truth, "simple")
    fit_ids, fit = read_poses(fitted, "simple")
    rows = [ids.index(f) for f in fit_ids]
    return make("simple").posture_error(true[rows], fit).numpy()


def compare(out: Path) -> dict:
    """Everything the report says, computed from the run's files."""
    from torchcap.cameras.calibration import read_calibration

    studio, real = out / "studio", out / "real"
    calib = calibration_errors(studio / "calibration.toml", real / "calibration.toml")
    names = read_calibration(studio / "calibration.toml").names
    ious = mask_ious(studio / "masks", real / "masks", names)
    real_err = posture_errors(studio / "poses.csv", real / "poses.csv")
    ideal_err = posture_errors(studio / "poses.csv", out / "ideal" / "poses.csv")
    every = np.concatenate([np.asarray(v) for v in ious.values()])
    markers = len((studio / "target" / "world.csv").read_text().split()) - 1
    return {"calibration": calib, "markers": markers,
            "masks": {"per_camera": {n: {"median": float(np.median(v)), "worst": float(np.min(v))}
                                     for n, v in ious.items()},
                      "median": float(np.median(every)), "worst": float(every.min()), "count": int(every.size)},
            "posture_mm": {"real_mean": float(real_err.mean()), "real_max": float(real_err.max()),
                           "ideal_mean": float(ideal_err.mean()), "ideal_max": float(ideal_err.max()),
                           "above_ideal": float(real_err.mean() - ideal_err.mean()), "frames": int(real_err.size),
                           "real": real_err.round(3).tolist(), "ideal": ideal_err.round(3).tolist()}}


# --- the report ----------------------------------------------------------------------------------

TARGETS = {"rms_px": 0.3, "centre_mm": 5.0, "rotation_deg": 0.05, "focal_pct": 0.2, "iou_median": 0.98,
           "iou_worst": 0.95, "above_ideal_mm": 1.5}


def _calibration_fits(out: Path) -> dict[str, dict]:
    path = out / "real" / "calibrate.json"
    return {r["camera"]: r for r in json.loads(path.read_text())} if path.is_file() else {}


def _verdict(ok: bool) -> str:
    return "met" if ok else "**not met**"


def write_report(out: Path, results: dict, seconds: float | None = None) -> Path:
    """``out/report.md`` from ``results`` (:func:`compare`)."""
    from torchcap.cli_real import TARGET_NOISE_PX
    from torchcap.imaging import target

    cal, masks, post = results["calibration"], results["masks"], results["posture_mm"]
    fits = results.get("fits", {})
    t = TARGETS
    worst = {k: max(r[k] for r in cal) for k in ("centre_mm", "rotation_deg", "focal_pct")}
    rms = max((f["rms_px"] for f in fits.values()), default=float("nan"))
    lines = [
        "# The real-camera path on a virtual studio",
        "",
        f"The walk ({post['frames']} frames, simple dummy) shot by {RIG} with a lens on every camera (k1 = "
        f"{LENS[0]:g}, k2 = {LENS[1]:g}), then taken from the pictures alone as a studio with real cameras would: "
        f"`calibrate` from a calibration object's detected markers (distortion `{DISTORTION}`, principal point at "
        f"the image centre), `masks` from the pictures and empty plates (`--shadows`), `capture` with both "
        f"({OBJECTIVE} objective, {VOXEL_MM} mm voxels). The ideal path captures the same frames from the true "
        "calibration and the exact silhouettes on the same grid. The paper stops at its provision for real "
        "cameras; it has no such figures. Rerun with `make real-path`; every number below is computed from the "
        "files of this run.",
        "",
        "## Summary",
        "",
        "| what | measured | target | |",
        "|---|---|---|---|",
        f"| reprojection RMS, worst camera | {rms:.3f} px | <= {t['rms_px']} px | {_verdict(rms <= t['rms_px'])} |",
        f"| camera centre, worst | {worst['centre_mm']:.2f} mm | <= {t['centre_mm']:g} mm | "
        f"{_verdict(worst['centre_mm'] <= t['centre_mm'])} |",
        f"| camera rotation, worst | {worst['rotation_deg']:.4f} deg | <= {t['rotation_deg']} deg | "
        f"{_verdict(worst['rotation_deg'] <= t['rotation_deg'])} |",
        f"| focal length, worst | {worst['focal_pct']:.3f} % | <= {t['focal_pct']} % | "
        f"{_verdict(worst['focal_pct'] <= t['focal_pct'])} |",
        f"| mask IoU, median over {masks['count']} | {masks['median']:.4f} | >= {t['iou_median']} | "
        f"{_verdict(masks['median'] >= t['iou_median'])} |",
        f"| mask IoU, worst | {masks['worst']:.4f} | >= {t['iou_worst']} | "
        f"{_verdict(masks['worst'] >= t['iou_worst'])} |",
        f"| posture error, real path minus ideal (means) | {post['above_ideal']:+.2f} mm | <= {t['above_ideal_mm']} "
        f"mm | {_verdict(post['above_ideal'] <= t['above_ideal_mm'])} |",
        "",
        f"Posture error: real path mean {post['real_mean']:.2f} mm (max {post['real_max']:.2f}), ideal path mean "
        f"{post['ideal_mean']:.2f} mm (max {post['ideal_max']:.2f}).",
        "",
        "## Calibration",
        "",
        f"The object is a {target.EDGE_M:g} m cube frame of {8 + 12 * target.PER_EDGE} markers set down on a 3 x 3 "
        f"grid of floor marks {target.SPACING_M:g} m apart ({results['markers']} points), detections with "
        f"{TARGET_NOISE_PX:g} px Gaussian noise. The RMS is OpenCV's, over points (both coordinates), so "
        f"{TARGET_NOISE_PX:g} px of noise per coordinate gives about {TARGET_NOISE_PX * math.sqrt(2):.2f} px.",
        "",
        "| camera | points | dropped | RMS (px) | max (px) | centre (mm) | rotation (deg) | focal (%) | "
        "principal (px) | k1 | k2 |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in cal:
        f = fits.get(r["camera"], {})
        lines.append(f"| {r['camera']} | {f.get('points', '')} | {', '.join(f.get('dropped', [])) or '-'} | "
                     f"{f.get('rms_px', float('nan')):.3f} | {f.get('max_px', float('nan')):.3f} | "
                     f"{r['centre_mm']:.2f} | {r['rotation_deg']:.4f} | {r['focal_pct']:.3f} | "
                     f"{r['principal_px']:.2f} | {r['k1']:.4f} | {r['k2']:.4f} |")
    lines += ["", "## Masks", "", "| camera | median IoU | worst IoU |", "|---|---|---|"]
    for name, m in masks["per_camera"].items():
        lines.append(f"| {name} | {m['median']:.4f} | {m['worst']:.4f} |")
    lines += ["", "![pictures and masks](masks.png)", "",
              "Top: the first frame's picture in each camera; below: its cut mask against the exact silhouette "
              "(white both, red missed, green added).", "", "## Posture error per frame", "",
              "![posture error](posture.png)"]
    if seconds is not None:
        lines += ["", f"The whole run took {seconds:.0f} s."]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def figures(out: Path, results: dict) -> None:
    """``posture.png`` (both paths per frame) and ``masks.png`` (one frame's pictures and mask errors)."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    from torchcap.imaging.sources import read_image
    from torchcap.io import read_mask

    post = results["posture_mm"]
    fig, ax = plt.subplots(figsize=(7, 3))
    ax.plot(post["ideal"], label="ideal path")
    ax.plot(post["real"], label="real path")
    ax.set_xlabel("frame")
    ax.set_ylabel("posture error (mm)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "posture.png", dpi=100)
    plt.close(fig)
    studio, real = out / "studio", out / "real"
    names = sorted(p.name for p in (studio / "images").iterdir())
    frame = sorted((studio / "images" / names[0]).glob("*.png"))[0].name
    fig, axes = plt.subplots(2, len(names), figsize=(2.4 * len(names), 4.8))
    for k, name in enumerate(names):
        exact, cut = read_mask(studio / "masks" / name / frame)[0], read_mask(real / "masks" / name / frame)[0]
        rows, cols = np.nonzero(exact | cut)
        box = (slice(max(rows.min() - 8, 0), rows.max() + 9), slice(max(cols.min() - 8, 0), cols.max() + 9))
        vis = np.zeros((*exact.shape, 3))
        vis[exact & cut] = 1
        vis[exact & ~cut] = (1, 0, 0)
        vis[cut & ~exact] = (0, 1, 0)
        axes[0, k].imshow(read_image(studio / "images" / name / frame)[box])
        axes[1, k].imshow(vis[box], interpolation="nearest")
        axes[0, k].set_title(name)
        for a in axes[:, k]:
            a.axis("off")
    fig.tight_layout()
    fig.savefig(out / "masks.png", dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    import time

    parser = argparse.ArgumentParser(prog="python -m torchcap.report.real_path", description=__doc__.split("\n")[0])
    parser.add_argument("out", help="output folder (reports/real-path)")
    parser.add_argument("--frames", help="frame range a:b of the walk (default: all 42)")
    parser.add_argument("--size", nargs=2, type=int, default=[512, 512], metavar=("W", "H"))
    parser.add_argument("--verbose", action="store_true", help="show each command's output")
    parser.add_argument("--report-only", action="store_true", help="rewrite the report from the files of a run")
    args = parser.parse_args(argv)
    out = Path(args.out)
    start = time.perf_counter()
    seconds = None
    try:
        if args.report_only:
            old = out / "results.json"
            seconds = json.loads(old.read_text()).get("seconds") if old.is_file() else None
        else:
            run_chain(out, args.frames, (args.size[0], args.size[1]), quiet=not args.verbose)
            seconds = time.perf_counter() - start
        results = compare(out)
    except (TorchcapError, OSError) as err:
        print(f"real path: {err}", file=sys.stderr)
        return 2
    results["fits"] = _calibration_fits(out)
    results["seconds"] = seconds
    (out / "results.json").write_text(json.dumps(results, indent=1))
    figures(out, results)
    path = write_report(out, results, seconds)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
