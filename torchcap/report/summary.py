"""A results table summarised: its error measure (:func:`error_column`) and, per configuration, the paper's
statistics of it (:func:`summary_table`, printed by ``torchcap sweep`` and ``torchcap demo``)."""

from __future__ import annotations

import pandas as pd

from torchcap import bodies
from torchcap.bodies import motion_length, motion_names
from torchcap.report.paper import published


def error_column(body: str) -> str:
    """The results column of the paper's error measure for the body named ``body``
    (:attr:`torchcap.bodies.base.Body.error_column`)."""
    return bodies.make(body).error_column


def edge_notes(table: pd.DataFrame) -> list[str]:
    """One line per (motion, rig, condition) whose silhouettes reach an image's edge in some frame (results'
    ``edge_cameras``; none for sweeps older than the column): the subject leaves those views there."""
    if "edge_cameras" not in table.columns:
        return []
    from torchcap.sweep.store import with_condition

    lines = []
    frames = with_condition(table).drop_duplicates(["motion", "rig", "condition", "frame"])
    for (motion, rig, condition), g in frames.groupby(["motion", "rig", "condition"], sort=False):
        touching = g[g["edge_cameras"] > 0]
        if len(touching):
            most = int(touching["edge_cameras"].max())
            lines.append(f"{motion}, {rig}{'' if condition == 'ideal' else f' ({condition})'}: silhouettes reach an "
                         f"image's edge in {len(touching)} of {len(g)} frames (up to {most} cameras at once): the "
                         "subject leaves those views there, and carving cuts away what they do not see "
                         "(torchcap rig-info)")
    return lines


def failure_notes(table: pd.DataFrame) -> list[str]:
    """One line per (motion, rig, voxel size, condition) with frames whose hull was empty (results' ``status``;
    none for sweeps older than the column)."""
    if "status" not in table.columns:
        return []
    from torchcap.sweep.store import with_condition

    lines = []
    frames = with_condition(table).drop_duplicates(["motion", "rig", "voxel_mm", "condition", "frame"])
    for (motion, rig, voxel, condition), g in frames.groupby(["motion", "rig", "voxel_mm", "condition"], sort=False):
        failed = g[g["status"] != "ok"]
        if len(failed):
            shown = ", ".join(str(f) for f in failed["frame"].tolist()[:8]) + (", ..." if len(failed) > 8 else "")
            lines.append(f"{motion}, {rig}, {voxel:g} mm{'' if condition == 'ideal' else f' ({condition})'}: "
                         f"{len(failed)} of {len(g)} frames failed ({failed['status'].iloc[0]}; frames {shown}): "
                         "nothing was carved, the tracker kept its last posture and took up again at the next "
                         "hull; those frames' errors count in the means")
    return lines


def whole_motion(body: str, motion: str, frames: int) -> bool:
    """Whether ``frames`` frames are the whole of a built-in motion (the paper's figures are over whole
    sequences of its own motions; a clip from a file has none)."""
    return motion in motion_names(body) and frames == motion_length(body, motion)


def summary_table(table: pd.DataFrame, body: str) -> pd.DataFrame:
    """Per (motion, subject, rig, voxel, condition, objective, shape) of a results table of the body named ``body``:
    the paper's statistics of its error measure (:func:`error_column`), the published mean where the paper has one
    (ideal conditions, the nominal subject and shape), volume ratio and times."""
    from torchcap.sweep.store import with_condition

    rows = []
    keys = ["motion", "subject", "rig", "voxel_mm", "condition", "objective", "shape"]
    column = error_column(body)
    for (m, who, r, v, c, o, shape), g in with_condition(table).groupby(keys, sort=False):
        e = g[column].to_numpy(dtype=float)
        whole = whole_motion(body, m, len(g))
        plain = c == "ideal" and who == "nominal" and shape == "nominal"
        paper = published(m, r, v, body) if whole and plain else None  # over whole sequences, ideal, the dummy
        rows.append({"motion": m, "subject": who, "rig": r, "voxel_mm": v, "condition": c, "objective": o,
                     "shape": shape, "frames": len(g),
                     "mean": e.mean(), "std": e.std(), "variance": e.var(), "min": e.min(), "max": e.max(),
                     "posture_mean": g["posture_error_mm"].mean(),
                     "paper_mean": paper["mean"] if paper else float("nan"),
                     "volume_ratio": g["volume_ratio"].mean(), "iterations": g["iterations"].mean(),
                     "fit_ms": g["fit_ms"].mean(), "carve_ms": g["carve_ms"].mean()})
    return pd.DataFrame(rows)
