"""A condition set: how far a studio's masks, calibration and timing fall short of the ideal.

A sweep config names its sets in ``[condition.NAME]`` tables and lists the ones to run in ``conditions``;
``"ideal"`` (every magnitude zero) is built in. :func:`parse_conditions` checks both and names the key at fault.
"""

from __future__ import annotations

import hashlib
import itertools
import math
from dataclasses import asdict, dataclass, fields

from torchcap.errors import TorchcapError


@dataclass(frozen=True)
class Condition:
    """The magnitudes of one condition set (all zero: ideal conditions).

    Attributes:
        mask_jitter_px: band (pixels) either side of each silhouette boundary whose pixels flip with probability 1/2.
        mask_erode_px: erosion of every mask by a disc of this radius (pixels); negative: dilation.
        holes: fraction of the silhouette area removed as random round blobs.
        shadow_m: length (m) of a floor shadow joined to the feet that segmentation keeps.
        drop: probability that a camera's mask is missing for a frame (the camera is then left out of it).
        calib_rot_deg: RMS angle (degrees) of each camera's rotation error.
        calib_pos_mm: RMS length (mm) of each camera's position error.
        calib_focal_pct: standard deviation (percent) of each camera's focal-length error.
        sync_frames: each camera fires this fraction of a frame early or late at most (uniform, fixed per camera).
        clothing_mm: the rendered subject is this much wider than the model on trunk and thighs (mm,
            :mod:`~torchcap.conditions.clothing`).
        clean_px: what the studio does about ragged outlines and specks: every mask, as segmented, goes
            through a majority filter of this radius (pixels, :func:`~torchcap.conditions.masks.majority`; 1.5 is
            the 3 x 3 median) before carving and fitting; 0: none.
        tolerance_px: how far (pixels) the studio expects its silhouettes and calibration to be off: the
            improved objective's containment term counts a dummy surface point only beyond this distance outside
            a silhouette (:func:`torchcap.fitting.targets.silhouette_distance_maps`); 0: the strict term.
        seed: the seed of every random draw.
    """

    mask_jitter_px: float = 0.0
    mask_erode_px: float = 0.0
    holes: float = 0.0
    shadow_m: float = 0.0
    drop: float = 0.0
    calib_rot_deg: float = 0.0
    calib_pos_mm: float = 0.0
    calib_focal_pct: float = 0.0
    sync_frames: float = 0.0
    clothing_mm: float = 0.0
    clean_px: float = 0.0
    tolerance_px: float = 0.0
    seed: int = 0

    @property
    def is_ideal(self) -> bool:
        return all(getattr(self, f.name) == 0 for f in fields(self) if f.name != "seed")

    @property
    def changes_masks(self) -> bool:
        return bool(self.mask_jitter_px or self.mask_erode_px or self.holes or self.shadow_m or self.drop
                    or self.clean_px)

    @property
    def changes_calibration(self) -> bool:
        return bool(self.calib_rot_deg or self.calib_pos_mm or self.calib_focal_pct)

    def to_dict(self) -> dict:
        return asdict(self)

    def seed_for(self, *parts: object) -> int:
        """A seed for one draw, fixed by this set's seed and what it is drawn for (motion, rig, purpose)."""
        text = repr((self.seed,) + tuple(str(p) for p in parts))
        return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "little") & (2**63 - 1)


IDEAL = Condition()

#: keys that must not be negative (``mask_erode_px`` may be: dilation)
_NON_NEGATIVE = ("mask_jitter_px", "holes", "shadow_m", "drop", "calib_rot_deg", "calib_pos_mm", "calib_focal_pct",
                 "sync_frames", "clothing_mm", "clean_px", "tolerance_px", "seed")
_UPPER = {"holes": (1.0, "below 1 (the fraction of the silhouette removed)"),
          "drop": (1.0, "below 1 (a probability; 1 would leave no camera)"),
          "sync_frames": (1.0, "at most 1 frame"), "calib_focal_pct": (50.0, "below 50 %"),
          "clothing_mm": (100.0, "below 100 mm (a coat, not a costume)")}


