"""Sweep reports: ``DIR/report.md`` with PNG figures beside it, from a sweep's CSVs.

Sections: summary tables in the paper's form (mean, standard deviation,
variance, minimum, maximum of the per-frame posture error) with the paper's
published values beside ours where a configuration matches a paper
experiment; volume ratios; per-frame posture error, volume ratio and D curves;
per-part mean errors; overlays of true (blue) and recovered (red) postures at
the best and worst frames; times. Figures use matplotlib's non-interactive
Agg backend.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from torchcap import bodies
from torchcap.bodies import segment_names
from torchcap.errors import TorchcapError
from torchcap.fitting.config import FitConfig
from torchcap.report.paper import ARRANGEMENTS, SOURCES, STATS, published, published_parts
from torchcap.report.summary import edge_notes, error_column, failure_notes, summary_table, whole_motion
from torchcap.sweep.config import SweepConfig
from torchcap.sweep.store import with_condition

__all__ = ["write_report", "load", "summary_table", "error_column"]

STAT_LABELS = {"mean": "Mean", "std": "Standard deviation", "variance": "Variance", "min": "Minimum", "max": "Maximum"}
CONFIG = ["rig", "voxel_mm", "condition"]


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _margins(fig, left: float, right: float, bottom: float, top: float, wspace: float = 0.2, hspace: float = 0.2):
    """Fixed figure margins in inches (``tight_layout`` measures every label and took half of a report's time)."""
    w, h = fig.get_size_inches()
    fig.subplots_adjust(left=left / w, right=1 - right / w, bottom=bottom / h, top=1 - top / h,
                        wspace=wspace, hspace=hspace)


def _save(plt, fig, path: Path, dpi: int) -> None:
    """Save a figure as a palette PNG (a few times smaller than matplotlib's RGBA; the reports are committed)."""
    import io

    from PIL import Image

    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi)
    plt.close(fig)
    buffer.seek(0)
    with Image.open(buffer) as image:
        # fast octree quantisation: a tenth of the report's time less than median cut with optimize, and smaller
        image.convert("RGB").quantize(colors=128, method=Image.Quantize.FASTOCTREE).save(path)


def load(out: str | Path) -> tuple[dict, pd.DataFrame]:
    """The stored config and the wide table (results, part errors and fitted parameters) of a sweep folder."""
    out = Path(out)
    stored = out / "sweep.toml"
    if not out.is_dir():
        raise TorchcapError(f"sweep folder {out} not found")
    if not stored.is_file():
        raise TorchcapError(f"{out} is not a sweep folder (no sweep.toml); run `torchcap sweep CONFIG --out {out}`")
    config = tomllib.loads(stored.read_text()).get("config", {})
    files = {name: out / f"{name}.csv" for name in ("results", "parts", "poses")}
    for path in files.values():
        if not path.is_file():
            raise TorchcapError(f"{path} is missing; rerun the sweep to rebuild it")
    keys = ["motion", "subject", "rig", "voxel_mm", "condition", "objective", "shape", "frame"]
    tables = [with_condition(pd.read_csv(p, dtype={"rig": str, "condition": str, "subject": str, "shape": str}))
              for p in files.values()]
    if tables[0].empty:
        raise TorchcapError(f"{files['results']} holds no rows yet; nothing to report")
    wide = tables[0]
    for extra in tables[1:]:
        wide = wide.merge(extra.drop(columns=[c for c in ("n_cameras",) if c in extra]), on=keys, how="left")
    return config, wide


def _label(rig: str, voxel: float, condition: str = "ideal") -> str:
    return f"{rig}, {voxel:g} mm" + ("" if condition == "ideal" else f", {condition}")


def _configs(group: pd.DataFrame) -> list[tuple[str, float, str]]:
    return list(dict.fromkeys(zip(group["rig"], group["voxel_mm"].astype(float), group["condition"])))


def _stats(e: np.ndarray) -> dict:
    return {"mean": e.mean(), "std": e.std(), "variance": e.var(), "min": e.min(), "max": e.max()}


