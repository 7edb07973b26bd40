"""A sweep's config: the TOML keys, their checks and :class:`SweepConfig`, the validated result.

Every key (all but ``motions``, ``rigs`` and ``voxel_mm`` optional)::

    title = "Table 1"                 # report title
    notes = "..."                     # markdown added to the report (discussion)
    body = "simple"                   # or "mesh" (torchcap.bodies); mesh rows add vertex_error_mm
    motions = ["walk", "clips/dance.bvh", { file = "cmu/07_01.amc", fps = 25, frames = "0:60" }]
                                      # built-in motions, or clips (paths relative to the config; torchcap.motions)
    rigs = ["P1", "P1+top"]           # presets joined by '+', or calibration paths: TOML files, EasyMocap
                                      # folders ("studio/", or its "studio/intri.yml"; torchcap.cameras.formats)
    voxel_mm = [50, 35, 20]
    bounds = [-2, -2, 0, 2, 2, 2.2]   # carving bounds, metres (default: the 4 m x 4 m active area)
    image_size = [512, 512]           # width, height of the presets' cameras
    frames = "0:42"                   # a frame range of every motion (default: all frames)
    components = "connected"          # fit each hull's largest component, as the paper's tracker (or "all")
    place = "origin"                  # or "rig": every motion's path under the point each rig's optical axes pass
                                      # nearest (per motion: { name = "walk", place = "rig" }; torchcap rig-info)

    conditions = ["ideal", "noisy"]   # real-world condition sets, one more axis ("ideal" built in, the default)

    [condition.noisy]                 # a set's magnitudes (torchcap.conditions.Condition), each 0 by default
    mask_jitter_px = 1.0

    [fit]                             # FitConfig fields; objective may be a list
    objective = ["paper", "improved"]

    [run]
    rows_per_task = 0                 # (rig, voxel) rows per batch; 0: all rows of a motion
    export = ["bvh"]                  # also write every row's fitted motion (exports/; bvh, c3d, trc, csv, glb)

An unknown key, a missing one or a bad value is a :class:`~torchcap.errors.TorchcapError` that names the key.
Relative rig paths are resolved against the config file's folder.
"""

from __future__ import annotations

import os
import tomllib
import warnings
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from torchcap.bodies import motion_length, motion_names, segment_names
from torchcap.bodies import names as body_names
from torchcap.conditions.spec import IDEAL, Condition, parse_conditions
from torchcap.errors import TorchcapError
from torchcap.fitting import FitConfig, objective_names
from torchcap.motions import Motion, MotionSpec
from torchcap.motions import parse as parse_motion

#: What a fit sees of each hull: its largest component (the paper's tracker) or all of it.
COMPONENTS = ("connected", "all")
_FIT_FIELDS = {f.name: f for f in fields(FitConfig) if f.name not in ("dtype", "objective")}