def condition_from_table(table: object, where: str) -> Condition:
    """One ``[condition.NAME]`` table as a :class:`Condition`; ``where`` names it in messages."""
    if not isinstance(table, dict):
        raise TorchcapError(f"{where} must be a table of magnitudes")
    known = [f.name for f in fields(Condition)]
    values: dict = {}
    for key, value in table.items():
        if key not in known:
            raise TorchcapError(f"{where}: unknown key '{key}' (known: {', '.join(known)})")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise TorchcapError(f"{where}.{key} must be a number, got {value!r}")
        if key in _NON_NEGATIVE and value < 0:
            raise TorchcapError(f"{where}.{key} must not be negative, got {value!r}")
        if key in _UPPER and value >= _UPPER[key][0] and not (key == "sync_frames" and value == 1):
            raise TorchcapError(f"{where}.{key} must be {_UPPER[key][1]}, got {value!r}")
        if key == "seed":
            if not isinstance(value, int):
                raise TorchcapError(f"{where}.seed must be a whole number, got {value!r}")
            values[key] = value
        else:
            values[key] = float(value)
    return Condition(**values)


def _number(value: float) -> str:
    return f"{value:g}"


def expand(name: str, table: object, where: str) -> dict[str, Condition]:
    """A ``[condition.NAME]`` table whose values may be lists: one set per combination of the listed values
    (levels of a curve, seeds of a spread), named ``NAME(key=value, ...)`` after the keys that vary; a table
    without lists is the one set ``NAME``."""
    if not isinstance(table, dict):
        raise TorchcapError(f"{where} must be a table of magnitudes")
    varying = [k for k, v in table.items() if isinstance(v, list)]
    for key in varying:
        if not table[key]:
            raise TorchcapError(f"{where}.{key} is an empty list")
    if not varying:
        return {name: condition_from_table(table, where)}
    out = {}
    for values in itertools.product(*(table[k] for k in varying)):
        one = {**table, **dict(zip(varying, values))}
        label = ", ".join(f"{k}={_number(v) if isinstance(v, (int, float)) else v}" for k, v in zip(varying, values))
        out[f"{name}({label})"] = condition_from_table(one, where)
    if len(out) != len(list(itertools.product(*(table[k] for k in varying)))):
        raise TorchcapError(f"{where} lists a value twice")
    return out


def parse_conditions(listed: object, defined: object, where: str = "sweep config") -> dict[str, Condition]:
    """The ``conditions`` list and the ``condition`` tables of a config: name -> set, in the listed order (a table
    with list values gives one set per combination, :func:`expand`, in its place).

    Raises:
        TorchcapError: a list that is not names, a name listed twice, listed but not defined, defined but not
            listed (a likely typo), a redefinition of ``ideal``, or a bad table.
    """
    if listed is None:
        listed = ["ideal"]
    defined = {} if defined is None else defined
    if not isinstance(listed, list) or not listed or not all(isinstance(n, str) and n for n in listed):
        raise TorchcapError(f"{where}: 'conditions' must be a non-empty list of condition names, got {listed!r}")
    if not isinstance(defined, dict):
        raise TorchcapError(f"{where}: 'condition' must hold [condition.NAME] tables")
    if len(set(listed)) != len(listed):
        raise TorchcapError(f"{where}: 'conditions' lists a name twice: {listed}")
    if "ideal" in defined:
        raise TorchcapError(f"{where}: [condition.ideal] is built in (no change) and cannot be redefined")
    for name in listed:
        if name != "ideal" and name not in defined:
            raise TorchcapError(f"{where}: 'conditions' lists {name!r}, but there is no [condition.{name}] table "
                                f"(defined: {', '.join(sorted(defined)) or 'none'})")
    for name in defined:
        if name not in listed:
            raise TorchcapError(f"{where}: [condition.{name}] is defined but not listed in 'conditions' "
                                f"({listed}); list it or remove it")
    out: dict[str, Condition] = {}
    for name in listed:
        sets = {"ideal": IDEAL} if name == "ideal" else expand(name, defined[name], f"{where}: condition.{name}")
        out.update(sets)
    return out
