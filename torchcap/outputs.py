"""Checks of the paths the commands write to, made before any long work starts.

A file output needs an existing, writable parent folder (it is not created: a mistyped folder is more likely than
a wanted new one) and a suffix the writer knows. A folder output (``render``, ``sweep``, ``demo``) is created with
its parents on first write; here it must be a folder or not exist, and the nearest existing folder above it must
be writable. Every problem is a :class:`~torchcap.errors.TorchcapError` naming the path.
"""

from __future__ import annotations

import os
from pathlib import Path

from torchcap.errors import TorchcapError

#: Mesh formats ``torchcap mesh`` writes, by suffix (each one a trimesh exporter).
MESH_SUFFIXES = (".ply", ".obj", ".glb", ".stl", ".off")


def _writable(folder: Path) -> bool:
    return os.access(folder, os.W_OK | os.X_OK)


def output_file(path: str | Path, suffixes: tuple[str, ...], option: str = "--out") -> Path:
    """``path`` as a file to write, once its folder and suffix are checked.

    Args:
        path: the file.
        suffixes: the suffixes accepted (lower case, with the dot), e.g. ``(".ply",)``.
        option: the option that named it, for the message.
    """
    path = Path(path)
    if path.suffix.lower() not in suffixes:
        known = ", ".join(suffixes)
        raise TorchcapError(f"{option} {path}: the suffix must be one of {known}" if len(suffixes) > 1
                            else f"{option} {path}: the file must end in {known}")
    if path.is_dir():
        raise TorchcapError(f"{option} {path} is a folder; give a file name")
    folder = path.parent
    if not folder.exists():
        raise TorchcapError(f"{option} {path}: folder {folder} does not exist (create it first)")
    if not folder.is_dir():
        raise TorchcapError(f"{option} {path}: {folder} is not a folder")
    if not _writable(folder) or (path.exists() and not os.access(path, os.W_OK)):
        raise TorchcapError(f"{option} {path}: cannot write in folder {folder} (permission denied)")
    return path


def output_folder(path: str | Path, option: str = "--out") -> Path:
    """``path`` as a folder to write into (created later, with its parents, if missing), once checked."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise TorchcapError(f"{option} {path} exists and is not a folder")
    existing = path
    while not existing.exists():  # the nearest existing folder above: where the first mkdir writes
        existing = existing.parent
    if not existing.is_dir():
        raise TorchcapError(f"{option} {path}: {existing} is a file, not a folder")
    if not _writable(existing):
        raise TorchcapError(f"{option} {path}: cannot write in folder {existing} (permission denied)")
    return path