@dataclass(frozen=True)
class SweepConfig:
    """A validated sweep; build it with :func:`load_config` or :func:`parse_config`."""

    motions: tuple[str, ...]
    """The motions' names: built-in ones, or the labels of :attr:`motion_files`."""
    rigs: tuple[str, ...]
    voxel_mm: tuple[float, ...]
    body: str = "simple"
    bounds: tuple[float, ...] | None = None
    image_size: tuple[int, int] = (512, 512)
    frames: str | None = None
    components: str = "connected"
    """``"connected"``: fit each hull's component of largest volume (the paper's tracker); ``"all"``: every
    component."""
    objectives: tuple[str, ...] = ("paper",)
    fit: dict = field(default_factory=dict)
    """FitConfig options other than the objective."""
    rows_per_task: int = 0
    export: tuple[str, ...] = ()
    """Formats every row's fitted motion is also written in (``exports/``, :mod:`torchcap.motions.export`)."""
    conditions: tuple[str, ...] = ("ideal",)
    """The condition sets swept over, in order."""
    condition_sets: tuple[tuple[str, Condition], ...] = ()
    """The ``[condition.NAME]`` definitions (``ideal`` is built in)."""
    motion_files: tuple[tuple[str, MotionSpec], ...] = ()
    """``(label, spec)`` of each motion read from a file."""
    at_rig: tuple[str, ...] = ()
    """The motions placed under each rig's optical axes (``place = "rig"``): their rows are one rig per task."""
    subjects: tuple[tuple[str, Any], ...] = (("nominal", "nominal"),)
    """``(label, spec)`` of each subject rendered (:mod:`torchcap.bodies.shape`), in order."""
    shapes: tuple[str, ...] = ("nominal",)
    """What each fit uses for the subject's dimensions (:data:`SHAPES`): one more axis, as the objectives are."""
    shape_options: tuple[tuple[str, Any], ...] = ()
    """``[fit] shape_frames``, ``shape_iterations``: the shape estimate's settings (:class:`ShapeConfig`)."""
    title: str = ""
    notes: str = ""
    base: str = "."
    """Folder that relative rig paths are resolved against (the config file's)."""

    @property
    def fits(self) -> tuple[str, ...]:
        """Every (objective, shape) fit as its name (:func:`fit_name`), objectives first."""
        return tuple(fit_name(o, s) for o in self.objectives for s in self.shapes)

    def subject(self, label: str):
        """The spec of the subject labelled ``label``."""
        return dict(self.subjects)[label]

    def subject_body(self, label: str, nominal):
        """The body of subject ``label`` (``nominal`` itself for the nominal subject)."""
        from torchcap.bodies.shape import subject_shape

        spec = self.subject(label)
        if spec == "nominal":
            return nominal
        return nominal.with_shape(subject_shape(nominal.shape_layout, spec, f"subject {label!r}"))

    def shape_config(self):
        from torchcap.fitting.shape import ShapeConfig

        names = {"shape_frames": "frames", "shape_iterations": "iterations", "shape_lr": "lr",
                 "shape_track_frames": "track_frames"}
        return ShapeConfig(**{names[k]: v for k, v in self.shape_options})

    def motion(self, name: str) -> Motion:
        """The motion called ``name`` in results: a built-in name, or a file's :class:`MotionSpec`."""
        return dict(self.motion_files).get(name, name)

    def truth(self, body, name: str, rig: str):
        """``(T, P)`` the true postures of motion ``name`` in rig ``rig``'s rows: where it was made, or with
        ``place = "rig"`` its path moved under the point the rig's optical axes pass nearest."""
        from torchcap.motions import at_rig, poses

        out = poses(body, self.motion(name))
        if name in self.at_rig:
            out = at_rig(out, self.rig_point(rig), body.chain.position_params)
        return out

    def bounds_for(self, name: str, rig: str) -> tuple[float, ...]:
        """The carving bounds of motion ``name`` in rig ``rig``: the config's, else the active area, moved with a
        motion placed under the rig."""
        if self.bounds is not None or name not in self.at_rig:
            return self.carve_bounds
        from torchcap.cameras.coverage import area_at

        return area_at(self.rig_point(rig))

    def rig_point(self, rig: str) -> tuple[float, float]:
        """``(x, y)`` of the point a fixed rig's optical axes pass nearest (:mod:`torchcap.cameras.coverage`)."""
        return _rig_point(rig, self.base, self.image_size)

    def condition(self, name: str) -> Condition:
        """The condition set named ``name``."""
        return IDEAL if name == "ideal" else dict(self.condition_sets)[name]

    def fit_config(self, objective: str) -> FitConfig:
        values = dict(self.fit)
        if "weights" in values:
            values["weights"] = tuple(values["weights"])
        return FitConfig(objective=objective, **values)

    @property
    def carve_bounds(self) -> tuple[float, ...]:
        from torchcap.cameras.presets import STUDIO_BOUNDS

        return STUDIO_BOUNDS if self.bounds is None else self.bounds

    def settings(self) -> dict:
        """Everything that changes a row's numbers except the lists swept over (compared on resume)."""
        settings = {"body": self.body, "bounds": list(self.carve_bounds), "image_size": list(self.image_size),
                    "frames": self.frames, "components": self.components,
                    "fit": {k: self.fit[k] for k in sorted(self.fit)}, "rows_per_task": self.rows_per_task}
        if self.condition_sets:  # a set's magnitudes change its rows (absent: the settings of older sweeps)
            settings["condition"] = {name: c.to_dict() for name, c in self.condition_sets}
        if self.motion_files:  # a clip's file and how it is brought in (absent: the settings of older sweeps)
            settings["motion_files"] = {name: spec.settings() for name, spec in self.motion_files}
        if self.at_rig:  # where each motion is (absent: every one where it was made)
            settings["placement"] = {m: "rig" if m in self.at_rig else "origin" for m in self.motions}
        if self.subjects != (("nominal", "nominal"),):  # who is rendered (absent: the nominal body)
            settings["subjects"] = {label: spec for label, spec in self.subjects}
        if self.shape_options:
            settings["shape"] = dict(self.shape_options)
        return settings

    def motion_settings(self, name: str) -> dict:
        """:meth:`settings` as they change the rows of motion ``name``: the shared ones and that clip's own (a
        clip added to the list leaves the other motions' rows, and their files' names, as they were)."""
        settings = self.settings()
        files = settings.pop("motion_files", {})
        settings.pop("placement", None)
        settings.pop("subjects", None)  # (each task's key names its subject)
        if name in files:
            settings["motion_file"] = files[name]
        if name in self.at_rig:
            settings["placement"] = "rig"
        return settings

    def to_toml(self) -> dict:
        files = dict(self.motion_files)
        motions = [motion_table(files[m]) if m in files else ({"name": m, "place": "rig"} if m in self.at_rig else m)
                   for m in self.motions]
        out = {"title": self.title, "body": self.body, "motions": motions, "rigs": list(self.rigs),
               "voxel_mm": list(self.voxel_mm), "image_size": list(self.image_size),
               "components": self.components, "fit": {"objective": list(self.objectives), **self.fit,
                                                      **({"shape": list(self.shapes)} if self.shapes != ("nominal",)
                                                         else {}), **dict(self.shape_options)},
               "run": {"rows_per_task": self.rows_per_task, **({"export": list(self.export)} if self.export else {})},
               "notes": self.notes, "base": self.base}
        if self.bounds is not None:  # unset, they are the active area, moved with a motion placed under a rig
            out["bounds"] = list(self.bounds)
        if self.frames is not None:
            out["frames"] = self.frames
        if self.subjects != (("nominal", "nominal"),):
            out["subjects"] = [spec for _, spec in self.subjects]
        if self.conditions != ("ideal",):
            out["conditions"] = list(self.conditions)
            out["condition"] = {name: c.to_dict() for name, c in self.condition_sets}
        return out


