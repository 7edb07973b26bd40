"""The report of a studio plan (``DIR/report.md`` and its figures), computed from the plan folder's own files
(:mod:`torchcap.planner.search` lists them)."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd

from torchcap.errors import TorchcapError
from torchcap.report import STAT_LABELS, _margins, _md_table, _plt, _save, _stats

STATS = ("mean", "std", "variance", "min", "max")


def write_plan_report(out: str | Path) -> Path:
    """Write ``out/report.md``, ``fitness.png``, ``rig.png`` (and ``screen-check.png``); returns the report's path."""
    from torchcap.planner.config import parse_plan

    out = Path(out)
    if not (out / "plan.toml").is_file() or not (out / "plan.csv").is_file():
        raise TorchcapError(f"{out} is not a plan folder with finished generations (plan.toml, plan.csv)")
    stored = tomllib.loads((out / "plan.toml").read_text())
    base = stored.get("base", out)  # older plan folders: no clips, nothing relative to resolve
    config = parse_plan(stored["config"], base=base, where=str(out / "plan.toml"))
    rows = pd.read_csv(out / "plan.csv")
    plt = _plt()
    lines = [f"# {config.title or 'Studio plan'}", "",
             f"Generated from `{out}` (`torchcap plan`): {config.cameras} camera(s) mounted on the "
             f"{' and '.join(config.mount)} of the room {list(config.room)} m, keeping the active area "
             f"{list(config.active)} m in view; {config.image_size[0]}x{config.image_size[1]} images, lens "
             f"{_lens(config)}, aim {config.aim}; body `{config.body}`, {config.voxel_mm:g} mm voxels, objective "
             f"`{config.objective}`, condition `{config.condition}`. Search: CMA-ES (`cma`), {config.population} "
             f"candidates per generation, {rows['generation'].nunique()} generation(s) of {config.generations}, seed "
             f"{config.seed}, on {', '.join(config.motions)}; held out: {', '.join(config.validate) or 'none'}.", ""]
    lines += _found_section(out, config, rows)
    lines += _rig_section(out, plt, config)
    lines += _search_section(out, plt, config, rows)
    lines += _finalists_section(out, config)
    lines += _validation_section(out, config)
    lines += _check_section(out, plt, config)
    lines += _times_section(out)
    if config.notes:
        lines += ["## Notes", "", config.notes.strip(), ""]
    path = out / "report.md"
    path.write_text("\n".join(lines).rstrip() + "\n")
    return path


def _lens(config) -> str:
    return "fitted to the active area" if config.lens == "fit" else f"{config.lens[0]:g} to {config.lens[1]:g} px"


def _best_rig(out: Path):
    from torchcap.cameras.calibration import read_calibration

    path = out / "best.toml"
    return read_calibration(path) if path.is_file() else None


def _validation(out: Path) -> pd.DataFrame | None:
    path = out / "validate" / "results.csv"
    if not path.is_file():
        return None
    table = pd.read_csv(path, dtype={"rig": str, "condition": str})
    return table.replace({"rig": {"best.toml": "plan (best.toml)"}})


