"""Subjects of other sizes: a body's shape (its named dimensions), the subject specs that set it, random subjects.

A body with a shape (:attr:`torchcap.bodies.base.Body.shape_layout`) has ``S`` named dimensions in metres, left
and right sides sharing one (``thigh_length``, ``thigh_width``, ``trunk_depth``...); ``body.with_shape(values)``
is the same body with other dimensions, and the nominal values are the body as it always was, to the last bit.

A *subject* is what a sweep renders (``subjects = [...]``) and what a capture may be told about:

* ``"nominal"``: the body's own dimensions;
* ``{ height = 1.62 }``: every dimension scaled by ``height / 1.80`` (proportions kept; both dummies' nominal
  subject is 1.80 m tall);
* ``{ random = 7 }``: a seeded random subject (:func:`random_shape`): height uniform in 1.50-1.95 m, each length
  within +-10 % of its share of that height, each width within +-15 %;
* explicit dimensions, ``{ thigh_length = 0.45, trunk_width = 0.36 }``, alone or after ``height`` or ``random``;
* ``name = "..."`` labels the subject in results (else a label is made from the spec).

A dimension must lie within the body's anatomical bounds (:meth:`ShapeLayout.check`): a non-positive value, a
thigh longer than 1.5 m or a segment thinner than it is long by far is refused, naming the key.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from torchcap.errors import TorchcapError

#: The stature (m) of both dummies' nominal subject: ``{ height = h }`` scales every dimension by ``h / 1.80``.
NOMINAL_HEIGHT = 1.80
#: Random subjects' spread (:func:`random_shape`): heights (m), then length and width factors.
HEIGHTS, LENGTH_SPREAD, WIDTH_SPREAD = (1.50, 1.95), 0.10, 0.15
#: Anatomical bounds of every dimension as factors of its nominal value: lengths, then widths.
LENGTH_BOUNDS, WIDTH_BOUNDS = (0.5, 1.5), (0.4, 2.0)


@dataclass(frozen=True)
class ShapeLayout:
    """A body's shape dimensions: names (``<part>_length`` or ``<part>_width``/``_depth``) and nominal values (m).

    Attributes:
        names: the ``S`` dimensions, in order.
        nominal: ``S`` nominal values (m).
        vertical: the length dimensions stacked from the floor to the top of the body standing, and the
            share of each that is vertical (for the stature, :meth:`stature`).
        head: the fraction of the stature that the vertical chain leaves out (the simple dummy has no head).
    """

    names: tuple[str, ...]
    nominal: tuple[float, ...]
    vertical: tuple[tuple[str, float], ...]
    head: float = 0.0

    @property
    def size(self) -> int:
        return len(self.names)

    def is_length(self, name: str) -> bool:
        return name.endswith("_length")

    def nominal_tensor(self) -> torch.Tensor:
        return torch.tensor(self.nominal, dtype=torch.float64)

    def bounds(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(S,)`` lower and upper anatomical bounds (m): :data:`LENGTH_BOUNDS` or :data:`WIDTH_BOUNDS` times
        the nominal values."""
        factors = [LENGTH_BOUNDS if self.is_length(n) else WIDTH_BOUNDS for n in self.names]
        lo = torch.tensor([v * f[0] for v, f in zip(self.nominal, factors)], dtype=torch.float64)
        return lo, torch.tensor([v * f[1] for v, f in zip(self.nominal, factors)], dtype=torch.float64)

    def stature(self, values: torch.Tensor) -> torch.Tensor:
        """``(...)`` the standing height (m) of shapes ``(..., S)``: the vertical chain, plus the head left out."""
        index = {n: i for i, n in enumerate(self.names)}
        standing = sum((share * values[..., index[n]] for n, share in self.vertical),
                       torch.zeros((), dtype=values.dtype))  # (left to right, as a person adds them)
        return standing / (1.0 - self.head)

    def check(self, values: torch.Tensor, where: str = "subject") -> None:
        """Refuse, naming the dimension, a shape ``(S,)`` outside the anatomical bounds, or with a limb whose radius
        is larger than its length (a part nominally longer than its radius)."""
        lo, hi = self.bounds()
        for i, name in enumerate(self.names):
            v = float(values[i])
            if not np.isfinite(v) or v <= 0:
                raise TorchcapError(f"{where}: {name} must be a positive number of metres, got {v:g}")
            if not float(lo[i]) - 1e-12 <= v <= float(hi[i]) + 1e-12:
                raise TorchcapError(f"{where}: {name} = {v:g} m is not a human dimension (this body takes "
                                    f"{float(lo[i]):.3g} to {float(hi[i]):.3g} m)")
        index = {n: i for i, n in enumerate(self.names)}
        for name in self.names:
            length_name = f"{name[:-6]}_length"
            if name.endswith("_width") and length_name in index and \
                    self.nominal[index[name]] / 2 <= self.nominal[index[length_name]]:
                width, length = float(values[index[name]]), float(values[index[length_name]])
                if width / 2 > length:
                    raise TorchcapError(f"{where}: {name} = {width:g} m gives a radius larger than "
                                        f"{name[:-6]}_length = {length:g} m")


