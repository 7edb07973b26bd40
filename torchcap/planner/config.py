"""A studio plan's settings (:class:`PlanConfig`), read from TOML by :func:`load_plan`; every problem names its key
before any work starts."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from torchcap.bodies import motion_length
from torchcap.bodies import names as body_names
from torchcap.conditions.spec import IDEAL, Condition, parse_conditions
from torchcap.errors import TorchcapError
from torchcap.fitting import objective_names
from torchcap.motions import Motion, MotionSpec
from torchcap.sweep.config import _fail, read_toml

MOUNTS = ("walls", "ceiling")
AIMS = ("free", "centre")


@dataclass(frozen=True)
class PlanConfig:
    """A validated studio plan; build it with :func:`load_plan` or :func:`parse_plan`."""

    cameras: int
    """The camera budget: cameras per candidate rig."""
    room: tuple[float, ...]
    """``(x0, y0, z0, x1, y1, z1)`` metres: the box whose walls and ceiling cameras may be mounted on."""
    active: tuple[float, ...] = (-2.0, -2.0, 0.0, 2.0, 2.0, 2.2)
    """``(x0, y0, z0, x1, y1, z1)`` metres: what every camera keeps in view; also the carving bounds."""
    mount: tuple[str, ...] = MOUNTS
    """The room's surfaces cameras may be mounted on: ``"walls"``, ``"ceiling"``."""
    height: tuple[float, float] | None = None
    """Allowed camera heights on the walls (metres); None: the room's floor to ceiling."""
    image_size: tuple[int, int] = (512, 512)
    lens: str | tuple[float, float] = "fit"
    """``"fit"``: each focal length fitted so the active area fills the image (as the presets); ``(f_min, f_max)``:
    the focal length (pixels) searched in this range (zoomed out where needed to keep the area in view)."""
    aim: str = "free"
    """``"free"``: each camera's aim point searched inside the active area; ``"centre"``: its centre."""
    motions: tuple[str, ...] = ("walk",)
    """What the search optimises."""
    validate: tuple[str, ...] = ()
    """Held-out motions: reported, never used by the search."""
    motion_files: tuple[tuple[str, MotionSpec], ...] = ()
    """``(label, spec)`` of each motion (searched or held out) read from a file."""
    body: str = "simple"
    voxel_mm: float = 35.0
    objective: str = "improved"
    condition: str = "ideal"
    """The condition set every candidate is judged under (``[condition.NAME]`` as in sweeps)."""
    condition_set: Condition = IDEAL
    generations: int = 30
    population: int = 16
    seed: int = 0
    screen_frames: int = 3
    """Frames per search motion of the cheap score that ranks each generation (see :mod:`torchcap.planner.evaluate`)."""
    screen_iterations: int = 60
    """Adam steps of each screening fit."""
    finalists: int = 3
    """Best-screened rigs confirmed by the full evaluation (honest tracking over every frame)."""
    frames: str | None = None
    """A range of frames (``"0:20"``, as in sweeps) that every full evaluation tracks (finalists, validation,
    ``--check-screen``); None: every frame."""
    validate_objectives: tuple[str, ...] = ("paper", "improved")
    """The objectives of the validation table."""
    title: str = ""
    notes: str = ""
    base: str = "."
    raw: dict = field(default_factory=dict, compare=False)
    """The table as read (written back into the output folder)."""

    def motion(self, name: str) -> Motion:
        """The motion called ``name``: a built-in name, or a file's :class:`~torchcap.motions.MotionSpec`."""
        return dict(self.motion_files).get(name, name)

    @property
    def lens_range(self) -> tuple[float, float] | None:
        """``(f_min, f_max)`` pixels when the focal length is searched; None when it is fitted."""
        return None if isinstance(self.lens, str) else self.lens

    @property
    def wall_heights(self) -> tuple[float, float]:
        return self.height if self.height is not None else (self.room[2], self.room[5])

    def settings(self) -> dict:
        """Everything that changes a plan's numbers (compared on resume)."""
        return {"cameras": self.cameras, "room": list(self.room), "active": list(self.active),
                "mount": list(self.mount), "height": list(self.wall_heights), "image_size": list(self.image_size),
                "lens": self.lens if isinstance(self.lens, str) else list(self.lens), "aim": self.aim,
                "motions": list(self.motions), "body": self.body, "voxel_mm": self.voxel_mm,
                "objective": self.objective, "condition": self.condition_set.to_dict(), "population": self.population,
                "seed": self.seed, "screen_frames": self.screen_frames, "screen_iterations": self.screen_iterations,
                **({"motion_files": {n: s.settings() for n, s in self.motion_files}} if self.motion_files else {})}


