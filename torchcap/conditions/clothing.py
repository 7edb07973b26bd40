"""Clothing: the subject the cameras film is wider than the model on the trunk and thighs.

Only what the cameras record changes: the rendered subject wears the clothes, the fit keeps the body it was given
(nominal, or the subject's true or estimated dimensions), as a studio's model knows nothing of what its subject
wears. ``clothing_mm`` adds to the width (and the simple dummy's trunk depth) of the trunk and the thighs, so each
side of them stands half of it further out; the mesh dummy's trunk and thighs are scaled across their axes to that
width, their depth in proportion. The joints stay where they were (:meth:`torchcap.bodies.base.Body.dressed`).

>>> from torchcap.bodies import make
>>> body = clothed(make("simple"), 20.0)
>>> round(float(body.shape[body.shape_layout.names.index("thigh_width")]), 3)
0.156
"""

from __future__ import annotations

import torch

from torchcap.errors import TorchcapError

#: the dimensions clothing widens, where a body has them
CLOTHED = ("trunk_width", "trunk_depth", "thigh_width")


def clothed_shape(names: tuple[str, ...], shape: torch.Tensor, clothing_mm: float) -> torch.Tensor:
    """``(S,)`` the dimensions ``shape`` ``(S,)`` (m, named ``names``) of a subject wearing ``clothing_mm`` mm:
    each of :data:`CLOTHED` among ``names`` grown by that much, the rest unchanged."""
    grow = torch.tensor([clothing_mm / 1000.0 if n in CLOTHED else 0.0 for n in names], dtype=shape.dtype)
    return shape + grow


def clothed(body, clothing_mm: float):
    """``body`` (a subject) wearing ``clothing_mm`` mm of clothing on the trunk and thighs (``body`` itself at 0).

    Raises:
        TorchcapError: the body has one size (no shape to widen), or the clothed dimensions are not a body's.
    """
    if not clothing_mm:
        return body
    layout = body.shape_layout
    if layout is None:
        raise TorchcapError(f"clothing_mm: the {body.name} body has one size, so it cannot be rendered clothed")
    shape = clothed_shape(layout.names, body.shape, clothing_mm)
    layout.check(shape, f"clothing_mm = {clothing_mm:g}")
    return body.dressed(shape)
