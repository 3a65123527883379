"""Cartesian grids for level-set methods. Pure numpy/JAX, no I/O.

The 5-D state of this project has a fixed axis order and units, defined once here:
``STATE_AXES = ("px_m", "py_m", "psi_rel_rad", "v_r_mps", "v_h_mps")``; ``psi_rel`` is
periodic on [-pi, pi). Grids of other dimensions (the analytic tests) use the same class.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["STATE_AXES", "Grid", "relative_grid"]

STATE_AXES = ("px_m", "py_m", "psi_rel_rad", "v_r_mps", "v_h_mps")


@dataclass(frozen=True)
class Grid:
    """Nodes ``lo + i * spacing``; a periodic axis has ``n`` nodes on [lo, hi) (hi = lo +
    period, not a node), a non-periodic one has ``n`` nodes on [lo, hi] inclusive.

    All fields are static (hashable): a grid is part of a compiled program's shape.
    """

    lo: tuple[float, ...]
    hi: tuple[float, ...]
    shape: tuple[int, ...]
    periodic: tuple[bool, ...]

    def __post_init__(self) -> None:
        d = len(self.shape)
        if not (len(self.lo) == len(self.hi) == len(self.periodic) == d):
            raise ValueError(f"grid fields disagree in dimension: {self!r}")
        for i in range(d):
            if not self.hi[i] > self.lo[i]:
                raise ValueError(f"grid axis {i}: hi {self.hi[i]!r} must exceed lo {self.lo[i]!r}")
            if self.shape[i] < 3:
                raise ValueError(f"grid axis {i}: at least 3 nodes needed, got {self.shape[i]!r}")

    @property
    def ndim(self) -> int:
        return len(self.shape)

    @property
    def spacing(self) -> tuple[float, ...]:
        return tuple(
            (h - lo) / (n if p else n - 1)
            for lo, h, n, p in zip(self.lo, self.hi, self.shape, self.periodic, strict=True)
        )

    @property
    def size(self) -> int:
        return math.prod(self.shape)

    def axis(self, i: int) -> np.ndarray:
        """(n_i,) node coordinates of axis ``i`` (float64)."""
        return self.lo[i] + np.arange(self.shape[i]) * self.spacing[i]

    def axes_broadcast(self, dtype=np.float32) -> tuple[np.ndarray, ...]:
        """Node coordinates of every axis shaped to broadcast against the grid:
        axis ``i`` has shape (1, ..., n_i, ..., 1)."""
        out = []
        for i in range(self.ndim):
            shape = [1] * self.ndim
            shape[i] = self.shape[i]
            out.append(self.axis(i).astype(dtype).reshape(shape))
        return tuple(out)


def relative_grid(
    px_half_m: float, py_half_m: float, v_max_mps: float, shape: tuple[int, int, int, int, int]
) -> Grid:
    """The 5-D grid of ``STATE_AXES``: px in [-px_half, px_half], py in [-py_half, py_half],
    psi periodic on [-pi, pi), both speeds in [0, v_max]."""
    return Grid(
        (-px_half_m, -py_half_m, -math.pi, 0.0, 0.0),
        (px_half_m, py_half_m, math.pi, v_max_mps, v_max_mps),
        tuple(shape),
        (False, False, True, False, False),
    )
