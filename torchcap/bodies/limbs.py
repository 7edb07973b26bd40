"""The alternative limb configurations of a humanoid dummy, by parameter name (both dummies share the naming).

A hull often leaves a limb's folding open: a forearm close to the trunk fits it bent forwards or backwards, a
thigh in a squat merges with the trunk. The multi-hypothesis tracker (:mod:`torchcap.fitting.hypotheses`) fits
a limb from each of these configurations on the first frame and when the limb looks lost, the rest of the
posture kept. Angles in radians; ``a`` is abduction, positive away from the body on either side.
"""

from __future__ import annotations

import torch

from torchcap.bodies.base import Limb

# (swing y, abduction, elbow flexion): bent with the upper arm back, forward or down; straight back or forward;
# abducted; raised forward
ARM = ((0.5, 0.1, -1.3), (-0.5, 0.1, -1.3), (0.0, 0.1, -1.4), (0.4, 0.1, 0.0), (-0.5, 0.1, 0.0), (0.0, 1.2, -0.3),
       (-1.5, 0.3, -0.2))
# (hip flexion y, abduction, knee flexion): forward, back, knee bent back, deep flexion (a squat)
LEG = ((-0.5, 0.05, 0.3), (0.4, 0.05, 0.2), (-0.3, 0.05, 1.3), (-1.5, 0.1, 1.4))


def humanoid_limbs(parameter_names: list[str], segment_names: tuple[str, ...]) -> tuple[Limb, ...]:
    """Both arms and both legs of a body whose parameters are named ``{side}_upper_arm_y`` and so on (twists
    such as ``_z`` are set to 0 in every configuration); the abduction's sign follows the side."""
    index = {n: i for i, n in enumerate(parameter_names)}
    limbs = []
    for side in ("right", "left"):
        sign = -1.0 if side == "right" else 1.0  # abduction is negative x on the right
        for kind, (upper, lower), names, table in (
                ("arm", ("upper arm", "forearm"), ("upper_arm_y", "upper_arm_x", "forearm_y"), ARM),
                ("leg", ("thigh", "shank"), ("thigh_y", "thigh_x", "shank_y"), LEG)):
            twists = [n for n in (f"{side}_{upper.replace(' ', '_')}_z", f"{side}_{lower}_z") if n in index]
            params = [index[f"{side}_{n}"] for n in names] + [index[n] for n in twists]
            rows = [[y, sign * a, f] + [0.0] * len(twists) for y, a, f in table]
            limbs.append(Limb(f"{side} {kind}", (segment_names.index(f"{side} {upper}"),
                                                 segment_names.index(f"{side} {lower}")),
                              tuple(params), torch.tensor(rows, dtype=torch.float64)))
    return tuple(limbs)