def _export_formats(run: dict, where: str) -> tuple[str, ...]:
    from torchcap.motions.export import WRITERS

    known = [suffix.lstrip(".") for suffix in WRITERS]
    formats = run.get("export", [])
    if isinstance(formats, str):
        formats = [formats]
    if not isinstance(formats, list) or not all(isinstance(f, str) and f.lower().lstrip(".") in known for f in formats):
        _fail(where, "run.export", f"must list formats among {', '.join(known)}, got {formats!r}")
    return tuple(dict.fromkeys(f.lower().lstrip(".") for f in formats))


def fixed_rig(rig: str, base=".", image_size=(512, 512)):
    """The cameras of a calibration path (relative to ``base``) or of a fixed preset; a rig that follows the
    subject (ORT) has no fixed place and is refused."""
    from torchcap.cameras.presets import MOVING, preset, preset_parts
    from torchcap.io import first_rig

    if _is_path(rig):
        return first_rig(_rig_path(rig, Path(base)))
    if any(part in MOVING for part in preset_parts(rig)):
        raise TorchcapError(f"rig {rig} follows the subject: its cameras have no fixed place")
    return preset(rig, tuple(image_size))


def _rig_point(rig: str, base, image_size) -> tuple[float, float]:
    from torchcap.cameras.coverage import rig_point

    return rig_point(fixed_rig(rig, base, image_size), rig)


def _at_rig(raw: dict, motions: tuple[str, ...], rigs: tuple[str, ...], base, image_size, where: str):
    """The motions placed under each rig (``place``, for all, or a motion table's own) after checking that every
    rig has a point to place them at."""
    from torchcap.motions import place_of

    every = raw.get("place", "origin")
    if every not in ("origin", "rig"):
        _fail(where, "place", f"must be \"origin\" or \"rig\", got {every!r}")
    items = raw["motions"] if isinstance(raw["motions"], list) else [raw["motions"]]
    placed = tuple(m for m, item in zip(motions, items) if every == "rig" or place_of(item) == "rig")
    for rig in rigs if placed else ():
        try:
            _rig_point(rig, base, image_size)
        except TorchcapError as err:
            _fail(where, "place", str(err))
    return placed


