"""What a clip holds and what retargeting did, as lines for ``torchcap motion-info`` and reports."""

from __future__ import annotations

import math


def describe(clip, result, spec, body=None) -> list[str]:
    """Lines about ``clip`` (:class:`~torchcap.motions.source.SourceClip`, at its file's rate), its retargeting
    ``result`` (:class:`~torchcap.motions.retarget.Retargeted`) and ``spec``
    (:class:`~torchcap.motions.MotionSpec`); with ``body``, where the subject faces at the first frame (the one
    prior ``capture --heading`` takes)."""
    joints = [n for n in clip.skeleton.names if not n.endswith("_end")]
    used = set(result.mapped.values())
    lines = [f"{spec.file}: {clip.kind.upper()} clip, {clip.n_frames} frames at {clip.fps:g} fps "
             f"({clip.n_frames / clip.fps:.2f} s), {len(joints)} joints",
             f"  as {spec.label}: {result.poses.shape[0]} frames at {result.fps:g} fps"
             + (f" (frames {spec.frames})" if spec.frames else "") + f", place {result.place}"
             + (f"; first frame facing {math.degrees(float(body.heading(result.poses[:1])[0])):.1f} degrees "
                "(capture --heading)" if body is not None else "")]
    if result.exact:
        lines.append("  a torchcap BVH of this body: postures read from its channels (no retargeting)")
        return lines
    error = result.error_mm
    lines += [f"  joints mapped by the {result.scheme} names: "
              + ", ".join(f"{landmark} <- {joint}" for landmark, joint in result.mapped.items()),
              f"  landmarks without a joint: {', '.join(result.unmapped) or 'none'}",
              f"  source joints not used: {', '.join(j for j in joints if j not in used) or 'none'}",
              f"  scaled by {result.scale:.4g} (leg length); retargeting error: mean {float(error.mean()):.1f} mm, "
              f"max {float(error.max()):.1f} mm (source joints scaled against the dummy's)"]
    if result.clamped:
        lines.append(f"  beyond the joint limits, clamped: {result.clamped_frames} of {result.poses.shape[0]} frames; "
                     + ", ".join(f"{name} in {n} frames (up to {deg:.1f} deg)"
                                 for name, (n, deg) in result.clamped.items()))
    else:
        lines.append("  every posture within the joint limits")
    return lines
