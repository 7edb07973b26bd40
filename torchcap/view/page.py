"""One self-contained HTML page from :class:`~torchcap.view.scene.Sequence` objects.

The page inlines a vendored three.js bundle (``static/three.min.js``, MIT, built as ``static/BUILD.md`` says),
the viewer script and the data, so it opens offline from a file. Arrays travel as gzip-compressed,
base64-encoded little-endian bytes (the browser inflates them with ``DecompressionStream``); identical arrays
(a body's faces in every row of a report) are stored once.
"""

from __future__ import annotations

import base64
import gzip
import hashlib
import json
import re
from importlib import resources
from pathlib import Path

import numpy as np

from torchcap.view.scene import Sequence

_DTYPES = {np.dtype(np.int16): "int16", np.dtype(np.uint16): "uint16", np.dtype(np.int32): "int32",
           np.dtype(np.float32): "float32"}


class _Blobs:
    """Arrays stored once each, referred to by index."""

    def __init__(self) -> None:
        self.items: list[dict] = []
        self._index: dict[str, int] = {}

    def add(self, array: np.ndarray) -> dict:
        """``{"blob": index, "shape": [...]}`` of an array of one of the page's dtypes."""
        array = np.ascontiguousarray(array)
        kind = _DTYPES[array.dtype]
        raw = array.astype(array.dtype.newbyteorder("<"), copy=False).tobytes()
        key = hashlib.sha1(kind.encode() + raw).hexdigest()
        if key not in self._index:
            self._index[key] = len(self.items)
            self.items.append({"dtype": kind, "data": base64.b64encode(gzip.compress(raw, 9, mtime=0)).decode()})
        return {"blob": self._index[key], "shape": list(array.shape)}


def _figure(values) -> list[float | None]:
    return [None if v is None or not np.isfinite(v) else round(float(v), 4) for v in values]


def _sequence(seq: Sequence, blobs: _Blobs) -> dict:
    counts = np.array([len(v) for v in seq.voxels], dtype=np.int32)
    voxels = np.concatenate(seq.voxels) if counts.sum() else np.zeros((0, 3), np.uint16)
    return {"title": seq.title, "frames": seq.frames, "faces": blobs.add(seq.faces), "true": blobs.add(seq.true_mm),
            "fitted": None if seq.fitted_mm is None else blobs.add(seq.fitted_mm),
            "voxel": seq.voxel_m, "origin": list(seq.origin_m), "voxels": blobs.add(voxels.astype(np.uint16)),
            "voxelCounts": counts.tolist(), "cameras": seq.cameras, "frusta": blobs.add(seq.frusta_mm),
            "active": list(seq.active), "figures": {k: _figure(v) for k, v in seq.figures.items()}}


def page_data(sequences: list[Sequence], title: str) -> dict:
    """The JSON the page script reads."""
    blobs = _Blobs()
    seqs = [_sequence(s, blobs) for s in sequences]
    return {"title": title, "sequences": seqs, "blobs": blobs.items}


def _static(name: str) -> str:
    return (resources.files("torchcap.view") / "static" / name).read_text(encoding="utf-8")


def render_page(sequences: list[Sequence], title: str) -> str:
    """The HTML text of a page showing ``sequences`` (at least one)."""
    if not sequences:
        raise ValueError("a page needs at least one sequence")
    data = json.dumps(page_data(sequences, title), separators=(",", ":"))
    data = data.replace("</", "<\\/")  # a title cannot close the script element
    parts = {"TITLE": _html_escape(title), "THREE": _static("three.min.js"), "VIEWER": _static("viewer.js"),
             "DATA": data}
    # one pass over the template: an inserted text is never searched for further markers
    return re.sub(r"/\*@(TITLE|THREE|VIEWER|DATA)@\*/", lambda m: parts[m.group(1)], _static("viewer.html"))


def _html_escape(text: str) -> str:
    return text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def write_page(sequences: list[Sequence], title: str, path: str | Path) -> Path:
    """Write the page to ``path``; returns it."""
    path = Path(path)
    path.write_text(render_page(sequences, title), encoding="utf-8")
    return path
