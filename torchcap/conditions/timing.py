"""Unsynchronised cameras: each camera sees the motion a fixed fraction of a frame early or late."""

from __future__ import annotations

import torch


def offsets(cameras: int, max_frames: float, generator: torch.Generator) -> torch.Tensor:
    """``(C,)`` each camera's firing offset in frames, uniform in ``[-max_frames, max_frames]``."""
    return (2 * torch.rand(cameras, generator=generator, dtype=torch.float64) - 1) * max_frames


def interpolate(poses: torch.Tensor, times: torch.Tensor) -> torch.Tensor:
    """Postures ``(N, P)`` at fractional frame numbers ``times`` ``(N,)`` of a motion ``poses`` ``(T, P)``: linear
    between the neighbouring frames (the parameters are angles and positions that change little in a frame),
    held at the first and last frame beyond the motion."""
    t = times.to(poses.dtype).clamp(0, poses.shape[0] - 1)
    lo = t.floor().long().clamp(max=poses.shape[0] - 1)
    hi = (lo + 1).clamp(max=poses.shape[0] - 1)
    w = (t - lo.to(t.dtype))[:, None]
    return poses[lo] * (1 - w) + poses[hi] * w


def render_offset(body, motion: torch.Tensor, frames: list[int], rigs: list, shift: torch.Tensor) -> torch.Tensor:
    """``(T, C, H, W)`` silhouettes of frames ``frames`` of ``motion`` ``(N, P)`` (the whole motion: a camera firing
    late sees between two of its frames), camera ``c`` at ``frame + shift[c]``; ``rigs`` one per frame."""
    t = torch.tensor(frames, dtype=torch.float64)
    cameras = len(rigs[0])
    parts = []
    for c in range(cameras):
        single: dict[int, object] = {}  # one sub-rig per distinct rig: frames sharing a rig render together
        sub = [single.setdefault(id(r), r[c]) for r in rigs]
        parts.append(body.render(interpolate(motion, t + float(shift[c])), sub)[:, 0])
    h = max(p.shape[1] for p in parts)
    w = max(p.shape[2] for p in parts)
    out = torch.zeros(len(frames), cameras, h, w, dtype=torch.bool)
    for c, p in enumerate(parts):
        out[:, c, :p.shape[1], :p.shape[2]] = p
    return out
