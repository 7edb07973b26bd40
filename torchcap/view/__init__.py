"""The 3D viewer: one self-contained HTML page of hulls, true and fitted dummies and cameras (``torchcap view``).

:mod:`~torchcap.view.scene` turns postures, rigs and hulls into arrays, :mod:`~torchcap.view.sources` makes them
from a sweep folder or a ``render`` folder, :mod:`~torchcap.view.page` writes the page (three.js inlined).
"""

from torchcap.view.page import render_page, write_page
from torchcap.view.scene import Sequence, build_sequence

__all__ = ["Sequence", "build_sequence", "render_page", "write_page"]