def motion_table(spec: MotionSpec) -> dict:
    """A file motion as the table that parses back to it (absolute paths)."""
    table: dict[str, Any] = {"file": spec.file, "label": spec.label, "fps": spec.fps}
    if spec.place is not None:
        table["place"] = spec.place
    if spec.skeleton:
        table["skeleton"] = spec.skeleton
    if spec.frames is not None:
        table["frames"] = spec.frames
    if spec.joints:
        table["joints"] = dict(spec.joints)
    return table


def parse_motions(raw: dict, body: str, base, where: str, bounds, key: str = "motions", empty: bool = False,
                  missing_ok: bool = False) -> tuple[tuple[str, ...], dict[str, MotionSpec]]:
    """A list of motions (``raw[key]``): names (built-in ones and the files' labels) and ``{label: MotionSpec}``;
    every file is read and retargeted now, so that a bad one fails before any work (``missing_ok``: a missing
    file is let through, unread)."""
    value = raw[key]
    if isinstance(value, (str, dict)):
        value = [value]
    if not isinstance(value, list) or (not value and not empty):
        _fail(where, key, "must be a non-empty list")
    known = motion_names(body)
    names, files = [], {}
    for item in value:
        motion = parse_motion(item, base, f"{where}: key '{key}'", bounds, missing_ok)
        if isinstance(motion, MotionSpec):
            if motion.label in known:  # its rows would be taken for the built-in motion's (the paper's figures)
                _fail(where, key, f"a clip's label must not be a built-in motion's name, got {motion.label!r}")
            files[motion.label] = motion
            if motion.digest:
                motion_length(body, motion)
        elif motion not in known:
            _fail(where, key, f"must name built-in motions ({', '.join(known)}) or .bvh/.amc files, got {item!r}")
        label = motion.label if isinstance(motion, MotionSpec) else motion
        if label in names:
            _fail(where, key, f"lists {label!r} twice (give a file another label = \"...\")")
        names.append(label)
    return tuple(names), files


def read_toml(path: str | Path, kind: str) -> dict:
    """A config file's table; a missing, non-TOML or non-text file is refused, naming ``kind`` ("sweep config")."""
    path = Path(path)
    if not path.is_file():
        raise TorchcapError(f"{kind} {path} not found")
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise TorchcapError(f"{kind} {path} is not valid TOML: {err}") from None
    except UnicodeDecodeError:
        raise TorchcapError(f"{kind} {path} is not a text file") from None


def load_config(path: str | Path) -> SweepConfig:
    """Read and validate a sweep TOML file; every problem names the key."""
    raw = read_toml(path, "sweep config")
    return parse_config(raw, base=Path(path).resolve().parent, where=str(path))


def _fail(where: str, key: str, message: str):
    raise TorchcapError(f"{where}: key '{key}': {message}")


def _list(raw: dict, key: str, where: str, kind, check=None, message="", label: str | None = None) -> tuple:
    value = raw[key]
    key = label or key
    if isinstance(value, (str, int, float)) and not isinstance(value, bool):
        value = [value]
    if not isinstance(value, list) or not value:
        _fail(where, key, "must be a non-empty list")
    out = []
    for item in value:
        ok = isinstance(item, kind) and not isinstance(item, bool)
        if not ok or (check is not None and not check(item)):
            _fail(where, key, f"{message}, got {item!r}")
        out.append(item)
    if len(set(out)) != len(out):
        _fail(where, key, "lists a value twice")
    return tuple(out)


