"""Scores of a map against a known object: Chamfer distance, F-score, precision, coverage, and the
errors of the centroid and of each extent. Pure numpy/scipy (nearest neighbours by cKDTree).

Every point set is (N, 3) float in centimetres, and both sides of a comparison must be in the same
frame (the evaluation uses the tracker frame). Occupied cells are represented by their centres.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from mapping.errors import MappingError

#: Tolerances (cm) of the F-score columns.
F_TOLERANCES_CM: tuple[float, ...] = (0.5, 1.0)


def _points(name: str, p: np.ndarray, *, allow_empty: bool = True) -> np.ndarray:
    a = np.asarray(p, dtype=float)
    if a.ndim != 2 or a.shape[1] != 3:
        raise MappingError(f"{name} has shape {a.shape}, expected (N, 3) points in cm")
    if not allow_empty and a.shape[0] == 0:
        raise MappingError(f"{name} is empty, expected at least one point")
    if not np.all(np.isfinite(a)):
        raise MappingError(f"{name} holds NaN or infinite coordinates, expected finite cm")
    return a


def nearest_distances(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Distance (cm) from each of `src` (N, 3) to its nearest point of `dst` (M, 3); inf if M == 0."""
    s = _points("src", src)
    d = _points("dst", dst)
    if d.shape[0] == 0:
        return np.full(s.shape[0], np.inf)
    if s.shape[0] == 0:
        return np.zeros(0)
    dist, _ = cKDTree(d).query(s, k=1)
    return np.asarray(dist, dtype=float)