KNOWN = {"title", "notes", "cameras", "room", "mount", "height", "active", "image_size", "lens", "aim", "motions",
         "validate", "body", "voxel_mm", "objective", "condition", "generations", "population", "seed",
         "screen_frames", "screen_iterations", "finalists", "validate_objectives", "frames"}


def load_plan(path: str | Path) -> PlanConfig:
    """Read and validate a plan TOML file."""
    raw = read_toml(path, "plan config")
    return parse_plan(raw, base=Path(path).resolve().parent, where=str(path))


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _whole(raw: dict, key: str, default: int, lo: int, where: str, hi: int | None = None) -> int:
    v = raw.get(key, default)
    if not isinstance(v, int) or isinstance(v, bool) or v < lo or (hi is not None and v > hi):
        _fail(where, key, f"must be a whole number {'from ' + str(lo) + ' to ' + str(hi) if hi else '>= ' + str(lo)}"
                          f", got {v!r}")
    return v


def _box(raw: dict, key: str, default, where: str) -> tuple[float, ...]:
    v = raw.get(key, default)
    if v is None:
        _fail(where, key, "is required: [x0, y0, z0, x1, y1, z1] in metres")
    if not isinstance(v, list | tuple) or len(v) != 6 or not all(_number(b) for b in v):
        _fail(where, key, f"must be 6 numbers [x0, y0, z0, x1, y1, z1] in metres, got {v!r}")
    box = tuple(float(b) for b in v)
    if not all(box[i] < box[i + 3] for i in range(3)):
        _fail(where, key, f"needs x0 < x1, y0 < y1 and z0 < z1, got {list(box)}")
    return box


def _motions(raw: dict, key: str, default: list, body: str, base, where: str, empty: bool, active):
    """``(names, {label: MotionSpec})`` of a list of motions: built-in names or clip files (as in sweeps)."""
    from torchcap.sweep.config import parse_motions

    return parse_motions({key: raw.get(key, default)}, body, base, where, active, key=key, empty=empty)


def _mount(raw: dict, where: str) -> tuple[str, ...]:
    v = raw.get("mount", list(MOUNTS))
    if not isinstance(v, list) or not v or not all(m in MOUNTS for m in v) or len(set(v)) != len(v):
        _fail(where, "mount", f"must be a non-empty list of surfaces from {list(MOUNTS)}, each once, got {v!r}")
    return tuple(m for m in MOUNTS if m in v)


def _height(raw: dict, room: tuple[float, ...], where: str) -> tuple[float, float] | None:
    v = raw.get("height")
    if v is None:
        return None
    if not isinstance(v, list) or len(v) != 2 or not all(_number(h) for h in v) or not v[0] < v[1]:
        _fail(where, "height", f"must be [lowest, highest] camera heights on the walls (metres), got {v!r}")
    if v[0] < room[2] or v[1] > room[5]:
        _fail(where, "height", f"{v} leaves the room's floor-to-ceiling range [{room[2]:g}, {room[5]:g}]")
    return float(v[0]), float(v[1])


def _lens(raw: dict, where: str) -> str | tuple[float, float]:
    v = raw.get("lens", "fit")
    if v == "fit":
        return v
    if not isinstance(v, list) or len(v) != 2 or not all(_number(f) for f in v) or not 0 < v[0] <= v[1]:
        _fail(where, "lens", f"must be \"fit\" or [f_min, f_max] focal lengths in pixels (0 < f_min <= f_max), "
                             f"got {v!r}")
    return float(v[0]), float(v[1])


def _image_size(raw: dict, where: str) -> tuple[int, int]:
    size = raw.get("image_size", [512, 512])
    if (not isinstance(size, list) or len(size) != 2
            or not all(isinstance(s, int) and not isinstance(s, bool) and 16 <= s <= 8192 for s in size)):
        _fail(where, "image_size", f"must be [width, height] in pixels (16 to 8192), got {size!r}")
    return size[0], size[1]


