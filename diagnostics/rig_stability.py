"""Diagnostic: is a rig's measured precision a property of the rig, or of the luck of one frame?

    python diagnostics/rig_stability.py [--rigs TRI TRI+top --perturbations 5 --shift-cm 1 --voxel-mm 35
                                         --objectives paper improved --tracking hypotheses paper --seed 0
                                         --optimiser adam|lm]

Each rig's cameras are moved by ``--shift-cm`` in a random direction (seeded, so the same on every run),
``--perturbations`` times; the walk is rendered, carved and tracked with every objective and tracker through
each moved rig. A tracker that loses a limb on one frame turns a centimetre of camera placement into tens of
millimetres of posture error; a stable one gives nearly the same mean for every placement. Prints a markdown
table, one row per rig, objective and tracker: the unmoved rig's mean posture error, each moved rig's, and
their spread (max minus min over the moved rigs).
"""

import argparse
import dataclasses
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _args import positive_int  # noqa: E402

from torchcap import RigBatch, SimpleDummy  # noqa: E402
from torchcap.bodies.simple.motions import motion  # noqa: E402
from torchcap.cameras.presets import preset  # noqa: E402
from torchcap.carving.carve import carve  # noqa: E402
from torchcap.carving.grid import VoxelGrid  # noqa: E402
from torchcap.fitting import FitConfig, capture, make_targets  # noqa: E402
from torchcap.io import select_frames  # noqa: E402
from torchcap.metrics import posture_error  # noqa: E402


def moved(rig, shift_m: float, gen: torch.Generator):
    """``rig`` with every camera centre moved by ``shift_m`` metres in a random direction, orientation kept."""
    direction = torch.randn(len(rig), 3, generator=gen, dtype=rig.t.dtype)
    step = shift_m * direction / direction.norm(dim=-1, keepdim=True)
    centres = -torch.einsum("cji,cj->ci", rig.R, rig.t) + step  # C = -R^T t
    return dataclasses.replace(rig, t=-torch.einsum("cij,cj->ci", rig.R, centres), rvec=rig.rvec)


def tracked_means(body, walk, rigs: list, voxel_mm: float, config: FitConfig) -> list[float]:
    """Mean posture error (mm) of the walk tracked through each rig of ``rigs`` (one batch, one row per rig)."""
    grid = VoxelGrid.from_bounds(voxel_size=voxel_mm / 1000)
    sils = [body.render(walk, rig) for rig in rigs]
    hulls = [carve(s, RigBatch.stack([rig] * len(walk)), [grid]) for s, rig in zip(sils, rigs)]
    batch = RigBatch.stack(rigs)

    def frames():
        for f in range(len(walk)):
            hs = [h[f] for h in hulls]
            if config.objective == "improved":
                yield make_targets(hs, torch.stack([s[f] for s in sils]), batch, list(range(len(rigs))))
            else:
                yield make_targets(hs)

    result = capture(body, frames(), float(walk[0, 3]), config)
    return [float(posture_error(body, walk, result.poses[:, r]).mean()) for r in range(len(rigs))]


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rigs", nargs="+", default=["TRI", "TRI+top"], help="fixed preset rigs (default: TRI TRI+top)")
    p.add_argument("--perturbations", type=positive_int, default=5, help="moved copies per rig (default: 5)")
    p.add_argument("--shift-cm", type=float, default=1.0, help="how far each camera moves (default: 1 cm)")
    p.add_argument("--voxel-mm", type=float, default=35, help="voxel size (default: 35, the arrangements')")
    p.add_argument("--objectives", nargs="+", default=["paper", "improved"], help="(default: paper improved)")
    p.add_argument("--tracking", nargs="+", default=["hypotheses", "paper"], help="(default: hypotheses paper)")
    p.add_argument("--seed", type=int, default=0, help="seed of the moves (default: 0)")
    p.add_argument("--optimiser", choices=["adam", "lm"], help="(default: each objective's own)")
    p.add_argument("--frames", help="frame range a:b[:step] tracked (b excluded; default: all)")
    return p


def main(argv: list[str] | None = None) -> dict[tuple[str, str, str], list[float]]:
    """Print the table; returns per (rig, objective, tracking) the unmoved rig's mean error, then the moved ones'."""
    args = parser().parse_args(argv)
    body = SimpleDummy()
    walk = motion("walk", body)
    walk = walk[select_frames(list(range(len(walk))), args.frames)]
    print(f"| rig | objective | optimiser | tracking | unmoved | {args.perturbations} rigs moved by "
          f"{args.shift_cm:g} cm | spread |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    out = {}
    for name in args.rigs:
        rig = preset(name)
        gen = torch.Generator().manual_seed(args.seed)
        rigs = [rig] + [moved(rig, args.shift_cm / 100, gen) for _ in range(args.perturbations)]
        for objective in args.objectives:
            for tracking in args.tracking:
                config = FitConfig(objective=objective, tracking=tracking, optimiser=args.optimiser)
                means = tracked_means(body, walk, rigs, args.voxel_mm, config)
                out[name, objective, tracking] = means
                spread = max(means[1:]) - min(means[1:])
                print(f"| {name} | {objective} | {args.optimiser or 'default'} | {tracking} | {means[0]:.2f} | "
                      + ", ".join(f"{m:.2f}" for m in means[1:]) + f" | {spread:.2f} |", flush=True)
    return out


if __name__ == "__main__":
    main()
