"""Whether a live superquadric fit describes the map well enough to be drawn, and its label.

A fit is shown only when its residual is small and it accounts for most of the occupied cells;
until then the view says that there is not enough data yet. Pure numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mapping.shape import ShapeReport

#: The fit's RMS radial residual must be at most this many cells.
MAX_RMS_CELLS = 1.0
#: At least this share of the occupied cells must lie within SUPPORT_CELLS cells of the fit surface.
MIN_SUPPORT = 0.8
SUPPORT_CELLS = 2.0
#: And at least this many cells must have been fitted.
MIN_CELLS = 100


@dataclass(frozen=True)
class FitVerdict:
    """holds: draw the fit; rms_cm: its residual; support: share (0-1) of the occupied cells it
    describes; cells: occupied cells; label: one line for the viewer."""

    holds: bool
    rms_cm: float
    support: float
    cells: int
    label: str


def judge_fit(report: ShapeReport, cell_cm: float) -> FitVerdict:
    """The verdict on `report.superquadric` for a map of `cell_cm` cells (see the module docstring)."""
    sq = report.superquadric
    cells = int(report.occupied_cells)
    if sq is None or cells == 0:
        return FitVerdict(False, math.nan, 0.0, cells, f"not enough data yet: {cells} occupied cells, no fit")
    kept = np.asarray(report.kept_cm, dtype=np.float64).reshape(-1, 3)
    near = np.abs(sq.radial_distance(kept)) <= SUPPORT_CELLS * cell_cm if kept.shape[0] else np.zeros(0, bool)
    support = float(np.count_nonzero(near)) / cells
    rms = float(sq.rms_cm)
    numbers = f"rms {rms:.2f} cm, describes {100.0 * support:.0f}% of {cells} cells"
    reasons = []
    if not report.fit_accepted:
        reasons.append("the fit is not used for sizes")
    if not rms <= MAX_RMS_CELLS * cell_cm:
        reasons.append(f"rms above {MAX_RMS_CELLS * cell_cm:.2f} cm")
    if support < MIN_SUPPORT:
        reasons.append(f"under {100.0 * MIN_SUPPORT:.0f}% of the cells")
    if kept.shape[0] < MIN_CELLS:
        reasons.append(f"fewer than {MIN_CELLS} cells fitted")
    if reasons:
        return FitVerdict(
            False, rms, support, cells, f"not enough data yet for a fit ({numbers}: {'; '.join(reasons)})"
        )
    return FitVerdict(True, rms, support, cells, f"superquadric {report.primitive}: {numbers}")
