"""The report's conditions section: error against each condition's level, and the levels a studio can afford.

A condition table whose one magnitude is a list (``[condition.jitter] mask_jitter_px = [0.5, 1, 2]``, maybe with
a list of seeds) is a curve: its sets' mean error against that magnitude, ``ideal`` at level 0, one line per
(motion, rig, voxel, objective), the spread over seeds as a band. The budget of a curve is the level at which the
mean error first exceeds the ideal's by 2 mm and by 5 mm, interpolated linearly between the levels measured.
Other sets (several magnitudes at once, such as a ``realistic`` set) get a table of their own.
"""

from __future__ import annotations

from dataclasses import fields

import numpy as np
import pandas as pd

from torchcap.conditions import Condition

#: the budgets stated: extra mean error (mm) over ideal conditions
BUDGETS_MM = (2.0, 5.0)
_MAGNITUDES = [f.name for f in fields(Condition) if f.name != "seed"]
_UNITS = {"mask_jitter_px": "px", "mask_erode_px": "px", "holes": "of the area", "shadow_m": "m",
          "drop": "probability", "calib_rot_deg": "degrees", "calib_pos_mm": "mm", "calib_focal_pct": "%",
          "sync_frames": "frames", "clothing_mm": "mm", "clean_px": "px",
          "tolerance_px": "px"}


def curves(sets: dict[str, Condition]) -> dict[str, tuple[str, dict[str, float]]]:
    """``base name -> (magnitude, {set name: level})`` of every table that varies one magnitude (seeds aside)."""
    groups: dict[str, list[str]] = {}
    for name in sets:
        if "(" in name:
            groups.setdefault(name.split("(", 1)[0], []).append(name)
    out = {}
    for base, names in groups.items():
        varying = [k for k in _MAGNITUDES if len({getattr(sets[n], k) for n in names}) > 1]
        if len(varying) == 1:
            key = varying[0]
            out[base] = (key, {n: float(getattr(sets[n], key)) for n in names})
    return out


def crossing(levels: np.ndarray, errors: np.ndarray, threshold: float) -> float | None:
    """The first level at which ``errors`` (ascending ``levels``) reach ``threshold``, linearly interpolated;
    None if they never do within the levels measured."""
    for k in range(len(levels)):
        if errors[k] >= threshold:
            if k == 0:
                return float(levels[0])
            a, b = errors[k - 1], errors[k]
            return float(levels[k - 1] + (threshold - a) / (b - a) * (levels[k] - levels[k - 1]))
    return None


def _curve_table(wide: pd.DataFrame, err: str, levels: dict[str, float]) -> pd.DataFrame:
    """Per configuration and level: the mean error over frames, its mean, min and max over seeds."""
    keys = ["motion", "rig", "voxel_mm", "objective"]
    part = wide[wide["condition"].isin(list(levels) + ["ideal"])].copy()
    part["level"] = part["condition"].map(lambda c: 0.0 if c == "ideal" else levels[c])
    per_set = part.groupby(keys + ["level", "condition"], sort=False)[err].mean().reset_index()
    return per_set.groupby(keys + ["level"], sort=False)[err].agg(["mean", "min", "max", "count"]).reset_index()


def _fmt(level: float | None, top: float, unit: str) -> str:
    return f"beyond {top:g} {unit}" if level is None else f"{level:.3g} {unit}"


def conditions_section(out, plt, wide: pd.DataFrame, sets: dict[str, Condition], err: str) -> list[str]:
    """Markdown lines (and figures in ``out``) of the conditions section; none when the sweep has no conditions."""
    if (wide["condition"] == "ideal").all():
        return []
    lines = ["## Conditions", "",
             "Each condition set below is applied between rendering and carving (`torchcap.conditions`): masks as "
             "segmented, the calibration as estimated, cameras as synchronised. Errors are means over each "
             "sequence's frames; where a level was run with several seeds, the curve is their mean and the band "
             "their range.", ""]
    found = curves(sets)
    has_ideal = (wide["condition"] == "ideal").any()
    budget_rows = []
    for base, (key, levels) in found.items():
        table = _curve_table(wide, err, levels)
        name = f"condition-{base}.png"
        fig, ax = plt.subplots(figsize=(6.4, 3.8))
        for (m, r, v, o), g in table.groupby(["motion", "rig", "voxel_mm", "objective"], sort=False):
            g = g.sort_values("level")
            label = f"{m}, {r}, {v:g} mm, {o}"
            ax.plot(g["level"], g["mean"], marker="o", lw=1.3, label=label)
            if (g["count"] > 1).any():
                ax.fill_between(g["level"], g["min"], g["max"], alpha=0.2)
            if has_ideal:
                ideal = float(g.loc[g["level"] == 0.0, "mean"].iloc[0]) if (g["level"] == 0.0).any() else None
                if ideal is not None:
                    lv, e = g["level"].to_numpy(float), g["mean"].to_numpy(float)
                    cells = [_fmt(crossing(lv, e, ideal + b), lv.max(), _UNITS[key]) for b in BUDGETS_MM]
                    budget_rows.append([base, f"`{key}`", label, f"{ideal:.2f}", f"{e[-1]:.2f} at {lv[-1]:g}"]
                                       + cells)
        ax.set_xlabel(f"{key} ({_UNITS[key]})")
        ax.set_ylabel(f"{err.removesuffix('_mm').replace('_', ' ')} (mm)")
        ax.set_title(f"{base}: error against {key}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        fig.subplots_adjust(left=0.12, right=0.98, bottom=0.14, top=0.9)
        from torchcap.report import _save

        _save(plt, fig, out / name, dpi=80)
        lines += [f"![{base}]({name})", ""]
    if budget_rows:
        header = ["condition", "magnitude", "configuration", "ideal (mm)", "worst measured (mm)",
                  f"+{BUDGETS_MM[0]:g} mm at", f"+{BUDGETS_MM[1]:g} mm at"]
        lines += ["The budget: the level at which each condition alone adds 2 mm and 5 mm to the ideal mean error "
                  "(linear between the levels measured; \"beyond\" when the largest level measured costs less).",
                  "", "| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
        lines += ["| " + " | ".join(r) + " |" for r in budget_rows] + [""]
    others = [n for n in dict.fromkeys(wide["condition"]) if n != "ideal" and "(" not in n]
    if others:
        keys = ["motion", "rig", "voxel_mm", "objective"]
        header = ["condition", "magnitudes", "configuration", "mean (mm)", "max (mm)", "ideal mean (mm)",
                  "recoveries"]
        rows = []
        for n in others:
            magnitudes = ", ".join(f"{k} = {getattr(sets[n], k):g}" for k in _MAGNITUDES if getattr(sets[n], k))
            for cfg, g in wide[wide["condition"] == n].groupby(keys, sort=False):
                same = (wide[keys] == pd.Series(cfg, index=keys)).all(axis=1)
                ideal = wide[(wide["condition"] == "ideal") & same]
                rows.append([n, magnitudes, f"{cfg[0]}, {cfg[1]}, {cfg[2]:g} mm, {cfg[3]}", f"{g[err].mean():.2f}",
                             f"{g[err].max():.2f}", f"{ideal[err].mean():.2f}" if len(ideal) else "-",
                             str(int(g["recoveries"].sum()))])
        lines += ["Condition sets of several magnitudes at once:", "", "| " + " | ".join(header) + " |",
                  "|" + " --- |" * len(header)] + ["| " + " | ".join(r) + " |" for r in rows] + [""]
    return lines
