"""Which calibration format a path holds, and reading it: the one entry of ``--calib`` and of sweep rig paths.

* a ``.toml`` file: anipose / Pose2Sim (:mod:`torchcap.cameras.calibration`);
* a folder holding EasyMocap's ``intri.yml`` and ``extri.yml``, or one of those files (any ``.yml`` / ``.yaml``):
  EasyMocap (:mod:`torchcap.cameras.easymocap`).

A folder of per-frame ``<frame>.toml`` files (moving rigs) is :func:`torchcap.io.read_rigs`' business.
"""

from __future__ import annotations

from pathlib import Path

from torchcap.cameras import Rig
from torchcap.cameras.calibration import read_calibration
from torchcap.cameras.easymocap import EXTRI, INTRI, read_easymocap
from torchcap.errors import TorchcapError

#: Suffixes of calibration files: a sweep rig ending in one is a path, not a preset.
RIG_SUFFIXES = (".toml", ".yml", ".yaml")


def is_easymocap(path: str | Path) -> bool:
    """Whether ``path`` names an EasyMocap calibration: a folder with ``intri.yml`` or ``extri.yml``, or a YAML file."""
    path = Path(path)
    if path.is_dir():
        return (path / INTRI).is_file() or (path / EXTRI).is_file()
    return path.suffix.lower() in (".yml", ".yaml")


def read_rig_file(path: str | Path, size: tuple[int, int] | None = None) -> Rig:
    """The rig of a calibration in any format read (the module's list), told apart by the path.

    Args:
        size: ``(width, height)`` of EasyMocap cameras without ``H_``/``W_`` (:func:`read_easymocap`).
    """
    path = Path(path)
    if is_easymocap(path):
        return read_easymocap(path, size)
    if path.is_dir():
        raise TorchcapError(f"{path} is a folder without {INTRI} and {EXTRI}: give a calibration TOML (anipose) or "
                            "an EasyMocap folder")
    return read_calibration(path)