def _found_section(out: Path, config, rows: pd.DataFrame) -> list[str]:
    """What the search found, in words computed from the results."""
    lines = ["## What the search found", ""]
    finals = out / "finalists.csv"
    if not finals.is_file():
        return lines + ["The finalists have not been evaluated yet; rerun the plan's command to finish it.", ""]
    scores = pd.read_csv(finals, index_col="rig")
    best = scores.iloc[0]
    feasible = rows["feasible"].astype(bool)
    lines.append(f"- The best of {len(rows)} candidates ({int(feasible.sum())} feasible) is `{scores.index[0]}`, "
                 f"written as `best.toml`: {best['full_error_mm']:.2f} mm mean posture error over "
                 f"{_frames(config)} of {', '.join(config.motions)} with honest tracking and the "
                 f"`{config.objective}` objective "
                 f"(screen score {best['screen_error_mm']:.2f} mm; worst frame {best['max_mm']:.2f} mm; volume "
                 f"ratio {best['volume_ratio']:.3f}).")
    rig = _best_rig(out)
    if rig is not None:
        lines.append(f"- {_describe(rig, config)}")
    table = _validation(out)
    if table is not None:
        for objective, g in table.groupby("objective", sort=False):
            means = g.groupby("rig", sort=False)["posture_error_mm"].mean()
            ours = means.get("plan (best.toml)")
            others = means.drop("plan (best.toml)", errors="ignore")
            if ours is None or others.empty:
                continue
            beaten = [r for r, v in others.items() if ours < v]
            lines.append(f"- On the held-out motions ({', '.join(config.validate)}) with `{objective}`: "
                         f"{ours:.2f} mm, against " + ", ".join(f"{r} {v:.2f}" for r, v in others.items())
                         + f" mm; it beats {len(beaten)} of {len(others)}"
                         + (f" ({', '.join(beaten)})." if beaten else "."))
    return lines + [""]


def _describe(rig, config) -> str:
    """Where the best rig's cameras are, in words: heights, surfaces, spread of viewing directions."""
    centres = rig.centres.numpy()
    on_ceiling = np.isclose(centres[:, 2], config.room[5])
    heights = ", ".join(f"{z:.2f}" for z in centres[:, 2])
    axes = rig.R[:, 2].numpy()
    down = np.degrees(np.arcsin(np.clip(-axes[:, 2], -1, 1)))
    azimuths = np.sort(np.degrees(np.arctan2(centres[:, 1] - np.mean(config.active[1::3]),
                                             centres[:, 0] - np.mean(config.active[0::3]))) % 360)
    gaps = np.diff(np.concatenate([azimuths, azimuths[:1] + 360])) if len(azimuths) > 1 else np.array([360.0])
    return (f"Its cameras stand at heights {heights} m ({int(on_ceiling.sum())} on the ceiling), look down by "
            + ", ".join(f"{d:.0f}" for d in down) + " degrees; seen from above they are "
            + ", ".join(f"{g:.0f}" for g in gaps) + " degrees apart round the active area's centre.")


def _rig_section(out: Path, plt, config) -> list[str]:
    rig = _best_rig(out)
    if rig is None:
        return []
    _rig_figure(plt, rig, config, out / "rig.png")
    rows = []
    for i, name in enumerate(rig.names):
        c = rig.centres[i].numpy()
        axis = rig.R[i, 2].numpy()
        f = float(rig.K[i, 0, 0])
        fov = 2 * math.degrees(math.atan(rig.sizes[i, 0].item() / 2 / f))
        rows.append([name, f"({c[0]:.2f}, {c[1]:.2f}, {c[2]:.2f})", f"({axis[0]:.2f}, {axis[1]:.2f}, {axis[2]:.2f})",
                     f"{f:.1f}", f"{fov:.0f}"])
    return (["## The best rig", "", "Camera centres (m), viewing directions (unit optical axes), focal lengths and "
             "horizontal fields of view; `best.toml` holds the calibration (`rigs = [\"best.toml\"]` in a sweep, "
             "`--calib best.toml` for carve and capture).", ""]
            + _md_table(["camera", "centre", "looks along", "focal (px)", "field of view (deg)"], rows)
            + ["", "![top and side views of the best rig](rig.png)", ""])


def _box_lines(ax, box, a: int, b: int, **style) -> None:
    lo, hi = (box[a], box[b]), (box[a + 3], box[b + 3])
    ax.plot([lo[0], hi[0], hi[0], lo[0], lo[0]], [lo[1], lo[1], hi[1], hi[1], lo[1]], **style)


