"""The workspace grid's geometry: a cube cut into cells, and the one rule for the cell that contains
a point. A leaf module (imports only `mapping.errors`), shared by the map and the sensor models.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mapping.errors import MappingError


@dataclass(frozen=True)
class GridSpec:
    """A cube of `side_cm` whose minimum corner is `origin_cm` (tracker frame), cut into cells.

    Cell (i, j, k) covers [i*cell, (i+1)*cell) x ... in the workspace frame (p_ws = p_tracker -
    origin_cm); its centre is (i + 0.5) * cell. Flat index: i*n*n + j*n + k (C order).
    """

    origin_cm: tuple[float, float, float]
    side_cm: float = 35.0
    cell_cm: float = 0.5

    def __post_init__(self) -> None:
        origin = tuple(float(v) for v in np.asarray(self.origin_cm, dtype=np.float64).reshape(-1))
        if len(origin) != 3 or not all(math.isfinite(v) for v in origin):
            raise MappingError(f"grid origin_cm is {self.origin_cm!r}, expected 3 finite numbers")
        object.__setattr__(self, "origin_cm", origin)
        if not (math.isfinite(self.side_cm) and self.side_cm > 0):
            raise MappingError(f"grid side_cm is {self.side_cm}, expected > 0")
        if not (math.isfinite(self.cell_cm) and self.cell_cm > 0):
            raise MappingError(f"grid cell_cm is {self.cell_cm}, expected > 0")
        n = self.side_cm / self.cell_cm
        if abs(n - round(n)) > 1e-9 * max(1.0, n) or round(n) < 1:
            raise MappingError(
                f"grid side_cm / cell_cm is {self.side_cm} / {self.cell_cm}, expected a whole number"
            )
        if round(n) > 2000:
            raise MappingError(f"grid has {round(n)} cells per axis, expected <= 2000")

    @property
    def n(self) -> int:
        """Cells per axis."""
        return round(self.side_cm / self.cell_cm)

    @property
    def shape(self) -> tuple[int, int, int]:
        """(n, n, n)."""
        return (self.n, self.n, self.n)

    @property
    def size(self) -> int:
        """n**3 cells."""
        return self.n**3

    @property
    def origin(self) -> np.ndarray:
        """origin_cm as a (3,) float64 array."""
        return np.asarray(self.origin_cm, dtype=np.float64)

    def to_workspace(self, p_tracker_cm: np.ndarray) -> np.ndarray:
        """(N, 3) tracker-frame cm -> (N, 3) workspace-frame cm."""
        return _points(p_tracker_cm) - self.origin

    def containing(self, p_ws_cm: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The one rule for the cell that contains a point: floor(p / cell), inside when
        0 <= floor < n on every axis (`inside`); the map's fused locator computes the same.

        p_ws_cm: (N, 3) workspace cm. Returns (u (N, 3) float64, the point in cell units; fl (N, 3)
        float64, floor(u), unclipped: a row is inside the grid when 0 <= fl < n on every axis;
        ijk (N, 3) int64, fl clipped to the grid: a point just below `side_cm` whose division
        rounds up to n stays in the last cell; rows that are not finite get 0).
        """
        u = _points(p_ws_cm) * (1.0 / self.cell_cm)
        fl = np.floor(u)
        with np.errstate(invalid="ignore"):
            ijk = np.clip(np.nan_to_num(fl, nan=0.0, posinf=0.0, neginf=0.0), 0, self.n - 1).astype(np.int64)
        return u, fl, ijk

    def cell_index(self, p_ws_cm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) workspace cm -> (ijk (N, 3) int64, inside (N,) bool).

        Rows outside [0, side) on any axis, or not finite, have inside False and ijk clipped to
        the grid (meaningless for them).
        """
        _, fl, ijk = self.containing(p_ws_cm)
        return ijk, self.inside(fl)

    def inside(self, fl: np.ndarray) -> np.ndarray:
        """(N,) bool: rows of `containing`'s floor (N, 3) that lie in the grid (NaN rows do not)."""
        with np.errstate(invalid="ignore"):
            return ((fl >= 0.0) & (fl < self.n)).all(axis=1)

    def cell_centres_ws(self, ijk: np.ndarray) -> np.ndarray:
        """(M, 3) int cell indices -> (M, 3) float64 workspace-frame cm of their centres."""
        return (np.asarray(ijk, dtype=np.float64).reshape(-1, 3) + 0.5) * self.cell_cm

    def flat_index(self, ijk: np.ndarray) -> np.ndarray:
        """(M, 3) int -> (M,) int64 flat index."""
        a = np.asarray(ijk, dtype=np.int64).reshape(-1, 3)
        n = self.n
        return (a[:, 0] * n + a[:, 1]) * n + a[:, 2]

    def unravel(self, flat: np.ndarray) -> np.ndarray:
        """(M,) flat index -> (M, 3) int64 ijk."""
        f = np.asarray(flat, dtype=np.int64).reshape(-1)
        n = self.n
        return np.stack([f // (n * n), (f // n) % n, f % n], axis=1)


def _points(p: np.ndarray) -> np.ndarray:
    a = np.asarray(p, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise MappingError(f"points have shape {a.shape}, expected (N, 3)")
    return a
