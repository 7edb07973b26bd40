"""The report's subjects section: what an unmeasured subject costs and what the shape estimate buys back.

Rows of other subjects than the nominal one, or fitted with another shape than the nominal dummy's, are reported
here (the other sections keep the nominal subject fitted with the nominal shape). Per motion and objective: each
subject's mean error fitted with the nominal dummy, its estimated shape and its true shape side by side; the
estimated dimensions against the true ones (``shapes.csv``); what the estimate costs in time. The figures quoted
are computed here from the rows themselves.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

#: The issue's targets, stated beside the measured figures: the estimate's mean error within this of the true
#: shape's (mm), lengths and widths within these of the truth (median over the dimensions, mm), at most this
#: much more time than a capture (fraction).
WITHIN_MM, LENGTH_MM, WIDTH_MM, EXTRA_TIME = 1.0, 10.0, 5.0, 0.30
SHAPE_ORDER = ("nominal", "estimate", "true")


def is_plain(table: pd.DataFrame) -> pd.Series:
    """``(rows,)`` the rows the other sections report: the nominal subject fitted with the nominal shape."""
    return (table["subject"] == "nominal") & (table["shape"] == "nominal")


def subjects_section(out: Path, plt, table: pd.DataFrame, column: str, statures: dict) -> list[str]:
    """The section's markdown lines (and its figures in ``out``) for the rows that are not :func:`is_plain`;
    ``statures``: each subject's height (m), by label; the dimensions come from ``out/shapes.csv``."""
    others = table[~is_plain(table)]
    if others.empty:
        return []
    rows = table[table["subject"].isin(set(others["subject"]))]  # (the nominal subject's nominal fit among them)
    lines = ["## Subjects and shapes", "",
             "Each subject fitted with the nominal dummy (`nominal`: an unmeasured subject), with dimensions estimated "
             "from the sequence (`estimate`, `torchcap.fitting.shape`) and with its true dimensions (`true`: measured "
             f"to the millimetre). Errors are the mean {column.replace('_', ' ')} over each subject's frames; the "
             "subject's height is its stature (`torchcap.bodies.shape`).", ""]
    for (motion, objective), group in rows.groupby(["motion", "objective"], sort=False):
        lines += [f"### {motion}, objective `{objective}`", ""]
        lines += _errors(out, plt, motion, objective, group, column, statures)
    shapes = out / "shapes.csv"
    lines += _dimensions(pd.read_csv(shapes, dtype={"subject": str, "rig": str}) if shapes.is_file() else None)
    lines += _times(rows)
    return lines


def _errors(out: Path, plt, motion: str, objective: str, group: pd.DataFrame, column: str,
            statures: dict) -> list[str]:
    means = group.groupby(["subject", "shape"], sort=False)[column].mean().unstack("shape")
    shapes = [s for s in SHAPE_ORDER if s in means.columns]
    header = ["subject", "height (m)"] + shapes
    both = "estimate" in shapes and "true" in shapes
    if both:
        header.append("estimate - true")
    if "nominal" in shapes and "true" in shapes:
        header.append("nominal - true")
    table = []
    for subject, row in means.iterrows():
        cells = [str(subject), f"{statures.get(subject, float('nan')):.3f}"]
        cells += [f"{row[s]:.2f}" for s in shapes]
        if both:
            cells.append(f"{row['estimate'] - row['true']:+.2f}")
        if "nominal" in shapes and "true" in shapes:
            cells.append(f"{row['nominal'] - row['true']:+.2f}")
        table.append(cells)
    mean = means.mean()
    table.append(["**mean**", ""] + [f"**{mean[s]:.2f}**" for s in shapes]
                 + ([f"**{mean['estimate'] - mean['true']:+.2f}**"] if both else [])
                 + ([f"**{mean['nominal'] - mean['true']:+.2f}**"] if "nominal" in shapes and "true" in shapes
                    else []))
    lines = ["Mean error (mm) per subject and shape:", ""] + _md(header, table) + [""]
    if both:
        gap = means["estimate"] - means["true"]
        within = int((gap <= WITHIN_MM).sum())
        lines += [f"With the estimated shape, {within} of {len(gap)} subjects are within {WITHIN_MM:g} mm of their "
                  f"fit with the true shape (the target: all); the gap is {gap.median():.2f} mm at the median, "
                  f"{gap.max():.2f} mm at worst.", ""]
    if "nominal" in shapes and "true" in shapes:
        cost = means["nominal"] - means["true"]
        lines += [f"An unmeasured subject fitted with the nominal dummy costs {cost.mean():.2f} mm on average "
                  f"({cost.max():.2f} mm at worst) against the same subject measured.", ""]
    lines += _figure(out, plt, motion, objective, means, shapes)
    return lines