def parse_config(raw: dict, base: str | Path = ".", where: str = "sweep config",
                 missing_clips: bool = False) -> SweepConfig:
    """Validate a config given as a dict (the parsed TOML); ``missing_clips``: a clip that is not there is let
    through (a stored sweep's, for its report)."""
    known = {"title", "notes", "body", "motions", "rigs", "voxel_mm", "bounds", "image_size", "frames", "components",
             "conditions", "condition", "fit", "run", "place", "subjects"}
    for key in raw:
        if key not in known:
            raise TorchcapError(f"{where}: unknown key '{key}' (known: {', '.join(sorted(known))})")
    for key in ("motions", "rigs", "voxel_mm"):
        if key not in raw:
            raise TorchcapError(f"{where}: missing key '{key}'")
    body = raw.get("body", "simple")
    if body not in body_names():
        _fail(where, "body", f"must be one of {', '.join(body_names())}, got {body!r}")
    rigs = _list(raw, "rigs", where, str, None, "must be rig names or calibration paths")
    voxels = _list(raw, "voxel_mm", where, (int, float), lambda v: 1 <= v <= 500,
                   "must be voxel sizes in mm (1 to 500)")
    voxels = tuple(float(v) for v in voxels)
    bounds = raw.get("bounds")
    if bounds is not None:
        if (not isinstance(bounds, list) or len(bounds) != 6
                or not all(isinstance(b, (int, float)) and not isinstance(b, bool) for b in bounds)):
            _fail(where, "bounds", f"must be 6 numbers [x0, y0, z0, x1, y1, z1] in metres, got {bounds!r}")
        bounds = tuple(float(b) for b in bounds)
        if not all(bounds[i] < bounds[i + 3] for i in range(3)):
            _fail(where, "bounds", f"needs x0 < x1, y0 < y1 and z0 < z1, got {list(bounds)}")
    size = raw.get("image_size", [512, 512])
    if (not isinstance(size, list) or len(size) != 2
            or not all(isinstance(s, int) and not isinstance(s, bool) and 16 <= s <= 8192 for s in size)):
        _fail(where, "image_size", f"must be [width, height] in pixels (16 to 8192), got {size!r}")
    frames = raw.get("frames")
    if frames is not None:
        from torchcap.io import parse_frames

        if not isinstance(frames, str):
            _fail(where, "frames", f"must be a range string like \"0:10\", got {frames!r}")
        try:
            parse_frames(frames)
        except TorchcapError as err:
            _fail(where, "frames", str(err))
    for key in ("title", "notes"):
        if not isinstance(raw.get(key, ""), str):
            _fail(where, key, "must be a string")
    components = raw.get("components", "connected")
    if components not in COMPONENTS:
        _fail(where, "components", f"must be one of {', '.join(repr(c) for c in COMPONENTS)}, got {components!r}")
    from torchcap.cameras.presets import STUDIO_BOUNDS

    motions, files = parse_motions(raw, body, base, where, bounds or STUDIO_BOUNDS, missing_ok=missing_clips)
    for name in motions:
        if name in files and not files[name].digest:
            continue  # not there: its length is unknown
        length = motion_length(body, files.get(name, name))
        if not _frame_ids(frames, length):
            _fail(where, "frames", f"{frames!r} selects no frame of {name} ({length} frames)")

    for spec in rigs:
        _check_rig(spec, Path(base), bounds or STUDIO_BOUNDS, where)
    fit_table: Any = dict(raw.get("fit", {})) if isinstance(raw.get("fit", {}), dict) else raw.get("fit")
    shapes, shape_options = _parse_shape(fit_table, where, body)
    subjects = _parse_subjects(raw.get("subjects", ["nominal"]), body, where)
    objectives, fit = _parse_fit(fit_table, where, len(segment_names(body)))
    if fit.get("optimiser") == "lm":
        from torchcap.bodies import linearises

        if not linearises(body):
            _fail(where, "fit.optimiser", f"\"lm\" needs a body whose hull distances linearise; the {body} body "
                  "is fitted with \"adam\"")
    run = raw.get("run", {})
    if not isinstance(run, dict):
        _fail(where, "run", "must be a table")
    for key in run:
        if key not in ("rows_per_task", "export"):
            raise TorchcapError(f"{where}: unknown key 'run.{key}' (known: rows_per_task, export)")
    export = _export_formats(run, where)
    rows = run.get("rows_per_task", 0)
    if not isinstance(rows, int) or isinstance(rows, bool) or rows < 0:
        _fail(where, "run.rows_per_task", f"must be a whole number >= 0 (0: all rows of a motion), got {rows!r}")
    sets = parse_conditions(raw.get("conditions"), raw.get("condition"), where)
    _check_clothing(sets, subjects, body, where)
    config = SweepConfig(motions=motions, rigs=rigs, voxel_mm=voxels, body=body, bounds=bounds,
                         image_size=(size[0], size[1]), frames=frames, components=components, objectives=objectives,
                         fit=fit, rows_per_task=rows, conditions=tuple(sets),
                         condition_sets=tuple((n, c) for n, c in sets.items() if n != "ideal"),
                         motion_files=tuple(files.items()), export=export,
                         at_rig=_at_rig(raw, motions, rigs, base, size, where), subjects=subjects,
                         shapes=shapes, shape_options=shape_options, title=raw.get("title", ""),
                         notes=raw.get("notes", ""), base=str(base))
    _check_grids(config, where)
    return config


