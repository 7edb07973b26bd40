"""Real-world conditions between rendering and carving: segmentation, calibration and timing errors.

A :class:`Condition` holds the magnitudes (:mod:`~torchcap.conditions.spec`). :func:`render` makes the masks a
studio under it would record (cameras out of sync see the motion between frames, a floor shadow is kept by
segmentation), :func:`apply` what segmentation and calibration then do to them: ragged outlines, erosion, holes,
missing masks, and the rig the carver and the fit are given. Every draw is seeded by the condition's ``seed``
and a key (the motion and rig, say), so the same config gives the same numbers.

>>> from torchcap.conditions import Condition
>>> Condition(mask_jitter_px=1.0).is_ideal
False
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from torchcap.conditions.spec import IDEAL, Condition, condition_from_table, parse_conditions

__all__ = ["Condition", "IDEAL", "Degraded", "apply", "calibrated", "render", "parse_conditions",
           "condition_from_table", "generator", "load_condition"]


def generator(condition: Condition, *key: object) -> torch.Generator:
    """A generator seeded by ``condition.seed`` and ``key`` (what is drawn for: motion, rig, purpose)."""
    g = torch.Generator()
    g.manual_seed(condition.seed_for(*key))
    return g


@dataclass
class Degraded:
    """What the carver and the fit see under a condition.

    Attributes:
        masks: ``(T, C, H, W)`` booleans (a missing camera's are all False and flagged in ``missing``).
        rigs: ``T`` rigs as calibrated (the true ones when calibration is ideal).
        missing: ``(T, C)`` True where a camera's mask is missing for the frame: leave the camera out of it.
    """

    masks: torch.Tensor
    rigs: list
    missing: torch.Tensor


def render(body, motion: torch.Tensor, frames: list[int], rigs: list, condition: Condition = IDEAL,
           studio: str = "") -> torch.Tensor:
    """``(T, C, H, W)`` silhouettes a studio under ``condition`` records of frames ``frames`` of ``motion``
    ``(N, P)`` (the whole motion: an unsynchronised camera sees between frames), ``rigs`` one per frame (true).

    Sync: camera ``c`` sees the motion at ``frame + delta_c``, the offsets drawn once for the ``studio`` (the rig's
    name: its cameras' timing is a property of the studio, :mod:`~torchcap.conditions.timing`). Shadow: the floor
    patch of :mod:`~torchcap.conditions.shadow` added to every mask. Clothing: ``body`` rendered wider on the
    trunk and thighs (:mod:`~torchcap.conditions.clothing`).
    """
    from torchcap.conditions import timing
    from torchcap.conditions.clothing import clothed

    body = clothed(body, condition.clothing_mm)
    if condition.sync_frames:
        shift = timing.offsets(len(rigs[0]), condition.sync_frames, generator(condition, studio, "sync"))
        masks = timing.render_offset(body, motion, frames, rigs, shift)
    else:
        masks = body.render(motion[frames], rigs)
    if condition.shadow_m:
        from torchcap.conditions.shadow import shadow_masks

        masks = _within_images(masks | shadow_masks(body, motion[frames], rigs, condition.shadow_m,
                                                    *masks.shape[-2:]), rigs)
    return masks


def _within_images(masks: torch.Tensor, rigs: list) -> torch.Tensor:
    """``masks`` ``(T, C, H, W)`` cleared beyond each camera's own image (the padding of smaller cameras)."""
    for t, rig in enumerate(rigs):
        for c, (w, h) in enumerate(rig.sizes.tolist()):
            masks[t, c, h:] = False
            masks[t, c, :, w:] = False
    return masks


def apply(masks: torch.Tensor, rigs: list, condition: Condition = IDEAL, studio: str = "", clip: str = "",
          frames: list[int] | None = None) -> Degraded:
    """Segmentation and calibration errors of ``condition`` on ``(T, C, H, W)`` masks seen by ``rigs`` (``T``).

    In order: erosion (or dilation), holes, a ragged outline (jitter), missing masks, then the studio's cleaning
    (``clean_px``, a majority filter); each frame's draws seeded by
    the ``studio`` (rig name), the ``clip`` (motion name) and its frame number (``frames``, default 0..T-1), so a
    frame's masks do not depend on which frames are processed with it. The rigs are perturbed once per distinct
    rig, seeded by the studio alone (a calibration is done once, whatever is filmed; a moving rig's per-frame rigs
    each get their own error).
    """
    from torchcap.conditions import masks as m

    frames = list(range(masks.shape[0])) if frames is None else list(frames)
    out = masks.clone()
    missing = torch.zeros(masks.shape[:2], dtype=torch.bool)
    if condition.changes_masks:
        if condition.mask_erode_px:
            out = m.erode(out, condition.mask_erode_px)
        for t, frame in enumerate(frames):
            if condition.holes:
                out[t] = m.holes(out[t], condition.holes, generator(condition, studio, clip, frame, "holes"))
            if condition.mask_jitter_px:
                out[t] = m.jitter(out[t], condition.mask_jitter_px, generator(condition, studio, clip, frame, "jitter"))
            if condition.drop:
                missing[t] = m.missing(1, masks.shape[1], condition.drop,
                                       generator(condition, studio, clip, frame, "drop"))[0]
        if condition.clean_px:
            out = m.majority(out, condition.clean_px)
        out = _within_images(out, rigs)  # jitter and dilation reach past the outline
        out[missing] = False
    return Degraded(out, calibrated(rigs, condition, studio), missing)


def calibrated(rigs: list, condition: Condition = IDEAL, studio: str = "") -> list:
    """The rigs as a calibration under ``condition`` estimates them: each distinct rig of ``rigs`` (true, one per
    frame) perturbed once, in order, seeded by the ``studio`` alone (:func:`apply`)."""
    from torchcap.conditions.calibration import perturb_rig

    if not condition.changes_calibration:
        return rigs
    g = generator(condition, studio, "calibration")
    perturbed: dict[int, object] = {}
    return [perturbed.setdefault(id(r), perturb_rig(r, condition.calib_rot_deg, condition.calib_pos_mm,
                                                     condition.calib_focal_pct, g)) for r in rigs]


def load_condition(path, name: str) -> Condition:
    """The set ``name`` of the ``[condition.*]`` tables of a TOML file (a sweep config, say); a table with list
    values gives sets named ``NAME(key=value, ...)`` (:func:`~torchcap.conditions.spec.expand`).

    Raises:
        TorchcapError: the file missing or not TOML, or no such set (the message lists the sets it has).
    """
    import tomllib
    from pathlib import Path

    from torchcap.conditions.spec import expand
    from torchcap.errors import TorchcapError

    path = Path(path)
    if not path.is_file():
        raise TorchcapError(f"conditions file {path} not found")
    try:
        tables = tomllib.loads(path.read_text()).get("condition", {})
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise TorchcapError(f"{path} is not TOML: {err}") from None
    if not isinstance(tables, dict):
        raise TorchcapError(f"{path}: 'condition' must hold [condition.NAME] tables")
    if name == "ideal":
        return IDEAL
    sets: dict[str, Condition] = {}
    for base, table in tables.items():
        sets.update(expand(base, table, f"{path}: condition.{base}"))
    if name not in sets:
        raise TorchcapError(f"{path} defines no condition {name!r} (it has: {', '.join(sets) or 'none'})")
    return sets[name]
