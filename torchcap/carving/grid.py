"""Voxel grids over the studio.

Convention: a grid is set by ``bounds = (x0, y0, z0, x1, y1, z1)`` (metres) and a
voxel size ``s``. Lattice vertex ``(i, j, k)`` sits at ``(x0, y0, z0) + s * (i, j, k)``;
voxel ``(i, j, k)`` is the cube between vertices ``(i, j, k)`` and ``(i+1, j+1, k+1)``,
its centre at ``(x0, y0, z0) + s * (i + 0.5, j + 0.5, k + 0.5)``. Index order is
x, y, z. The grid has ``ceil(extent / s)`` voxels along each axis, so it covers
the bounds (the last layer may stick out past the upper bound by less than ``s``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from torchcap.cameras import DTYPE
from torchcap.cameras.presets import STUDIO_BOUNDS
from torchcap.errors import TorchcapError

#: Bytes the carver may hold per boundary-layer voxel (indices, codes, intermediates).
BYTES_PER_BOUNDARY_VOXEL = 256


def machine_memory_bytes() -> int:
    """Physical memory of this machine."""
    import os

    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 8 * 2**30


@dataclass(frozen=True)
class VoxelGrid:
    """A voxel lattice: lower corner, voxel size (m) and voxel counts along x, y, z."""

    origin: tuple[float, float, float]
    voxel_size: float
    shape: tuple[int, int, int]

    @staticmethod
    def from_bounds(bounds=STUDIO_BOUNDS, voxel_size: float = 0.02) -> VoxelGrid:
        """A grid covering ``bounds`` with voxels of ``voxel_size`` metres.

        Raises:
            TorchcapError: inverted or empty bounds, a non-positive or non-finite voxel
                size, or a grid too large to index.
        """
        if len(bounds) != 6 or not all(math.isfinite(float(b)) for b in bounds):
            raise TorchcapError(f"bounds must be six finite numbers x0 y0 z0 x1 y1 z1, got {bounds}")
        lo, hi = [float(b) for b in bounds[:3]], [float(b) for b in bounds[3:]]
        if any(high <= low for low, high in zip(lo, hi)):
            raise TorchcapError(f"bounds are inverted or empty: lower {lo} must be below upper {hi} on every axis")
        if not math.isfinite(voxel_size) or voxel_size <= 0:
            raise TorchcapError(f"voxel size must be a positive number of metres, got {voxel_size}")
        shape = tuple(max(1, math.ceil((high - low) / voxel_size - 1e-9)) for low, high in zip(lo, hi))
        grid = VoxelGrid(tuple(lo), float(voxel_size), shape)  # type: ignore[arg-type]
        need = grid.worst_case_bytes()
        have = machine_memory_bytes()
        if need > have // 2:
            raise TorchcapError(
                f"a {voxel_size * 1000:g} mm voxel over these bounds ({shape[0]} x {shape[1]} x {shape[2]} voxels) "
                f"could need {need / 2**30:.1f} GiB for the hull's boundary, more than half of this machine's "
                f"{have / 2**30:.1f} GiB (the limit: {have / 2**31:.1f} GiB); use larger voxels or smaller bounds")
        return grid

    def worst_case_bytes(self) -> int:
        """Memory the fast carver may need: its boundary layer is at most the grid's own surface."""
        x, y, z = self.shape
        return 2 * (x * y + y * z + x * z) * BYTES_PER_BOUNDARY_VOXEL

    def origin_tensor(self) -> torch.Tensor:
        return torch.tensor(self.origin, dtype=DTYPE)

    def vertices(self, index: torch.Tensor) -> torch.Tensor:
        """World positions ``(*, 3)`` of lattice vertices with integer ``index`` ``(*, 3)``."""
        return self.origin_tensor() + self.voxel_size * index.to(DTYPE)

    def centres(self, index: torch.Tensor) -> torch.Tensor:
        """World centres ``(*, 3)`` of voxels with integer ``index`` ``(*, 3)``."""
        return self.origin_tensor() + self.voxel_size * (index.to(DTYPE) + 0.5)