def _rig_figure(plt, rig, config, path: Path) -> None:
    """Top (x, y) and side (x, z) views: room, active area, cameras and their optical axes to the aim depth."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.6))
    centres = rig.centres.numpy()
    forward = rig.R[:, 2].numpy()
    reach = 0.35 * max(config.room[3] - config.room[0], config.room[4] - config.room[1])
    for ax, (a, b), title in zip(axes, ((0, 1), (0, 2)), ("top view (x, y)", "side view (x, z)")):
        _box_lines(ax, config.room, a, b, color="0.5", lw=1, label="room")
        _box_lines(ax, config.active, a, b, color="tab:green", lw=1.5, label="active area")
        for i, name in enumerate(rig.names):
            ax.plot(centres[i, a], centres[i, b], "o", color="tab:red")
            ax.annotate("", xy=(centres[i, a] + reach * forward[i, a], centres[i, b] + reach * forward[i, b]),
                        xytext=(centres[i, a], centres[i, b]), arrowprops={"arrowstyle": "->", "color": "tab:red"})
            ax.annotate(name, (centres[i, a], centres[i, b]), textcoords="offset points", xytext=(4, 4), fontsize=8)
        ax.set_aspect("equal")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("xyz"[a] + " (m)")
        ax.set_ylabel("xyz"[b] + " (m)")
    axes[0].legend(loc="upper right", fontsize=7)
    _margins(fig, 0.6, 0.2, 0.5, 0.3, wspace=0.25)
    _save(plt, fig, path, 90)


def _search_section(out: Path, plt, config, rows: pd.DataFrame) -> list[str]:
    per = []
    for g, part in rows.groupby("generation"):
        ok = part[part["feasible"].astype(bool)]
        per.append({"generation": g, "best": part["fitness"].min(),
                    "median": ok["fitness"].median() if len(ok) else np.nan, "feasible": len(ok), "all": len(part)})
    table = pd.DataFrame(per)
    table["best so far"] = table["best"].cummin()
    fig, ax = plt.subplots(figsize=(7, 3.6))
    ax.plot(table["generation"], table["best so far"], "-", color="tab:red", label="best so far")
    ax.plot(table["generation"], table["best"], ".", color="tab:red", alpha=0.5, label="best of the generation")
    ax.plot(table["generation"], table["median"], "-", color="tab:blue", label="median (feasible)")
    ax.set_xlabel("generation")
    ax.set_ylabel("screen score (mm)")
    ax.set_yscale("log")
    ax.legend(fontsize=8)
    _margins(fig, 0.7, 0.2, 0.5, 0.2)
    _save(plt, fig, out / "fitness.png", 90)
    first, last = table.iloc[0], table.iloc[-1]
    return ["## The search", "",
            f"Screen score per generation (the mean posture error of {config.screen_frames} frame(s) per search "
            f"motion, each fitted for {config.screen_iterations} steps from the true posture of the frame before; "
            f"`torchcap.planner.evaluate`). A candidate with a camera that cannot keep the active area in view "
            f"scores {2000:g} mm plus 100 per such camera. Best of the first generation {first['best']:.2f} mm, "
            f"best found {last['best so far']:.2f} mm; feasible candidates {int(table['feasible'].sum())} of "
            f"{int(table['all'].sum())}. Every candidate is in `plan.csv`.", "",
            "![fitness per generation](fitness.png)", ""]


def _frames(config) -> str:
    return "every frame" if config.frames is None else f"frames {config.frames}"


def _finalists_section(out: Path, config) -> list[str]:
    path = out / "finalists.csv"
    if not path.is_file():
        return []
    scores = pd.read_csv(path)
    motions = [c for c in scores.columns if c.endswith("_mm") and c not in ("screen_error_mm", "full_error_mm",
                                                                             "max_mm")]
    header = ["rig", "screen (mm)", "full (mm)"] + [m.replace("_mm", "") + " (mm)" for m in motions] + [
        "worst frame (mm)", "volume ratio"]
    rows = [[r["rig"], f"{r['screen_error_mm']:.2f}", f"{r['full_error_mm']:.2f}"]
            + [f"{r[m]:.2f}" for m in motions] + [f"{r['max_mm']:.2f}", f"{r['volume_ratio']:.3f}"]
            for _, r in scores.iterrows()]
    return (["## Finalists", "", f"The best-screened candidates, each tracked over {_frames(config)} of the search "
             "motions (`finalists/`, a sweep folder); the lowest full error is the best rig.", ""]
            + _md_table(header, rows) + [""])


def _validation_section(out: Path, config) -> list[str]:
    table = _validation(out)
    if table is None:
        return []
    lines = ["## Against the presets on held-out motions", "",
             "The best rig, every preset with as many cameras and P1+top (five), tracked over the whole held-out "
             "motions, which the search never saw (`validate/`, a sweep folder with its own report). Posture error "
             "(mm) over the frames; standard deviations are over frames.", ""]
    for (motion, objective), g in table.groupby(["motion", "objective"], sort=False):
        rigs = list(dict.fromkeys(g["rig"]))
        stats = {r: _stats(g[g["rig"] == r]["posture_error_mm"].to_numpy(float)) for r in rigs}
        cameras = {r: int(g[g["rig"] == r]["n_cameras"].iloc[0]) for r in rigs}
        rows = [[STAT_LABELS[s]] + [f"{stats[r][s]:.2f}" for r in rigs] for s in STATS]
        rows.append(["Volume ratio (mean)"] + [f"{g[g['rig'] == r]['volume_ratio'].mean():.3f}" for r in rigs])
        lines += [f"### {motion}, objective `{objective}`", ""]
        lines += _md_table(["statistic"] + [f"{r} ({cameras[r]} cameras)" for r in rigs], rows) + [""]
    return lines


def _check_section(out: Path, plt, config) -> list[str]:
    path = out / "screen-check.csv"
    if not path.is_file():
        return []
    from scipy.stats import spearmanr

    table = pd.read_csv(path).dropna(subset=["full_error_mm"])
    rho = spearmanr(table["screen_error_mm"], table["full_error_mm"]).statistic
    rho_volume = spearmanr(table["screen_volume_ratio"], table["full_error_mm"]).statistic
    top = max(1, len(table) // 5)
    by_screen = set(table.nsmallest(top, "screen_error_mm")["rig"])
    by_full = set(table.nsmallest(top, "full_error_mm")["rig"])
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.8))
    axes[0].scatter(table["screen_error_mm"], table["full_error_mm"], s=12)
    axes[0].set_xlabel("screen score (mm)")
    axes[1].scatter(table["screen_volume_ratio"], table["full_error_mm"], s=12)
    axes[1].set_xlabel("volume ratio")
    for ax in axes:
        ax.set_ylabel("full evaluation (mm)")
        ax.set_yscale("log")
    axes[0].set_xscale("log")
    _margins(fig, 0.7, 0.2, 0.5, 0.2, wspace=0.35)
    _save(plt, fig, out / "screen-check.png", 90)
    return ["## How well the screen ranks rigs", "",
            f"{len(table)} random feasible rigs (drawn uniformly from the search space), each screened and tracked "
            f"over {_frames(config)} of {', '.join(config.motions)} (`screen-check/`). Spearman's rank correlation "
            f"of the screen score with the full evaluation: rho = {rho:.3f}; of the volume ratio (render and carve "
            f"only): rho = {rho_volume:.3f}. Of the {top} best rigs by the full evaluation, the screen's {top} best "
            f"hold "
            f"{len(by_screen & by_full)}.", "", "![screen against full evaluation](screen-check.png)", ""]


def _times_section(out: Path) -> list[str]:
    path = out / "times.csv"
    if not path.is_file():
        return []
    times = pd.read_csv(path)
    labels = {"search_s": "search", "finalists_s": "finalists", "validate_s": "validation", "check_s": "screen check"}
    rows = [[r["finished"]] + [("-" if pd.isna(r.get(k)) else f"{r[k] / 60:.1f}") for k in labels if k in times]
            for _, r in times.iterrows()]
    return (["## Time taken", "", "Wall time of each run of the plan's command (minutes; a resumed plan has several "
             "rows, each counting only what it computed).", ""]
            + _md_table(["finished"] + [v for k, v in labels.items() if k in times], rows) + [""])