#: What a fit may use for the subject's dimensions: the body's own, the subject's (measured), or an estimate.
SHAPES = ("nominal", "true", "estimate")


def fit_name(objective: str, shape: str) -> str:
    """The name of one (objective, shape) fit in plans and file names: the objective alone for the nominal shape
    (as before shapes existed), else ``objective-shape``."""
    return objective if shape == "nominal" else f"{objective}-{shape}"


def split_fit(name: str) -> tuple[str, str]:
    """:func:`fit_name` undone: ``(objective, shape)``."""
    objective, _, shape = name.rpartition("-")
    return (objective, shape) if objective and shape in SHAPES else (name, "nominal")


def _parse_shape(fit: dict, where: str, body: str) -> tuple[tuple[str, ...], tuple]:
    """``[fit] shape`` (a name or a list) and the estimate's settings, taken out of ``fit``."""
    if not isinstance(fit, dict):
        return ("nominal",), ()
    shapes: tuple[str, ...] = ("nominal",)
    if "shape" in fit:
        shapes = _list(fit, "shape", where, str, lambda s: s in SHAPES, f"must be among {', '.join(SHAPES)}",
                       label="fit.shape")
        del fit["shape"]
    options = []
    for key, kind in (("shape_frames", int), ("shape_iterations", int), ("shape_lr", float),
                      ("shape_track_frames", int)):
        if key in fit:
            value = fit.pop(key)
            if isinstance(value, bool) or not isinstance(value, int | float) or (kind is int and not isinstance(
                    value, int)) or not value > 0:
                _fail(where, f"fit.{key}", f"must be a positive {'whole ' if kind is int else ''}number, got {value!r}")
            options.append((key, kind(value)))
    if any(s != "nominal" for s in shapes):
        from torchcap.bodies import make

        made = make(body)
        if made.shape_layout is None:
            _fail(where, "fit.shape", f"the {body} body has one size: only \"nominal\" applies")
        if "estimate" in shapes and not made.estimates_shape:
            _fail(where, "fit.shape", f"the {body} body cannot estimate its shape yet (docs/subjects.md)")
    return shapes, tuple(options)


def _parse_subjects(raw, body: str, where: str) -> tuple[tuple[str, Any], ...]:
    """``subjects``: ``"nominal"`` or tables (:mod:`torchcap.bodies.shape`), each checked; labels unique."""
    from torchcap.bodies import make
    from torchcap.bodies.shape import subject_label, subject_shape

    if not isinstance(raw, list) or not raw:
        _fail(where, "subjects", f"must be a list of subjects (\"nominal\" or tables), got {raw!r}")
    layout = make(body).shape_layout
    out: dict[str, Any] = {}
    for k, spec in enumerate(raw):
        if spec != "nominal":
            if layout is None:
                _fail(where, "subjects", f"the {body} body has one size: only \"nominal\" applies")
            assert layout is not None
            subject_shape(layout, spec, f"{where}: subjects[{k}]")
        label = subject_label(spec)
        if label in out:
            _fail(where, "subjects", f"two subjects are labelled {label!r} (give one a name = \"...\")")
        out[label] = spec
    return tuple(out.items())


def _check_clothing(sets: dict, subjects: tuple, body: str, where: str) -> None:
    """Every subject wearing each set's clothing is still a body (:mod:`torchcap.conditions.clothing`)."""
    from torchcap.bodies import make
    from torchcap.bodies.shape import subject_shape
    from torchcap.conditions.clothing import clothed_shape

    layout = make(body).shape_layout
    for name, condition in sets.items():
        if not condition.clothing_mm:
            continue
        if layout is None:
            _fail(where, f"condition.{name}.clothing_mm", f"the {body} body has one size: it cannot be clothed")
        assert layout is not None
        for label, spec in subjects:
            shape = layout.nominal_tensor() if spec == "nominal" else subject_shape(layout, spec)
            layout.check(clothed_shape(layout.names, shape, condition.clothing_mm),
                         f"{where}: condition {name}, subject {label!r} clothed")