def chamfer_cm(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric Chamfer distance (cm): the mean of the two directed mean nearest-neighbour distances.

    `(mean_a min_b |a - b| + mean_b min_a |a - b|) / 2`; inf when either set is empty.
    """
    pa = _points("a", a)
    pb = _points("b", b)
    if pa.shape[0] == 0 or pb.shape[0] == 0:
        return float("inf")
    return 0.5 * (float(nearest_distances(pa, pb).mean()) + float(nearest_distances(pb, pa).mean()))


def f_score(
    pred: np.ndarray, truth: np.ndarray, tol_cm: float, pred_dist_cm: np.ndarray | None = None
) -> tuple[float, float, float]:
    """F-score at a tolerance: `(f, precision, recall)`, each in [0, 1].

    precision: fraction of `pred` within `tol_cm` of `truth`; recall: fraction of `truth` within
    `tol_cm` of `pred`; f: their harmonic mean (0 when both are 0). `pred_dist_cm` (N,) optionally
    gives the distance of each prediction to the true surface exactly (e.g. |signed distance|),
    replacing the nearest sampled truth point.
    """
    if not tol_cm > 0:
        raise MappingError(f"tol_cm is {tol_cm}, expected > 0")
    pp = _points("pred", pred)
    pt = _points("truth", truth, allow_empty=False)
    if pp.shape[0] == 0:
        return 0.0, 0.0, 0.0
    d_pred = (
        nearest_distances(pp, pt) if pred_dist_cm is None else np.abs(np.asarray(pred_dist_cm, dtype=float))
    )
    if d_pred.shape != (pp.shape[0],):
        raise MappingError(f"pred_dist_cm has shape {d_pred.shape}, expected ({pp.shape[0]},)")
    precision = float(np.mean(d_pred <= tol_cm))
    recall = float(np.mean(nearest_distances(pt, pp) <= tol_cm))
    f = 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)
    return f, precision, recall


@dataclass(frozen=True)
class Scores:
    """One map scored against one known object (lengths in cm).

    chamfer_cm: symmetric Chamfer distance between occupied cell centres and true surface points.
    f_score: {tolerance_cm: F} for `F_TOLERANCES_CM`.
    precision: fraction of occupied cells within 0.5 cm of the true surface.
    coverage: fraction of true surface points within 0.5 cm of an occupied cell centre.
    centroid_error_cm: |estimated centroid - solid centroid| (NaN without an estimate).
    extent_error_cm: (3,) estimated - true extent, largest first (signed; NaN when not measured).
    occupied_cells, removed_cells: counts from the map and the shape measurement.
    """

    chamfer_cm: float
    f_score: dict[float, float]
    precision: float
    coverage: float
    centroid_error_cm: float
    extent_error_cm: np.ndarray
    occupied_cells: int
    removed_cells: int

    @property
    def max_extent_error_cm(self) -> float:
        """The worst |extent error| (cm), NaN when no extent was measured."""
        e = np.abs(self.extent_error_cm)
        return float(np.nan) if np.all(np.isnan(e)) else float(np.nanmax(e))

    def to_dict(self) -> dict[str, float | int | list[float]]:
        """JSON-friendly values; F-scores as `f@0.5`, `f@1` keys."""
        out: dict[str, float | int | list[float]] = {
            "chamfer_cm": self.chamfer_cm,
            "precision": self.precision,
            "coverage": self.coverage,
            "centroid_error_cm": self.centroid_error_cm,
            "extent_error_cm": [float(x) for x in self.extent_error_cm],
            "occupied_cells": self.occupied_cells,
            "removed_cells": self.removed_cells,
        }
        for tol, f in self.f_score.items():
            out[f"f@{tol:g}"] = f
        return out


def score(
    cells_cm: np.ndarray,
    surface_cm: np.ndarray,
    *,
    signed_distance: Callable[[np.ndarray], np.ndarray] | None = None,
    centroid_cm: np.ndarray | None = None,
    true_centroid_cm: np.ndarray | None = None,
    extent_cm: np.ndarray | None = None,
    true_extent_cm: np.ndarray | None = None,
    removed_cells: int = 0,
    tol_cm: float = 0.5,
) -> Scores:
    """Score occupied cell centres against a known surface.

    cells_cm: (M, 3) occupied cell centres; surface_cm: (S, 3) dense samples of the true surface;
    signed_distance: optional exact distance to the true surface ((N, 3) -> (N,) cm), used for
    precision and the F-score's precision side; centroid/extent: estimate and truth, same frame.
    """
    cells = _points("cells_cm", cells_cm)
    surface = _points("surface_cm", surface_cm, allow_empty=False)
    d_cells = None
    if signed_distance is not None and cells.shape[0]:
        d_cells = np.abs(np.asarray(signed_distance(cells), dtype=float)).reshape(-1)
    fs = {t: f_score(cells, surface, t, d_cells)[0] for t in F_TOLERANCES_CM}
    if cells.shape[0] == 0:
        precision = 0.0
    else:
        d = d_cells if d_cells is not None else nearest_distances(cells, surface)
        precision = float(np.mean(d <= tol_cm))
    coverage = float(np.mean(nearest_distances(surface, cells) <= tol_cm))
    c_err = float("nan")
    if centroid_cm is not None and true_centroid_cm is not None:
        c_err = float(np.linalg.norm(np.asarray(centroid_cm, float) - np.asarray(true_centroid_cm, float)))
    e_err = np.full(3, np.nan)
    if extent_cm is not None and true_extent_cm is not None:
        e_err = extent_error_cm(extent_cm, true_extent_cm)
    return Scores(
        chamfer_cm=chamfer_cm(cells, surface),
        f_score=fs,
        precision=precision,
        coverage=coverage,
        centroid_error_cm=c_err,
        extent_error_cm=e_err,
        occupied_cells=int(cells.shape[0]),
        removed_cells=int(removed_cells),
    )


def extent_error_cm(extent_cm: np.ndarray, true_extent_cm: np.ndarray) -> np.ndarray:
    """(3,) signed error estimate - truth of each extent, both sorted largest first."""
    e = np.asarray(extent_cm, dtype=float).reshape(-1)
    t = np.asarray(true_extent_cm, dtype=float).reshape(-1)
    if e.shape != (3,) or t.shape != (3,):
        raise MappingError(f"extents have shapes {e.shape} and {t.shape}, expected (3,) each")
    return np.sort(e)[::-1] - np.sort(t)[::-1]
