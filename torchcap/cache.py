"""A small on-disk cache of tensors that are slow to build and depend only on code and library versions.

The folder is ``$TORCHCAP_CACHE``, else ``$XDG_CACHE_HOME/torchcap``, else ``~/.cache/torchcap``.
Entries are named by a SHA-256 of their key and written atomically; an unreadable entry is rebuilt,
and where the folder cannot be written the tensors are built in memory (with one warning).
"""

from __future__ import annotations

import hashlib
import os
import warnings
from pathlib import Path

import torch


def folder() -> Path:
    """The cache folder (not created)."""
    if os.environ.get("TORCHCAP_CACHE"):
        return Path(os.environ["TORCHCAP_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "torchcap"


def tensors(name: str, key: str, build) -> dict:
    """The dict of tensors ``build()`` makes for ``key``, from the cache when it holds them."""
    path = folder() / f"{name}-{hashlib.sha256(key.encode()).hexdigest()[:20]}.pt"
    if path.is_file():
        try:
            return torch.load(path, weights_only=True)
        except Exception:  # cut short or corrupt: built again below
            pass
    value = build()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        torch.save(value, tmp)
        os.replace(tmp, path)
    except OSError as err:
        warnings.warn(f"torchcap: cannot write the cache {path} ({err}); rebuilding it in every process", stacklevel=2)
    return value