def _parse_fit(fit: dict, where: str, n_segments: int = 14) -> tuple[tuple[str, ...], dict]:
    if not isinstance(fit, dict):
        _fail(where, "fit", "must be a table")
    options = {}
    objectives = ("paper",)
    for key, value in fit.items():
        if key == "objective":
            objectives = _list(fit, key, where, str, lambda o: o in objective_names(),
                               f"must be among {', '.join(objective_names())}", label="fit.objective")
            continue
        if key not in _FIT_FIELDS:
            raise TorchcapError(
                f"{where}: unknown key 'fit.{key}' (known: objective, {', '.join(sorted(_FIT_FIELDS))})")
        if key == "weights":
            if (not isinstance(value, list) or len(value) != n_segments
                    or not all(isinstance(w, (int, float)) and not isinstance(w, bool) for w in value)):
                _fail(where, "fit.weights", f"must be {n_segments} numbers, one per segment of the body, got {value!r}")
            value = [float(w) for w in value]
        elif key in ("tracking", "direction", "recovery", "optimiser"):
            if not isinstance(value, str):
                _fail(where, f"fit.{key}", f"must be a name in quotes, got {value!r}")
        elif key in ("max_iterations", "max_iterations_first", "patience", "samples_per_segment", "hypotheses",
                     "prune_frames", "window", "lm_iterations", "lm_patience"):
            if not isinstance(value, int) or isinstance(value, bool):
                _fail(where, f"fit.{key}", f"must be a whole number, got {value!r}")
        elif key == "predict":
            if not isinstance(value, bool):
                _fail(where, "fit.predict", f"must be true or false, got {value!r}")
        elif not isinstance(value, (int, float)) or isinstance(value, bool):
            _fail(where, f"fit.{key}", f"must be a number, got {value!r}")
        else:
            value = float(value)
        options[key] = value
    for objective in objectives:
        try:
            values: dict[str, Any] = {k: tuple(v) if k == "weights" else v for k, v in options.items()}
            FitConfig(objective=objective, **values).validate()
        except TorchcapError as err:
            raise TorchcapError(f"{where}: table 'fit': {err}") from None
    return objectives, options


def _is_path(spec: str) -> bool:
    """Whether a rig spec is a calibration path (a file of a known suffix, or with a folder) rather than a preset."""
    from torchcap.cameras.formats import RIG_SUFFIXES

    return spec.lower().endswith(RIG_SUFFIXES) or "/" in spec or os.sep in spec


def _rig_path(spec: str, base: Path) -> Path:
    path = Path(spec).expanduser()
    return path if path.is_absolute() else base / path


def _check_rig(spec: str, base: Path, bounds: tuple[float, ...], where: str) -> None:
    """A preset name that parses, or a calibration file that reads; warns about cameras blind to the bounds."""
    from torchcap.cameras.presets import preset_parts
    from torchcap.carving.carve import cameras_seeing
    from torchcap.io import first_rig

    if not _is_path(spec):
        try:
            preset_parts(spec)
        except TorchcapError as err:
            _fail(where, "rigs", str(err))
        return
    path = _rig_path(spec, base)
    if not path.exists():
        _fail(where, "rigs", f"calibration {spec!r} not found (looked for {path})")
    try:
        rig = first_rig(path)
    except TorchcapError as err:
        _fail(where, "rigs", f"{spec!r}: {err}")
    for name, ok in zip(rig.names, cameras_seeing(rig, bounds).tolist()):
        if not ok:
            warnings.warn(f"rig {spec}: camera {name} sees none of the carving bounds {list(bounds)}; "
                          "every voxel will be carved away", stacklevel=2)


def _check_grids(config: SweepConfig, where: str) -> None:
    from torchcap.carving.grid import VoxelGrid

    for v in config.voxel_mm:
        try:
            VoxelGrid.from_bounds(config.carve_bounds, v / 1000.0)
        except TorchcapError as err:
            _fail(where, "voxel_mm", f"{v:g} mm: {err}")


def _frame_ids(frames: str | None, length: int) -> list[int]:
    """The frames of a motion of ``length`` frames that a config's ``frames`` range selects (all if None)."""
    from torchcap.io import parse_frames

    ids = list(range(length))
    sel = parse_frames(frames)
    return ids if sel is None else ids[sel]