def _md_table(header: list[str], rows: list[list[str]]) -> list[str]:
    return (["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
            + ["| " + " | ".join(r) + " |" for r in rows])


_TRACKING = {
    "hypotheses": "Tracking keeps several postures per row where a limb's folding is ambiguous, re-fits limbs that "
                  "leave the hull and chooses each row's path over the sequence (`torchcap.fitting.hypotheses`). ",
    "paper": "Tracking is the paper's procedure: one posture per row, each frame started from the last result. ",
}


def write_report(out: str | Path, views: bool = True) -> Path:
    """Write ``out/report.md`` and its figures, and with ``views`` the 3D page ``out/views.html`` of every row's
    best and worst frames (:mod:`torchcap.view`; not for a body without a mesh); returns the report's path."""
    from torchcap.report.conditions import conditions_section, curves
    from torchcap.report.subjects import is_plain, subjects_section
    from torchcap.view.sources import clips_as_run, stored_config

    out = Path(out)
    config, everything = load(out)
    parsed = stored_config(config, out)
    clips = clips_as_run(parsed, out)
    gone = [name for name, here in clips.items() if not here]  # their true postures are not here: no pictures
    sets = dict(parsed.condition_sets)
    on_curves = {n for _, levels in curves(sets).values() for n in levels}
    # a curve's levels have the conditions section; other subjects and shapes the subjects section
    wide = everything[~everything["condition"].isin(on_curves) & is_plain(everything)]
    viewable = wide[~wide["motion"].isin(gone)]
    views = views and _has_mesh(bodies.make(config.get("body", "simple"))) and not viewable.empty
    rows = {row: k for k, row in enumerate(_rows(viewable))} if views else {}
    plt = _plt()
    body_name = config.get("body", "simple")
    body = bodies.make(body_name)
    title = config.get("title") or "torchcap sweep"
    lines = [f"# {title}", "",
             f"Generated by `torchcap report {out}` from `results.csv`, `parts.csv` and `poses.csv` "
             f"(body `{body_name}`; motions {', '.join(parsed.motions)}; "
             f"rigs {', '.join(config.get('rigs', []))}; voxels "
             f"{', '.join(f'{v:g}' for v in config.get('voxel_mm', []))} mm; objectives "
             f"{', '.join(config.get('fit', {}).get('objective', ['paper']))}; tracking "
             f"`{config.get('fit', {}).get('tracking', FitConfig.tracking)}`). "
             + _TRACKING[config.get("fit", {}).get("tracking", FitConfig.tracking)]
             + body.error_description
             + ("Fits see each hull's component of largest volume, as the paper's tracker does (section 3.3). "
                if config.get("components", SweepConfig.components) == "connected"
                else "Fits see every component of each hull. ")
             + "Standard deviations are over frames (population). "
             "Published values are the paper's tables for the same motion, rig and voxel size.", ""]
    comparisons = []
    for motion, by_motion in wide.groupby("motion", sort=False):
        lines += [f"## {motion}", ""]
        lines += _clip_section(body, parsed.motion(motion), clips.get(motion, True))
        lines += _volume_section(out, plt, motion, by_motion)
        for objective, group in by_motion.groupby("objective", sort=False):
            lines += [f"### {motion}, objective `{objective}`", ""]
            table, compared = _summary_section(motion, objective, group, body_name)
            lines += table
            comparisons += compared
            lines += _curves_section(out, plt, motion, objective, group, body.error_column)
            lines += _parts_section(out, plt, motion, objective, group, body_name)
            if motion not in gone:
                lines += _overlay_section(out, plt, motion, objective, group, body,
                                          lambda rig, m=motion: parsed.truth(body, m, rig).numpy())
            lines += _views_links(group, objective, rows)
    lines += conditions_section(out, plt, everything[is_plain(everything)], sets, body.error_column)
    lines += subjects_section(out, plt, everything, body.error_column, _statures(parsed, body))
    edges = edge_notes(everything)
    if edges:
        lines += ["## Subjects leaving the views", ""] + [f"- {line}" for line in edges] + [""]
    failures = failure_notes(everything)
    if failures:
        lines += ["## Failed frames", ""] + [f"- {line}" for line in failures] + [""]
    lines += _objectives_section(wide, body.error_column)
    lines += _times_section(wide) if not wide.empty else []
    lines += ["## Against the paper", ""]
    if comparisons:
        lines += comparisons + [""]
    else:
        lines += ["No configuration of this sweep matches a published experiment of the paper.", ""]
    arrangements = set(config.get("rigs", []))
    if len(arrangements) > 2:
        lines += ["What the paper reports about camera arrangements (Fig. 11 plots D without units, so there are "
                  "no numbers to set beside ours):", ""] + [f"- {a}" for a in ARRANGEMENTS] + [""]
        lines += _converging_axes(wide, error_column(body_name))
    notes = config.get("notes", "").strip()
    if notes:
        lines += ["## Discussion", "", notes, ""]
    if views:
        _write_views(out, config, viewable, body, title)
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path


def _statures(parsed: SweepConfig, body) -> dict:
    """Each subject's height (m), by label (none for a body of one size)."""
    from torchcap.bodies.shape import subject_shape

    layout = body.shape_layout
    if layout is None:
        return {}
    return {label: float(layout.stature(subject_shape(layout, spec))) for label, spec in parsed.subjects}


def _has_mesh(body) -> bool:
    """Does the body export a mesh (:meth:`~torchcap.bodies.base.Body.posed_mesh`), which the 3D page draws?"""
    from torchcap.bodies.base import Body

    return type(body).posed_mesh is not Body.posed_mesh


def _rows(wide: pd.DataFrame) -> list[tuple]:
    from torchcap.view.sources import sweep_rows

    return sweep_rows(wide)


def _views_links(group, objective, rows: dict) -> list[str]:
    """One link per configuration to its best and worst frames in ``views.html`` (none without views)."""
    if not rows:
        return []
    links = []
    for (rig, voxel, condition), g in group.groupby(CONFIG, sort=False):
        row = (g["motion"].iloc[0], rig, voxel, objective, condition)
        links.append(f"[{_label(rig, float(voxel), condition)}](views.html#seq={rows[row]})")
    return ["In 3D, the best and worst frames (hull, true and recovered dummies, cameras): " + ", ".join(links), ""]


def _write_views(out: Path, config: dict, wide: pd.DataFrame, body, title: str) -> None:
    """``views.html``: for every row, its best and worst frames by the body's error measure."""
    from torchcap.view import write_page
    from torchcap.view.sources import stored_config, sweep_sequences

    parsed = stored_config(config, out)
    err = body.error_column
    requests = []
    for row in _rows(wide):
        g = wide[(wide["motion"] == row[0]) & (wide["rig"] == row[1]) & (wide["voxel_mm"] == row[2])
                 & (wide["objective"] == row[3]) & (wide["condition"] == row[4])]
        best, worst = int(g.loc[g[err].idxmin(), "frame"]), int(g.loc[g[err].idxmax(), "frame"])
        name = f"{row[0]}, {_label(row[1], float(row[2]), row[4])}, {row[3]}: best and worst frames"
        requests.append((row, list(dict.fromkeys([best, worst])), name))
    write_page(sweep_sequences(parsed, wide, requests), f"{title}: best and worst frames", out / "views.html")


def _converging_axes(wide: pd.DataFrame, err: str) -> list[str]:
    """ORT (P1 moved with the subject) against P1 (the same cameras, fixed), for the paper's converging-axes finding."""
    lines = []
    for fixed, moving in (("P1", "ORT"), ("P1+top", "ORT+top")):
        for (motion, voxel, condition, objective), g in wide.groupby(["motion", "voxel_mm", "condition", "objective"],
                                                                     sort=False):
            means = g.groupby("rig")[err].mean()
            ratios = g.groupby("rig")["volume_ratio"].mean()
            if fixed in means and moving in means:
                diff = means[moving] - means[fixed]
                lines.append(f"- {motion}, {_label(moving, voxel, condition)}, `{objective}`: {means[moving]:.2f} mm "
                             f"against {fixed}'s {means[fixed]:.2f} (converging axes {abs(diff):.2f} mm "
                             f"{'better' if diff < 0 else 'worse'}; volume ratio {ratios[moving]:.3f} against "
                             f"{ratios[fixed]:.3f}).")
    if not lines:
        return []
    return ["The paper's ORT (P1's cameras moved with the subject, so the axes always meet on it) against P1:", ""] + (
        lines + [""])


def _summary_section(motion, objective, group, body_name):
    configs = _configs(group)
    header = ["statistic"] + [_label(*c) for c in configs]
    err = error_column(body_name)
    ours = {c: _stats(g[err].to_numpy(float)) for c, g in group.groupby(CONFIG, sort=False)}
    complete = whole_motion(body_name, motion, group["frame"].nunique())  # the paper's are over whole sequences
    paper = {c: published(motion, c[0], c[1], body_name) if complete and c[2] == "ideal" else None
             for c in configs}
    rows = []
    for stat in STATS:
        cells = [STAT_LABELS[stat]]
        for c in configs:
            cell = f"{ours[c][stat]:.2f}"
            if paper[c] and stat in paper[c]:  # Tables 4-7 give no variance
                cell += f" ({paper[c][stat]:.2f})"
            cells.append(cell)
        rows.append(cells)
    if err != "posture_error_mm":
        rows.append(["posture error (axes), mean"] + [f"{g['posture_error_mm'].mean():.2f}"
                                                      for _, g in group.groupby(CONFIG, sort=False)])
    have_paper = any(paper.values())
    measure = "Vertex error" if err == "vertex_error_mm" else "Posture error"
    caption = (f"{measure} (mm) over {group['frame'].nunique()} frames; "
               + ("in brackets the paper's published value ("
                  + ", ".join(sorted({SOURCES[(body_name, motion, r, int(v))] for (r, v, c) in configs
                                      if paper[(r, v, c)]}))
                  + ")." if have_paper else "no published values for these."))
    compared = []
    for c in configs:
        if paper[c]:
            diff = ours[c]["mean"] - paper[c]["mean"]
            verdict = "better than" if diff < 0 else "worse than"
            compared.append(f"- {motion}, {_label(*c)}, objective `{objective}`: mean {ours[c]['mean']:.2f} mm, "
                            f"max {ours[c]['max']:.2f} mm; the paper {paper[c]['mean']:.2f} / {paper[c]['max']:.2f} mm "
                            f"({abs(diff):.2f} mm {verdict} the paper's mean).")
    return [caption, ""] + _md_table(header, rows) + [""], compared


def _clip_section(body, source, here: bool) -> list[str]:
    """What a clip from a file held and what retargeting it did (nothing for a built-in motion); for a clip that is
    not here as the sweep read it, that the report leaves out what needs its true postures."""
    from torchcap.motions import MotionSpec, describe, load, read_clip

    if not isinstance(source, MotionSpec):
        return []
    if not here:
        return [f"The clip `{source.file}` is {'not here' if not source.digest else 'not the file the sweep read'}: "
                "this report gives its numbers but not the pictures that need its true postures (overlays, 3D "
                "views). Put the sweep's file back to have them.", ""]
    lines = describe(read_clip(source), load(body, source), source, body)
    return ["Retargeted from a clip (`torchcap motion-info`):", "", "```", *lines, "```", ""]


def _volume_section(out, plt, motion, by_motion):
    one = by_motion[by_motion["objective"] == by_motion["objective"].iloc[0]]  # hulls do not depend on the objective
    rows = []
    for c, g in one.groupby(CONFIG, sort=False):
        r = g["volume_ratio"].to_numpy(float)
        rows.append([_label(*c), str(int(g["n_cameras"].iloc[0])), f"{r.mean():.3f}", f"{r.min():.3f}",
                     f"{r.max():.3f}", f"{g['boundary_voxels'].mean():.0f}"])
    name = f"volume-{motion}.png"
    _curves(plt, one, "volume_ratio", "volume ratio (hull / true)", f"{motion}: volume ratio per frame", out / name)
    return (["Volume ratio (carved hull volume by the paper's formula / true dummy volume) over the frames:", ""]
            + _md_table(["rig, voxel", "cameras", "mean", "min", "max", "boundary voxels (mean)"], rows)
            + ["", f"![volume ratio per frame]({name})", ""])


def _curves(plt, group, column, ylabel, title, path, log=False):
    """One panel per voxel size, one line per rig and condition: ``column`` against frame."""
    from matplotlib.ticker import MaxNLocator

    voxels = list(dict.fromkeys(group["voxel_mm"].astype(float)))
    fig, axes = plt.subplots(1, len(voxels), figsize=(4.6 * len(voxels) + 1.2, 3.6), squeeze=False, sharey=True)
    for ax, voxel in zip(axes[0], voxels):
        part = group[group["voxel_mm"].astype(float) == voxel]
        for (rig, condition), g in part.groupby(["rig", "condition"], sort=False):
            label = rig if condition == "ideal" else f"{rig}, {condition}"
            ax.plot(g["frame"], g[column], marker=".", lw=1.2, label=label, ls="--" if "+top" in rig else "-")
        ax.set_title(f"{voxel:g} mm voxels")
        ax.set_xlabel("frame")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        if log and (part[column] > 0).any():  # a row of no hull points has D = 0: no log scale to draw
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel(ylabel)
    axes[0][-1].legend(fontsize=8, loc="best")
    fig.suptitle(title)
    _margins(fig, left=0.8, right=0.2, bottom=0.55, top=0.75, wspace=0.08)
    _save(plt, fig, path, dpi=80)


def _curves_section(out, plt, motion, objective, group, column):
    err, dname = f"error-{motion}-{objective}.png", f"D-{motion}-{objective}.png"
    measure = column.replace("_mm", "").replace("_", " ")
    _curves(plt, group, column, f"{measure} (mm)", f"{motion}, objective {objective}: {measure} per frame", out / err)
    _curves(plt, group, "objective_D", "D (m², sum over boundary centres)",
            f"{motion}, objective {objective}: the paper's D at the fit", out / dname, log=True)
    return [f"![{measure} per frame]({err})", "",
            f"![D per frame]({dname})", "",
            "D is the paper's objective at each frame's result (its Fig. 11 for the arrangement study); "
            "it sums over boundary centres, so it is comparable between rigs at one voxel size only.", ""]


def _parts_section(out, plt, motion, objective, group, body_name):
    configs = _configs(group)
    names = segment_names(body_name)
    means = np.array([[g[name].mean() for name in names] for _, g in group.groupby(CONFIG, sort=False)])
    name = f"parts-{motion}-{objective}.png"
    fig, ax = plt.subplots(figsize=(9.5, 0.45 * len(configs) + 2.4))
    im = ax.imshow(means, cmap="viridis", aspect="auto")
    ax.set_xticks(range(len(names)), names, rotation=45, ha="right", fontsize=8)
    ax.set_yticks(range(len(configs)), [_label(*c) for c in configs], fontsize=8)
    for i in range(means.shape[0]):
        for j in range(means.shape[1]):
            ax.text(j, i, f"{means[i, j]:.0f}", ha="center", va="center", fontsize=7,
                    color="white" if means[i, j] < means.max() * 0.6 else "black")
    fig.colorbar(im, ax=ax, label="mean segment error (mm)")
    ax.set_title(f"{motion}, objective {objective}: mean error per body part")
    _margins(fig, left=1.6, right=0.1, bottom=1.0, top=0.4)
    _save(plt, fig, out / name, dpi=80)
    rows = [[_label(*c)] + [f"{v:.1f}" for v in means[i]] for i, c in enumerate(configs)]
    complete = whole_motion(body_name, motion, group["frame"].nunique())
    for c in configs:
        table2 = published_parts(motion, c[0], c[1], body_name) if complete and c[2] == "ideal" else None
        if table2:
            rows.append([f"paper (Table 2), {_label(*c)}"] + [f"{table2[n]:.1f}" for n in names])
    return (["Mean segment (axis) error per body part (mm):", ""] + _md_table(["rig, voxel"] + list(names), rows)
            + ["", f"![per-part errors]({name})", ""])


def _skeleton(body, poses: np.ndarray):
    sk = body(torch.tensor(poses, dtype=torch.float64))
    return sk.starts.numpy(), sk.ends.numpy(), body.axis_radii.numpy()


def _draw(ax, starts, ends, radii, color, view):
    """The segments' axes in the plane of axis ``view[0]`` and z, as one line collection (the figures came out
    the same to the byte as with one line per segment, with fewer artists to build)."""
    from matplotlib.collections import LineCollection

    a = view[0]
    lines = np.stack([np.stack([starts[:, a], starts[:, 2]], -1), np.stack([ends[:, a], ends[:, 2]], -1)], 1)
    ax.add_collection(LineCollection(lines, colors=color, linewidths=np.maximum(1.5, 60 * radii), alpha=0.55,
                                     capstyle="round"))


def _overlay_section(out, plt, motion, objective, group, body, truth_in):
    """Best and worst frames of each row, true and recovered; ``truth_in(rig)`` ``(T, P)`` the motion's true
    postures in a rig's rows."""
    err = body.error_column
    configs = _configs(group)
    name = f"overlay-{motion}-{objective}.png"
    fig, axes = plt.subplots(len(configs), 4, figsize=(10, 2.6 * len(configs) + 0.6), squeeze=False)
    params = body.parameter_names()
    for row, (c, g) in enumerate(group.groupby(CONFIG, sort=False)):
        g = g.reset_index(drop=True)
        truth = truth_in(c[0])
        picks = [("best", int(g[err].idxmin())), ("worst", int(g[err].idxmax()))]
        for k, (which, i) in enumerate(picks):
            frame = int(g.loc[i, "frame"])
            fitted = g.loc[[i], params].to_numpy(float)
            ts, te, radii = _skeleton(body, truth[[frame]])
            fs, fe, _ = _skeleton(body, fitted)
            centre = truth[frame, :3]
            for v, (view, axis_name) in enumerate((((0, 1), "x"), ((1, 0), "y"))):
                ax = axes[row][2 * k + v]
                _draw(ax, ts[0], te[0], radii, "tab:blue", view)
                _draw(ax, fs[0], fe[0], radii, "tab:red", view)
                ax.set_xlim(centre[view[0]] - 0.8, centre[view[0]] + 0.8)
                ax.set_ylim(-0.05, 1.85)
                ax.set_aspect("equal")
                ax.tick_params(labelsize=6)
                ax.set_xlabel(f"{axis_name} (m)", fontsize=7)
                ax.set_title(f"{_label(*c)}\n{which}: frame {frame}, {g.loc[i, err]:.1f} mm",
                             fontsize=8)
    fig.suptitle(f"{motion}, objective {objective}: true (blue) and recovered (red) postures, "
                 "seen along y (x-z plane) and along x (y-z plane)", fontsize=9)
    _margins(fig, left=0.35, right=0.1, bottom=0.4, top=0.8, wspace=0.3, hspace=0.45)
    _save(plt, fig, out / name, dpi=64)
    return [f"![true and recovered postures]({name})", ""]


def _objectives_section(wide, err):
    objectives = list(dict.fromkeys(wide["objective"]))
    if len(objectives) < 2:
        return []
    rows = []
    for (m, r, v, c), g in wide.groupby(["motion", "rig", "voxel_mm", "condition"], sort=False):
        cells = [m, _label(r, float(v), c)]
        for o in objectives:
            e = g.loc[g["objective"] == o, err].to_numpy(float)
            cells.append(f"{e.mean():.2f} / {e.max():.2f}" if len(e) else "-")
        rows.append(cells)
    measure = "vertex error" if err == "vertex_error_mm" else "posture error"
    return (["## Objectives compared", "", f"Mean / maximum {measure} (mm):", ""]
            + _md_table(["motion", "rig, voxel"] + [f"`{o}`" for o in objectives], rows) + [""])


def _times_section(wide):
    rows = []
    for (m, r, v, c, o), g in wide.groupby(["motion", "rig", "voxel_mm", "condition", "objective"], sort=False):
        rows.append([m, _label(r, float(v), c), o, f"{g['render_ms'].mean():.1f}", f"{g['carve_ms'].mean():.1f}",
                     f"{g['fit_ms'].median():.0f}", f"{g['iterations'].mean():.0f}",
                     f"{g['hypotheses'].mean():.2f}" if "hypotheses" in g else "-",
                     f"{int(g['recoveries'].sum())}" if "recoveries" in g else "-"])
    return (["## Times", "", "Milliseconds per frame of one row, amortised over the batch the row ran in "
             "(render per rig, carve per rig and voxel size, fit per row); fit is the median over frames. Iterations "
             "count the steps of all of a row's fits at a frame; hypotheses are the postures the tracker kept per "
             "frame (mean), recoveries the frames at which a lost limb's re-fit made the chosen path.", ""]
            + _md_table(["motion", "rig, voxel", "objective", "render", "carve", "fit", "iterations", "hypotheses",
                         "recoveries"], rows) + [""])