def _figure(out: Path, plt, motion: str, objective: str, means: pd.DataFrame, shapes: list[str]) -> list[str]:
    from torchcap.report import _margins, _save

    fig, ax = plt.subplots(figsize=(7.0, 3.2))
    x = np.arange(len(means))
    width = 0.8 / len(shapes)
    for k, shape in enumerate(shapes):
        ax.bar(x + (k - (len(shapes) - 1) / 2) * width, means[shape].to_numpy(), width, label=shape)
    ax.set_xticks(x, [str(s) for s in means.index], rotation=45, ha="right", fontsize=7)
    ax.set_ylabel("mean error (mm)")
    ax.set_yscale("log")
    ax.set_title(f"{motion}, {objective}: error per subject and shape", fontsize=9)
    ax.legend(fontsize=7)
    _margins(fig, 0.7, 0.15, 0.9, 0.35)
    name = f"subjects-{motion}-{objective}.png"
    _save(plt, fig, out / name, 90)
    return [f"![error per subject and shape]({name})", ""]


def _dimensions(shapes: pd.DataFrame | None) -> list[str]:
    if shapes is None or shapes.empty:
        return []
    shapes = shapes.assign(kind=np.where(shapes["dimension"].str.endswith("_length"), "length", "width"),
                           abs_mm=shapes["error_mm"].abs())
    lines = ["### Estimated dimensions", "",
             "Estimated against true dimensions (`shapes.csv`): per motion and objective, the median over the "
             "subjects of each subject's median absolute error over its lengths and over its widths (trunk width and "
             "depth included), and the worst subject's; then each dimension's mean error (its bias) and mean "
             "absolute error over the subjects (mm).", ""]
    rows = []
    for (motion, objective), g in shapes.groupby(["motion", "objective"], sort=False):
        per = g.groupby(["subject", "kind"])["abs_mm"].median().unstack("kind")
        rows.append([motion, objective, f"{per['length'].median():.1f}", f"{per['length'].max():.1f}",
                     f"{per['width'].median():.1f}", f"{per['width'].max():.1f}",
                     f"{int((per['length'] <= LENGTH_MM).sum())} / {int((per['width'] <= WIDTH_MM).sum())} of "
                     f"{len(per)}"])
    lines += _md(["motion", "objective", "lengths: median", "worst", "widths: median", "worst",
                  f"subjects within {LENGTH_MM:g} / {WIDTH_MM:g} mm"], rows) + [""]
    by_dim = shapes.groupby(["dimension", "motion", "objective"], sort=False).agg(
        bias=("error_mm", "mean"), mean_abs=("abs_mm", "mean")).reset_index()
    keys = list(dict.fromkeys(zip(by_dim["motion"], by_dim["objective"])))
    header = ["dimension"] + [f"{m}, {o}: bias / abs" for m, o in keys]
    table_rows = []
    for name, g in by_dim.groupby("dimension", sort=False):
        cells = [name]
        for m, o in keys:
            hit = g[(g["motion"] == m) & (g["objective"] == o)]
            cells.append(f"{hit['bias'].iloc[0]:+.1f} / {hit['mean_abs'].iloc[0]:.1f}" if len(hit) else "-")
        table_rows.append(cells)
    return lines + _md(header, table_rows) + [""]


def _times(rows: pd.DataFrame) -> list[str]:
    """Fit time per frame per shape (mean over rows) and what the estimate adds."""
    if "estimate" not in set(rows["shape"]):
        return []
    lines = ["### What the estimate costs", "",
             "Fit milliseconds per frame of one row (mean over the rows; rows fitted in one batch share its time, "
             "and the estimate's rows run one at a time: compare within an objective whose rows run alone, as the "
             "improved objective's do). These are the sweep's own times, taken while its rows shared the machine "
             "with whatever else ran; `torchcap bench shape` measures the estimate's cost with the two captures "
             "alternated in one run (`reports/bench.md`).", ""]
    table = []
    for objective, g in rows.groupby("objective", sort=False):
        ms = g.groupby("shape")["fit_ms"].mean()
        cells = [objective] + [f"{ms[s]:.0f}" if s in ms else "-" for s in SHAPE_ORDER]
        for base in ("nominal", "true"):
            cells.append(f"{ms['estimate'] / ms[base] - 1:+.0%}" if base in ms and "estimate" in ms else "-")
        table.append(cells)
    return lines + _md(["objective", *SHAPE_ORDER, "estimate against nominal", "against true"], table) + [
        "", f"(The target: at most {EXTRA_TIME:.0%} more than a capture.)", ""]


def _md(header: list[str], rows: list[list[str]]) -> list[str]:
    return (["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
            + ["| " + " | ".join(r) + " |" for r in rows])


__all__ = ["subjects_section", "is_plain"]