def random_shape(layout: ShapeLayout, seed: int) -> torch.Tensor:
    """``(S,)`` a seeded random subject: height uniform in :data:`HEIGHTS`; every length its nominal value times
    a factor uniform within +-:data:`LENGTH_SPREAD`, then all lengths scaled so that the stature is that height;
    every width its nominal value times ``height / 1.80`` and a factor within +-:data:`WIDTH_SPREAD`."""
    rng = np.random.default_rng([20261225, int(seed)])
    height = rng.uniform(*HEIGHTS)
    nominal = layout.nominal_tensor()
    lengths = torch.tensor([layout.is_length(n) for n in layout.names])
    factors = torch.tensor(rng.uniform(-1.0, 1.0, layout.size), dtype=torch.float64)
    values = nominal * (1 + torch.where(lengths, LENGTH_SPREAD, WIDTH_SPREAD) * factors)
    scale = height / float(layout.stature(torch.where(lengths, values, nominal)))
    return torch.where(lengths, values * scale, values * height / NOMINAL_HEIGHT)


def subject_label(spec) -> str:
    """A subject's label in results: ``nominal``, its ``name``, or one made from its spec (``height-1.62``,
    ``random-7``, ``thigh_length-0.45``)."""
    if isinstance(spec, str):
        return spec
    if "name" in spec:
        return str(spec["name"])
    return "+".join(f"{k}-{v:g}" if isinstance(v, float) else f"{k}-{v}" for k, v in spec.items())


def subject_shape(layout: ShapeLayout, spec, where: str = "subject") -> torch.Tensor:
    """``(S,)`` the dimensions of a subject spec (module docstring), checked (:meth:`ShapeLayout.check`)."""
    if isinstance(spec, str):
        if spec != "nominal":
            raise TorchcapError(f"{where}: a subject is \"nominal\" or a table (height, random, name or dimensions: "
                                f"{', '.join(layout.names)}), got {spec!r}")
        return layout.nominal_tensor()
    if not isinstance(spec, dict):
        raise TorchcapError(f"{where}: a subject is \"nominal\" or a table, got {spec!r}")
    unknown = sorted(set(spec) - {"height", "random", "name", *layout.names})
    if unknown:
        raise TorchcapError(f"{where}: unknown subject key {unknown[0]!r} (known: height, random, name, "
                            f"{', '.join(layout.names)})")
    if "height" in spec and "random" in spec:
        raise TorchcapError(f"{where}: give a subject's height or a random seed, not both")
    values = layout.nominal_tensor()
    if "random" in spec:
        seed = spec["random"]
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise TorchcapError(f"{where}: random must be a seed (a whole number from 0), got {seed!r}")
        values = random_shape(layout, seed)
    if "height" in spec:
        height = _number(spec["height"], "height", where)
        if not 0.5 <= height <= 2.6:
            raise TorchcapError(f"{where}: height = {height:g} m is not a person's height (0.5 to 2.6 m)")
        values = values * (height / NOMINAL_HEIGHT)
    for i, name in enumerate(layout.names):
        if name in spec:
            values[i] = _number(spec[name], name, where)
    layout.check(values, where)
    return values


def _number(value, key: str, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TorchcapError(f"{where}: {key} must be a number of metres, got {value!r}")
    return float(value)
