"""Benchmarks (``torchcap bench ...``): medians of repeated runs, ratios from the same run.

Nothing here asserts a time; the tables go to ``reports/bench.md`` and the README.
"""

from __future__ import annotations

import platform
import statistics
import time
from pathlib import Path

import torch

from torchcap.bodies.simple.model import SimpleDummy
from torchcap.bodies.simple.motions import motion
from torchcap.bodies.simple.silhouettes import render
from torchcap.cameras import RigBatch
from torchcap.cameras.presets import preset
from torchcap.carving.carve import carve, carve_reference
from torchcap.carving.grid import VoxelGrid


def _median_ms(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(1000 * (time.perf_counter() - start))
    return statistics.median(times)


def _cpu_model() -> str:
    """The processor's model name (Linux's ``/proc/cpuinfo``), else what :mod:`platform` knows."""
    try:
        with open("/proc/cpuinfo") as info:
            for line in info:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def _machine() -> str:
    """The host of a benchmark: results and times differ by processor and by its vector instructions (the
    kernels PyTorch picks, ``torch.backends.cpu.get_cpu_capability()``)."""
    return (f"{platform.machine()}, {_cpu_model()}, {torch.backends.cpu.get_cpu_capability()}, "
            f"{torch.get_num_threads()} torch threads, torch {torch.__version__}")


def bench_render(repeats: int = 7) -> str:
    """Render time for 5 cameras at 512 x 512 (P1+top, walk)."""
    body = SimpleDummy()
    poses = motion("walk", body)
    rig = preset("P1+top")
    render(body, poses[:1], rig)  # builds the per-camera ray tables once
    single = [_median_ms(lambda f=f: render(body, poses[f:f + 1], rig), repeats) for f in range(0, 42, 7)]
    batch = _median_ms(lambda: render(body, poses[:16], rig), max(3, repeats // 2)) / 16
    lines = ["| what | ms per posture (5 cameras, 512x512) |", "| --- | --- |",
             f"| one posture per call (median over 6 frames of the walk) | {statistics.median(single):.1f} |",
             f"| 16 postures per call | {batch:.1f} |"]
    return "\n".join(lines)


def bench_carve(repeats: int = 5, voxels_mm=(50, 35, 20, 10), batch: int = 16, reference: bool = True) -> str:
    """Carve time per (rig, frame) for 5 cameras at 512 x 512, fast alone and batched, against the dense reference."""
    body = SimpleDummy()
    poses = motion("walk", body)[:batch]
    rig = preset("P1+top")
    sil = render(body, poses, rig)
    rigs = RigBatch.stack([rig] * batch)
    one = RigBatch.stack([rig])
    rows = ["| voxel (mm) | grid | boundary voxels | fast, 1 per call (ms) | fast, 16 per call (ms per rig-frame) "
            "| dense reference (ms) | reference / fast batched |", "| --- | --- | --- | --- | --- | --- | --- |"]
    batched_ms = {}
    for mm in voxels_mm:
        grid = VoxelGrid.from_bounds(voxel_size=mm / 1000)
        carve(sil[:1], one, [grid])  # warm-up
        # B023: each timed lambda runs inside _median_ms, before the loop moves on to the next grid
        single = _median_ms(lambda: carve(sil[:1], one, [grid]), repeats)  # noqa: B023
        many = _median_ms(lambda: carve(sil, rigs, [grid]), max(3, repeats // 2)) / batch  # noqa: B023
        batched_ms[mm] = many
        n_boundary = carve(sil[:1], one, [grid])[0].boundary_voxels
        if reference:
            ref_repeats = 3 if mm >= 20 else 1
            ref = _median_ms(lambda: carve_reference(sil[0], rig, grid), ref_repeats)  # noqa: B023
            ref_txt, ratio_txt = f"{ref:.0f}", f"{ref / many:.0f}x"
        else:
            ref_txt = ratio_txt = "-"
        shape = "x".join(str(n) for n in grid.shape)
        rows.append(f"| {mm} | {shape} | {n_boundary} | {single:.1f} | {many:.1f} | {ref_txt} | {ratio_txt} |")
    if 10 in batched_ms and 20 in batched_ms:
        rows.append("")
        rows.append(f"time(10 mm) / time(20 mm), batched: {batched_ms[10] / batched_ms[20]:.2f}")
    return "\n".join(rows)


def bench_fit(repeats: int = 1, voxel_mm: int = 35,
              objectives=("paper", "improved", "paper:lm", "improved:adam")) -> str:
    """Fit time per (rig, frame), walk, 35 mm, a batch of 6 five-camera rigs tracked over the 42 frames; each of
    ``objectives`` is an objective with its default optimiser, or ``"objective:optimiser"``."""
    from torchcap.cameras.presets import preset_rigs
    from torchcap.fitting import FitConfig, capture, make_targets
    from torchcap.fitting import objective as objective_spec
    from torchcap.metrics import posture_error

    body = SimpleDummy()
    poses = motion("walk", body)
    names = ["P1+top", "P2+top", "P3+top", "ORT+top", "P1+top", "P2+top"]
    unique = sorted(set(names))
    rigs = {n: preset_rigs(n, poses) for n in unique}
    sils = {n: render(body, poses, rigs[n]) for n in unique}
    grid = VoxelGrid.from_bounds(voxel_size=voxel_mm / 1000)
    hulls = {n: carve(sils[n], RigBatch.stack(rigs[n]), [grid]) for n in unique}
    rows = ["| objective | optimiser | ms per (rig, frame), fit only (median over frames) | ms per (rig, frame), "
            "whole sequence | iterations per frame (mean) | P1+top mean error (mm) |",
            "| --- | --- | --- | --- | --- | --- |"]
    for spec in objectives:
        objective, _, optimiser = spec.partition(":")
        config = FitConfig(objective=objective, optimiser=optimiser or None)
        # B023: capture() below consumes frames() within this iteration
        def frames():
            for f in range(len(poses)):
                hs = [hulls[n][f] for n in names]
                if objective_spec(objective).needs_silhouettes:  # noqa: B023
                    masks = torch.stack([sils[n][f] for n in unique])
                    yield make_targets(hs, masks, RigBatch.stack([rigs[n][f] for n in unique]),
                                       [unique.index(n) for n in names])
                else:
                    yield make_targets(hs)

        start = time.perf_counter()
        result = capture(body, frames(), 0.0, config)
        total = 1000 * (time.perf_counter() - start) / len(poses) / len(names)
        median = statistics.median(result.fit_ms) / len(names)
        err = float(posture_error(body, poses, result.poses[:, 0]).mean())
        rows.append(f"| {objective} | {config.resolved(body.name).optimiser} | {median:.0f} | {total:.0f} "
                    f"| {result.iterations.double().mean():.0f} | {err:.2f} |")
    return "\n".join(rows)


def bench_mesh(repeats: int = 3, frames: int = 12, voxels_mm=(45, 35, 25), objectives=("paper", "improved")) -> str:
    """The mesh dummy: render time per posture (5 cameras, 512 x 512), and fit time per (row, frame) tracking
    the first ``frames`` frames of its walk with the three Table 4 voxel sizes as one batch of rows."""
    from torchcap.bodies.mesh.model import MeshDummy, vertex_error
    from torchcap.bodies.mesh.motions import motion as mesh_motion
    from torchcap.fitting import FitConfig, capture, make_targets
    from torchcap.fitting import objective as objective_spec

    body = MeshDummy()
    poses = mesh_motion("walk", body)
    rig = preset("P1+top")
    body.render(poses[:1], rig)
    single = [_median_ms(lambda f=f: body.render(poses[f:f + 1], rig), repeats) for f in range(0, 42, 7)]
    batch = _median_ms(lambda: body.render(poses[:16], rig), repeats) / 16
    lines = ["| what | ms per posture (5 cameras, 512x512) |", "| --- | --- |",
             f"| render, one posture per call (median over 6 frames) | {statistics.median(single):.0f} |",
             f"| render, 16 postures per call | {batch:.0f} |", ""]
    sils = body.render(poses[:frames], rig)
    grids = [VoxelGrid.from_bounds(voxel_size=mm / 1000) for mm in voxels_mm]
    rigs = RigBatch.stack([rig] * frames)
    hulls = carve(sils, rigs, grids)  # frame-major: frame f, grid g at f * G + g
    per_frame = [hulls[f * len(grids):(f + 1) * len(grids)] for f in range(frames)]
    one = RigBatch.stack([rig])
    lines += [f"| objective | fit ms per (row, frame), median over frames 1-{frames - 1} | iterations per frame (mean) "
              "| vertex error (mm), " + ", ".join(f"{mm} mm" for mm in voxels_mm) + " |", "| --- | --- | --- | --- |"]
    for objective in objectives:
        def targets(objective=objective):
            for f in range(frames):
                if objective_spec(objective).needs_silhouettes:
                    yield make_targets(per_frame[f], sils[f:f + 1], one, [0] * len(grids))
                else:
                    yield make_targets(per_frame[f])

        result = capture(body, targets(), float(poses[0, 3]), FitConfig(objective=objective))
        ms = statistics.median(result.fit_ms[1:]) / len(grids)
        errors = [float(vertex_error(body, poses[:frames], result.poses[:, g]).mean()) for g in range(len(grids))]
        lines.append(f"| {objective} | {ms:.0f} | {result.iterations[1:].double().mean():.0f} | "
                     + ", ".join(f"{e:.1f}" for e in errors) + " |")
    return "\n".join(lines)


def bench_kernels(repeats: int = 21, points: int = 20000) -> str:
    """The mesh dummy's per-step distance kernels against the obvious versions they replace, float32, one call
    each on ``points`` points near its surface (the size of a three-row fit at 25 mm), in the same run."""
    from torchcap.bodies.frames import to_local_padded, to_local_rows_reference
    from torchcap.bodies.mesh.distances import (
        closest_on_faces,
        face_sq_distance,
        field_sq_distance_all,
        nearest_field_segment,
        point_triangle,
        posed_face_sq_distance,
    )
    from torchcap.bodies.mesh.model import MeshDummy

    body = MeshDummy()
    gen = torch.Generator().manual_seed(0)
    rows = 3
    pose = body.clamp(body.standing_pose()[None].repeat(rows, 1)
                      + 0.4 * (torch.rand(rows, 32, generator=gen, dtype=torch.float64) - 0.5))
    patches = body.posed_patches(pose)  # (B, F, 3, 3)
    row = torch.arange(rows).repeat_interleave(points // rows)
    n = len(row)
    face = torch.randint(0, patches.shape[1], (n,), generator=gen)
    w = torch.rand(n, 3, generator=gen, dtype=torch.float64)
    world = ((w / w.sum(-1, keepdim=True))[..., None] * patches[row, face]).sum(1)
    world = (world + 0.02 * torch.randn(n, 3, generator=gen, dtype=torch.float64)).float()
    sk = body(pose.float())
    seg = body.fields.face_segments[face]
    flat = row * 15 + seg
    rot, origin = sk.rotations.reshape(-1, 3, 3), sk.joints.reshape(-1, 3)
    local = ((world - origin[flat])[:, None, :] @ rot[flat])[:, 0]
    table = body.patch_table.float()
    cols = table.index_select(1, face)
    tri = body.patch_triangles.float()[face]

    def posed_autograd():
        r, t = rot.clone().requires_grad_(True), origin.clone().requires_grad_(True)
        moved = ((world - t[flat])[:, None, :] @ r[flat])[:, 0]
        face_sq_distance(moved, table, face)[0].sum().backward()

    def posed_by_hand():
        r, t = rot.clone().requires_grad_(True), origin.clone().requires_grad_(True)
        posed_face_sq_distance(world, r, t, flat, cols)[0].sum().backward()

    def kinematics(forward):
        def run():
            p = pose.float().requires_grad_(True)
            out = forward(p)
            (out.joints.sum() + out.rotations.sum()).backward()
        return run

    homog = torch.cat([world, torch.ones(n, 1)], -1).reshape(rows, n // rows, 4)
    slots = torch.arange(n)
    every = to_local_rows_reference(world, row, sk)  # (P, 15, 3)
    pairs = [
        ("closest point, one triangle per point", lambda: point_triangle(local, tri[:, 0], tri[:, 1], tri[:, 2]),
         lambda: closest_on_faces(local.T.contiguous(), cols)),
        ("distance to a posed face, forward and backward", posed_autograd, posed_by_hand),
        ("local coordinates in all 15 segments", lambda: to_local_rows_reference(world, row, sk),
         lambda: to_local_padded(homog, slots, sk)),
        ("nearest segment by the lattices", lambda: field_sq_distance_all(body.fields, every).argmin(-1),
         lambda: nearest_field_segment(body.fields, every)),
        (f"forward kinematics of {rows} postures, forward and backward", kinematics(body.forward_autograd),
         kinematics(body.forward)),
    ]
    lines = [f"{n} points, float32. The obvious versions: the reference point-triangle kernel (`point_triangle`); "
             "autograd through the points moved into their frames; one gathered matrix per point "
             "(`to_local_rows_reference`); "
             "`field_sq_distance_all` then `argmin`; autograd through the forward kinematics (ours runs the same "
             "operations, bit for bit, without building the graph).", "",
             "| kernel | obvious version (ms) | ours (ms) | ratio |", "| --- | --- | --- | --- |"]
    return "\n".join(lines + _pair_rows(pairs, repeats) + ["", _simple_kernels(repeats, points)])


def _pair_rows(pairs, repeats: int) -> list[str]:
    """Table rows ``| kernel | obvious (ms) | ours (ms) | ratio |`` of ``(name, slow, fast)`` pairs, each timed
    after one warm-up call of both."""
    rows = []
    for name, slow, fast in pairs:
        slow(), fast()
        a, b = _median_ms(slow, repeats), _median_ms(fast, repeats)
        rows.append(f"| {name} | {a:.2f} | {b:.2f} | {a / b:.1f} |")
    return rows


def _simple_kernels(repeats: int, points: int) -> str:
    """The simple dummy's per-step kernels against the obvious versions, float32, on ``points`` points around
    the segments of six postures (a six-rig batch at 35 mm holds about 12000)."""
    from torchcap.bodies.frames import to_local_padded
    from torchcap.bodies.simple.distances import (
        assigned_sdf_rows,
        assigned_sdf_rows_reference,
        nearest_surface_local,
        surface_distance,
    )
    from torchcap.fitting import deterministic
    from torchcap.testing import random_poses

    body = SimpleDummy()
    gen = torch.Generator().manual_seed(1)
    rows, per_row = 6, points // 6
    pose = random_poses(gen, rows, body).float()
    sk = body(pose)
    near = torch.randint(0, 14, (rows, per_row), generator=gen)
    mids = (0.5 * (sk.starts + sk.ends)).gather(1, near[..., None].expand(-1, -1, 3))
    world = mids + 0.08 * torch.randn(rows, per_row, 3, generator=gen)  # (B, N, 3)
    flat_world, row = world.reshape(-1, 3), torch.arange(rows).repeat_interleave(per_row)
    homog, slots = torch.cat([world, torch.ones(rows, per_row, 1)], -1), torch.arange(rows * per_row)
    seg = nearest_surface_local(body, to_local_padded(homog, slots, sk))

    def assigned(distance):
        def run():
            p = pose.clone().requires_grad_(True)
            s = distance(body, flat_world, row, body(p), seg)
            (s * s).sum().backward()
        return run

    pairs = [
        ("distance to the assigned segment, with the kinematics, forward and backward",
         assigned(assigned_sdf_rows_reference), assigned(assigned_sdf_rows)),
        ("nearest segment surface", lambda: surface_distance(body, sk, world).argmin(-1),
         lambda: nearest_surface_local(body, to_local_padded(homog, slots, sk))),
    ]
    lines = [f"The simple dummy: {rows * per_row} points around the segments of {rows} postures, float32, with "
             "PyTorch's deterministic kernels, as fits run (`torchcap.fitting.deterministic`). The obvious versions: "
             "autograd through the points moved into their segments' frames and the distance "
             "(`assigned_sdf_rows_reference`); every segment's exact distance (`surface_distance`) then `argmin`.", "",
             "| kernel | obvious version (ms) | ours (ms) | ratio |", "| --- | --- | --- | --- |"]
    with deterministic():
        lines += _pair_rows(pairs, repeats)
    return "\n".join(lines)


def _command_seconds(args: list[str]) -> float:
    """Wall time of ``python -m torchcap.cli ARGS`` in a fresh process, as a user runs the command."""
    import subprocess
    import sys

    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "torchcap.cli", *args], check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def bench_commands(repeats: int = 3, frames: int = 42, objectives=("paper", "improved")) -> str:
    """The commands as a user runs them on a rendered folder (walk, P1+top, 640 x 480 PNG masks): time per frame
    from the medians of 1 and ``frames`` frames (start-up excluded), the two alternated in the same run, and
    the start-up left over."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        layout = Path(tmp)
        _command_seconds(["render", "--motion", "walk", "--rig", "P1+top", "--size", "640", "480",
                          "--frames", f"0:{frames}", "--out", str(layout)])
        files = ["--calib", str(layout / "calibration.toml"), "--masks", str(layout / "masks")]
        commands = {"carve, 20 mm": ["carve", *files, "--voxel", "20"]}
        for objective in objectives:
            commands[f"capture, 35 mm, {objective} objective"] = [
                "capture", *files, "--voxel", "35", "--heading", "0", "--objective", objective, "--quiet",
                "--out", str(layout / f"{objective}.csv")]
        help_s = []
        times: dict[tuple[str, int], list[float]] = {(c, n): [] for c in commands for n in (1, frames)}
        for _ in range(repeats):
            help_s.append(_command_seconds(["--help"]))
            for (name, n), runs in times.items():
                runs.append(_command_seconds(commands[name] + ["--frames", f"0:{n}"]))
    lines = [f"`torchcap --help`: {1000 * statistics.median(help_s):.0f} ms.", "",
             f"| command | ms per frame ({frames} frames less 1) | start-up and first frame (s) |",
             "| --- | --- | --- |"]
    for name in commands:
        one, many = statistics.median(times[(name, 1)]), statistics.median(times[(name, frames)])
        per_frame = (many - one) / (frames - 1)
        lines.append(f"| {name} | {1000 * per_frame:.1f} | {one:.2f} |")
    return "\n".join(lines)


def bench_motions(repeats: int = 5, frames: int = 2000) -> str:
    """Importing a clip: read and retarget a ``frames``-frame BVH (Mixamo names, 120 fps, 21 joints) to each body at
    its own rate, the read alone, and our own BVH of the same length read back exactly."""
    import tempfile

    from torchcap import bodies, motions
    from torchcap.motions.bvh import read_bvh, write_bvh
    from torchcap.testing import synthetic_bvh

    with tempfile.TemporaryDirectory() as tmp:
        clip = Path(tmp) / "clip.bvh"
        clip.write_text(synthetic_bvh(frames))
        own = Path(tmp) / "own.bvh"
        simple = bodies.make("simple")
        write_bvh(simple, simple.motion("walk").repeat(frames // 42 + 1, 1)[:frames], 120.0, own)
        rows = [("read only", _median_ms(lambda: read_bvh(clip), repeats))]
        for name in bodies.names():
            body = bodies.make(name)

            def load(path, body=body):
                motions.retargeted(body, motions.parse({"file": str(path), "fps": 120}))

            rows.append((f"read and retarget to the {name} dummy", _median_ms(lambda: load(clip), repeats)))
        rows.append(("our own BVH read back (simple)", _median_ms(lambda: load(own, simple), repeats)))
    lines = [f"| {frames}-frame BVH | ms (median of {repeats}) |", "| --- | --- |"]
    return "\n".join(lines + [f"| {what} | {ms:.0f} |" for what, ms in rows])


def bench_masks(repeats: int = 3, frames: int = 24) -> str:
    """``torchcap masks`` on the virtual studio's pictures (walk, P1+top, 512 x 512 PNG, ``frames`` frames of 5
    cameras): images per second in the process (reading, segmenting, writing), and of the command from the medians
    of 1 and ``frames`` frames (start-up excluded), the two alternated in the same run, with the start-up left
    over."""
    import tempfile

    from torchcap.imaging.masks import run_masks
    from torchcap.imaging.segment import Segmentation

    with tempfile.TemporaryDirectory() as tmp:
        shoot = Path(tmp) / "shoot"
        _command_seconds(["render", "--motion", "walk", "--rig", "P1+top", "--images", "--frames", f"0:{frames}",
                          "--quiet", "--out", str(shoot)])
        count = 5 * frames
        rows = []
        for label, shadows in (("colour distance", False), ("--shadows (brightness and chromaticity)", True)):
            inside = _median_ms(lambda s=shadows: run_masks(shoot / "images", str(shoot / "background"),
                                                            Path(tmp) / "cut", Segmentation(shadows=s),
                                                            progress=False), repeats)
            command = ["masks", "--images", str(shoot / "images"), "--background", str(shoot / "background"),
                       "--quiet", "--out", str(Path(tmp) / "cut")] + (["--shadows"] if shadows else [])
            one, many = [], []
            for _ in range(repeats):
                one.append(_command_seconds(command + ["--frames", "0:1"]))
                many.append(_command_seconds(command))
            per_image = (statistics.median(many) - statistics.median(one)) / (count - 5)
            rows.append(f"| {label} | {1000 * count / inside:.0f} | {1 / per_image:.0f} | "
                        f"{statistics.median(one):.2f} |")
    lines = [f"| masks of {count} pictures (512x512) | images per second, in the process | images per second, the "
             "command | the command's start-up and first 5 images (s) |", "| --- | --- | --- | --- |"]
    return "\n".join(lines + rows)


def bench_shape(repeats: int = 2, frames: int = 42, seed: int = 3) -> str:
    """What estimating the shape adds to a capture: random subject ``seed`` walking (its first ``frames`` frames: all),
    P1+top, 35 mm, improved objective, one row; the capture with the subject's true shape and the capture
    estimating it from the nominal dummy (:func:`torchcap.fitting.shape.capture_estimating_shape`), alternated in
    the same run; medians, and the estimate's parts (first guess, tracking with it, joint fit, refit)."""
    from torchcap.bodies.shape import random_shape
    from torchcap.bodies.simple.model import SHAPE
    from torchcap.fitting import FitConfig, capture, make_targets
    from torchcap.fitting.shape import capture_estimating_shape

    subject = SimpleDummy(random_shape(SHAPE, seed))
    poses = subject.motion("walk")[:frames]
    rig = preset("P1+top")
    masks = subject.render(poses, rig)
    grid = VoxelGrid.from_bounds(voxel_size=0.035)
    hulls = carve(masks, RigBatch.stack([rig] * frames), [grid])
    targets = [make_targets([h], masks[f:f + 1], rig.batch(), [0]) for f, h in enumerate(hulls)]
    config = FitConfig(objective="improved")

    def frames_again():
        return ((torch.zeros(1, dtype=torch.long), t) for t in targets)

    known, estimated, parts = [], [], []
    for _ in range(repeats):
        start = time.perf_counter()
        capture(subject, iter(targets), 0.0, config)
        known.append(1000 * (time.perf_counter() - start) / frames)
        start = time.perf_counter()
        out = capture_estimating_shape(SimpleDummy(), frames_again, 0.0, config)
        estimated.append(1000 * (time.perf_counter() - start) / frames)
        parts.append(out.timings)
    part = {k: statistics.median(p[k] for p in parts) / frames for k in parts[0]}
    a, b = statistics.median(known), statistics.median(estimated)
    return "\n".join([
        f"| capture of one row (walk, first {frames} frames, P1+top, 35 mm, improved) | ms per frame |",
        "| --- | --- |", f"| the subject's true shape | {a:.0f} |", f"| estimating the shape | {b:.0f} |",
        f"| of which: first guess / tracking with it / joint fit / tracking with the estimate | {part['guess']:.0f} / "
        f"{part['guess_tracking']:.0f} / {part['joint']:.0f} / {part['tracking']:.0f} |",
        f"| estimate against true shape | {b / a - 1:+.0%} |"])


def write_report(sections: dict[str, str], path: Path) -> None:
    """Write (or update) ``reports/bench.md`` with one section per benchmark: ``sections`` maps a title
    (``"fit (x86_64, ...)"``) to its text, and replaces the section of the same benchmark (the title's first
    word), whatever host wrote it; the others stay, in their order."""
    def bench_name(title: str) -> str:
        return title.split(" ", 1)[0]

    existing: dict[str, tuple[str, str]] = {}  # benchmark name: (title, text), in the file's order
    if path.is_file():
        current: list[str] = []
        title: str | None = None
        for line in path.read_text().splitlines() + ["## "]:
            if line.startswith("## "):
                if title:
                    existing[bench_name(title)] = (title, "\n".join(current).strip())
                title, current = line[3:].strip(), []
            elif title:
                current.append(line)
    for title, body in sections.items():
        existing[bench_name(title)] = (title, body)  # a benchmark already there keeps its place
    text = ["# Benchmarks", "",
            "Generated by `torchcap bench all --out reports/bench.md`. Medians of repeated runs on a shared, "
            "noisy machine; ratios are measured in the same run.", ""]
    for title, body in existing.values():
        text += [f"## {title}", "", body, ""]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(text))


BENCHES = {"render": bench_render, "carve": bench_carve, "fit": bench_fit, "mesh": bench_mesh,
           "kernels": bench_kernels, "commands": bench_commands, "motions": bench_motions, "masks": bench_masks,
           "shape": bench_shape}
