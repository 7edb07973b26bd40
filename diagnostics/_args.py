"""Command-line pieces the diagnostics share (imported as a sibling: scripts run as ``python diagnostics/X.py``)."""

from __future__ import annotations

import argparse

from torchcap.fitting import FitConfig


def frame_list(frames: list[int]) -> str:
    """``0, 6, ..., 36`` for a long list of frame numbers, all of them for a short one."""
    return ", ".join(map(str, frames)) if len(frames) <= 3 else f"{frames[0]}, {frames[1]}, ..., {frames[-1]}"


def positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def add_converged_fit(p: argparse.ArgumentParser) -> None:
    """The stopping rule of fits "converged hard" (far stricter than capture's defaults)."""
    p.add_argument("--max-iterations", type=int, default=400, help="the fits' iteration cap (default: 400)")
    p.add_argument("--rel-tol", type=float, default=1e-5, help="the fits' stopping tolerance (default: 1e-5)")
    p.add_argument("--patience", type=int, default=30, help="the fits' stopping patience (default: 30)")


def converged_fit(args: argparse.Namespace, objective: str = "paper") -> FitConfig:
    """The fit config of :func:`add_converged_fit`'s arguments for one objective."""
    return FitConfig(objective=objective, max_iterations=args.max_iterations, rel_tol=args.rel_tol,
                     patience=args.patience)