def parse_plan(raw: dict, base: str | Path = ".", where: str = "plan config") -> PlanConfig:
    """Validate a plan given as a dict (the parsed TOML)."""
    for key in raw:
        if key not in KNOWN:
            raise TorchcapError(f"{where}: unknown key '{key}' (known: {', '.join(sorted(KNOWN))})")
    if "cameras" not in raw:
        _fail(where, "cameras", "is required: the camera budget")
    cameras = _whole(raw, "cameras", 0, 1, where, 32)
    room = _box(raw, "room", None, where)
    active = _box(raw, "active", [-2.0, -2.0, 0.0, 2.0, 2.0, 2.2], where)
    if not all(room[i] <= active[i] and active[i + 3] <= room[i + 3] for i in range(3)):
        _fail(where, "room", f"{list(room)} does not contain the active area {list(active)}")
    body = raw.get("body", "simple")
    if body not in body_names():
        _fail(where, "body", f"must be one of {', '.join(body_names())}, got {body!r}")
    motions, files = _motions(raw, "motions", ["walk"], body, base, where, False, active)
    validate, held_out = _motions(raw, "validate", [], body, base, where, True, active)
    files = {**files, **held_out}
    voxel = raw.get("voxel_mm", 35)
    if not _number(voxel) or not 1 <= voxel <= 500:
        _fail(where, "voxel_mm", f"must be a voxel size in mm (1 to 500), got {voxel!r}")
    objective = raw.get("objective", "improved")
    if objective not in objective_names():
        _fail(where, "objective", f"must be one of {', '.join(objective_names())}, got {objective!r}")
    chosen = raw.get("validate_objectives", ["paper", "improved"])
    if not isinstance(chosen, list) or not chosen or not all(o in objective_names() for o in chosen):
        _fail(where, "validate_objectives", f"must be a non-empty list from {', '.join(objective_names())}, "
                                            f"got {chosen!r}")
    aim = raw.get("aim", "free")
    if aim not in AIMS:
        _fail(where, "aim", f"must be one of {', '.join(repr(a) for a in AIMS)}, got {aim!r}")
    for key in ("title", "notes"):
        if not isinstance(raw.get(key, ""), str):
            _fail(where, key, "must be a string")
    name, condition = _parse_condition(raw.get("condition"), where)
    config = PlanConfig(
        cameras=cameras, room=room, active=active, mount=_mount(raw, where), height=_height(raw, room, where),
        image_size=_image_size(raw, where), lens=_lens(raw, where), aim=aim, motions=motions, validate=validate,
        motion_files=tuple(files.items()),
        body=body, voxel_mm=float(voxel), objective=objective, condition=name, condition_set=condition,
        generations=_whole(raw, "generations", 30, 1, where), population=_whole(raw, "population", 16, 2, where),
        seed=_whole(raw, "seed", 0, 0, where), screen_frames=_screen_frames(raw, motions, body, files, where),
        screen_iterations=_whole(raw, "screen_iterations", 60, 1, where),
        finalists=_whole(raw, "finalists", 3, 1, where),
        frames=_frames(raw, motions, validate, body, files, where),
        validate_objectives=tuple(chosen),
        title=raw.get("title", ""), notes=raw.get("notes", ""), base=str(base), raw=dict(raw))
    _check_grid(config, where)
    return config


def _frames(raw: dict, motions: tuple[str, ...], validate: tuple[str, ...], body: str, files: dict,
            where: str) -> str | None:
    frames = raw.get("frames")
    if frames is None:
        return None
    from torchcap.io import parse_frames
    from torchcap.sweep.config import _frame_ids

    if not isinstance(frames, str):
        _fail(where, "frames", f"must be a range string like \"0:20\", got {frames!r}")
    try:
        parse_frames(frames)
    except TorchcapError as err:
        _fail(where, "frames", str(err))
    for m in motions + validate:
        if not _frame_ids(frames, motion_length(body, files.get(m, m))):
            _fail(where, "frames", f"{frames!r} selects no frame of {m}")
    return frames


def _screen_frames(raw: dict, motions: tuple[str, ...], body: str, files: dict, where: str) -> int:
    n = _whole(raw, "screen_frames", 3, 1, where)
    shortest = min(motion_length(body, files.get(m, m)) for m in motions)
    if n > shortest - 1:
        _fail(where, "screen_frames", f"{n} is more than the {shortest - 1} frames after the first of the shortest "
                                      "search motion")
    return n


def _parse_condition(value, where: str) -> tuple[str, Condition]:
    """The one condition set of a plan: none (ideal), ``condition = "ideal"``, or one ``[condition.NAME]`` table as in
    sweeps (TOML cannot hold both a name and a table under one key, so the table names itself)."""
    if value is None or value == "ideal":
        return "ideal", IDEAL
    if isinstance(value, str):
        raise TorchcapError(f"{where}: 'condition' names {value!r}; define it with a [condition.{value}] table "
                            "(its magnitudes as in sweeps) instead of naming it")
    if not isinstance(value, dict) or len(value) != 1 or not isinstance(next(iter(value.values())), dict):
        _fail(where, "condition", "must be one [condition.NAME] table (the set every candidate is judged under)")
    name = next(iter(value))
    sets = parse_conditions([name], value, where)
    if len(sets) != 1:
        _fail(where, f"condition.{name}", f"gives {len(sets)} sets (list values); a plan runs under one")
    return next(iter(sets.items()))


def _check_grid(config: PlanConfig, where: str) -> None:
    from torchcap.carving.grid import VoxelGrid

    try:
        VoxelGrid.from_bounds(config.active, config.voxel_mm / 1000.0)
    except TorchcapError as err:
        _fail(where, "voxel_mm", f"{config.voxel_mm:g} mm: {err}")
