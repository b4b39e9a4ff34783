"""What the explored object is: stray-cell removal, principal axes and extents from central moments,
height, largest diameter, volume, and a superquadric fit with the nearest primitive's name.

Pure numpy/scipy. Input is a `ProbabilisticMap` (occupied cells, weighted by their log-odds) or plain
arrays of cell centres; all lengths are cm in the frame of the input (the workspace frame for a map).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull, QhullError, cKDTree
from scipy.spatial.transform import Rotation
from scipy.special import beta

from mapping.errors import MappingError

#: The tracker's vertical: +Z is down, so "up" is -Z (height is measured along this axis).
UP_TRACKER: tuple[float, float, float] = (0.0, 0.0, -1.0)

#: Order of `superquadric` in the npz and of `Superquadric.params()`.
SUPERQUADRIC_FIELDS: tuple[str, ...] = (
    "a1_cm", "a2_cm", "a3_cm", "e1", "e2", "cx_cm", "cy_cm", "cz_cm", "rx_rad", "ry_rad", "rz_rad",
)

#: Bounds of the shape exponents: below 0.1 the inside-outside function is numerically a box edge,
#: above 1.9 the shape is a pinched star that hand explorations never produce.
E_MIN, E_MAX = 0.1, 1.9

#: Points used by the coarse (every start) and fine (best starts) passes of the superquadric fit.
COARSE_POINTS, FINE_POINTS = 200, 600

#: A superquadric with more of the cells than this off its surface is not used for sizes.
MAX_OUTLIER_FRACTION = 0.05


# ---------------------------------------------------------------------------------------------
# superquadric


@dataclass(frozen=True)
class Superquadric:
    """A superquadric `F(q) = ((|x/a1|^(2/e2) + |y/a2|^(2/e2))^(e2/e1) + |z/a3|^(2/e1)) = 1`.

    q = R^T (p - centre) is a point in the superquadric's own frame; `rotation` R (3, 3) has the
    superquadric's x, y, z axes as columns in the input frame (`input_from_sq`). a_cm: half-sizes
    (cm) along those axes; e1: north-south exponent (along z; ~0 flat ends, 1 round), e2: east-west
    exponent (the x-y cross-section; ~0 square, 1 round). rms_cm: RMS radial residual of the fit.
    """

    a_cm: np.ndarray
    e1: float
    e2: float
    centre_cm: np.ndarray
    rotation: np.ndarray
    rms_cm: float = float("nan")

    def params(self) -> np.ndarray:
        """(11,) `a1, a2, a3, e1, e2, cx, cy, cz, rx, ry, rz`: cm, unitless, cm, rotation vector (rad)."""
        rv = Rotation.from_matrix(self.rotation).as_rotvec()
        return np.concatenate([self.a_cm, [self.e1, self.e2], self.centre_cm, rv]).astype(float)

    @classmethod
    def from_params(cls, params: np.ndarray) -> Superquadric:
        """Inverse of `params()`."""
        p = np.asarray(params, dtype=float).reshape(-1)
        if p.shape != (11,) or not np.all(np.isfinite(p)):
            raise MappingError(f"superquadric params are {p!r}, expected 11 finite numbers "
                               f"({', '.join(SUPERQUADRIC_FIELDS)})")
        if np.any(p[:3] <= 0) or np.any(p[3:5] <= 0):
            raise MappingError(f"superquadric sizes {p[:3]} and exponents {p[3:5]} must be > 0")
        return cls(p[:3].copy(), float(p[3]), float(p[4]), p[5:8].copy(),
                   Rotation.from_rotvec(p[8:11]).as_matrix())

    @property
    def volume_cm3(self) -> float:
        """Closed-form volume 2 a1 a2 a3 e1 e2 B(e1/2 + 1, e1) B(e2/2, e2/2) (Jaklic et al.)."""
        a1, a2, a3 = self.a_cm
        e1, e2 = self.e1, self.e2
        return float(2 * a1 * a2 * a3 * e1 * e2 * beta(e1 / 2 + 1, e1) * beta(e2 / 2, e2 / 2))

    def radial_distance(self, points: np.ndarray) -> np.ndarray:
        """(N,) signed radial distance (cm) of (N, 3) points to the surface: + outside, - inside."""
        return _radial_residual(self.params(), np.asarray(points, dtype=float))


def _log_inside_outside(q: np.ndarray, a: np.ndarray, e1: float, e2: float) -> np.ndarray:
    """log F of (N, 3) superquadric-frame points, computed in the log domain to avoid overflow."""
    r = np.maximum(np.abs(q) / a, 1e-12)
    lr = np.log(r)
    lxy = np.logaddexp((2.0 / e2) * lr[:, 0], (2.0 / e2) * lr[:, 1]) * (e2 / e1)
    return np.logaddexp(lxy, (2.0 / e1) * lr[:, 2])


def _radial_residual(params: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Signed distance along the ray from the centre: |q| (1 - F^(-e1/2)), cm."""
    a = params[:3]
    e1, e2 = params[3], params[4]
    rot = Rotation.from_rotvec(params[8:11]).as_matrix()
    q = (pts - params[5:8]) @ rot
    log_f = _log_inside_outside(q, a, e1, e2)
    norm = np.linalg.norm(q, axis=1)
    return norm * -np.expm1(-0.5 * e1 * log_f)


def fit_superquadric(
    points: np.ndarray,
    weights: np.ndarray | None = None,
    *,
    scale_cm: float = 0.5,
    init: Superquadric | None = None,
) -> Superquadric:
    """Robust least-squares superquadric through (N, 3) surface points (cm), N >= 11.

    Minimises the radial distance (cm) with a soft-L1 loss of scale `scale_cm` (about a cell), each
    residual weighted by sqrt(weight). Initialised from the central moments, trying each principal
    axis as the superquadric's z axis and a round, a cylindrical and a box start; the best wins.
    """
    pts = _as_points(points)
    if pts.shape[0] < 11:
        raise MappingError(f"superquadric fit got {pts.shape[0]} points, expected at least 11")
    w = _as_weights(weights, pts.shape[0])
    sw = np.sqrt(w / w.mean())
    centre, axes, _ = principal_axes(pts, w)
    starts: list[np.ndarray] = []
    if init is not None:
        starts.append(init.params())
    for z_axis in range(3):
        order = [i for i in range(3) if i != z_axis] + [z_axis]
        rot = axes[order].T  # columns: sq x, y, z
        if np.linalg.det(rot) < 0:
            rot[:, 0] = -rot[:, 0]
        q = (pts - centre) @ rot
        half = np.maximum(0.5 * (np.percentile(q, 99, axis=0) - np.percentile(q, 1, axis=0)),
                          scale_cm)
        c0 = centre + rot @ (0.5 * (np.percentile(q, 99, axis=0) + np.percentile(q, 1, axis=0)))
        rv = Rotation.from_matrix(rot).as_rotvec()
        for e1, e2 in ((1.0, 1.0), (0.3, 1.0), (0.3, 0.3)):
            starts.append(np.concatenate([half, [e1, e2], c0, rv]))
    span = float(np.ptp(pts, axis=0).max())
    lo = np.array([0.05 * scale_cm] * 3 + [E_MIN, E_MIN] + [-np.inf] * 3 + [-np.inf] * 3)
    hi = np.array([2.0 * span + scale_cm] * 3 + [E_MAX, E_MAX] + [np.inf] * 6)

    # coarse pass on a subsample from every start, then the two best refined on more points
    rng = np.random.default_rng(0)
    coarse = rng.choice(pts.shape[0], size=min(pts.shape[0], COARSE_POINTS), replace=False)
    fine = rng.choice(pts.shape[0], size=min(pts.shape[0], FINE_POINTS), replace=False)

    def solve(x0: np.ndarray, idx: np.ndarray, nfev: int) -> Any:
        p_sub, w_sub = pts[idx], sw[idx]

        def fun(x: np.ndarray) -> np.ndarray:
            # without caps explored, a longer superquadric fits the sides as well: penalise any
            # half-size beyond the data's reach along that axis (Solina's sqrt(a1 a2 a3) plays
            # this role for the algebraic distance)
            q = (p_sub - x[5:8]) @ Rotation.from_rotvec(x[8:11]).as_matrix()
            reach = np.abs(q).max(axis=0) + scale_cm
            over = np.maximum(x[:3] - reach, 0.0) * (math.sqrt(p_sub.shape[0]) / scale_cm)
            return np.concatenate([w_sub * _radial_residual(x, p_sub), over])

        x0 = np.clip(x0, lo + 1e-9, hi - 1e-9)
        try:
            return least_squares(fun, x0, bounds=(lo, hi), loss="soft_l1", f_scale=scale_cm,
                                 x_scale="jac", max_nfev=nfev)
        except ValueError:  # a start the solver cannot use; the others remain
            return None

    rough = [r for r in (solve(x0, coarse, 30) for x0 in starts) if r is not None]
    if not rough:
        raise MappingError("superquadric fit failed from every start")
    rough.sort(key=lambda r: r.cost)
    refined = [r for r in (solve(r.x, fine, 200) for r in rough[:2]) if r is not None]
    best = min(refined or rough[:1], key=lambda r: r.cost)
    x = best.x
    r = _radial_residual(x, pts)
    return Superquadric(x[:3].copy(), float(x[3]), float(x[4]), x[5:8].copy(),
                        Rotation.from_rotvec(x[8:11]).as_matrix(),
                        rms_cm=float(np.sqrt(np.average(r * r, weights=w))))


def primitive_name(sq: Superquadric, *, round_tol: float = 0.35, equal_tol: float = 0.15) -> str:
    """The nearest named primitive: sphere, ellipsoid, cylinder, box, cube, or superquadric.

    e near 1 is round, near 0 flat; sizes within `equal_tol` (relative) count as equal.
    """
    a1, a2, a3 = (float(v) for v in sq.a_cm)

    def same(u: float, v: float) -> bool:
        return abs(u - v) <= equal_tol * max(u, v)

    def near(e: float, target: float) -> bool:
        return abs(e - target) <= round_tol

    round1, round2 = near(sq.e1, 1.0), near(sq.e2, 1.0)
    flat1, flat2 = sq.e1 <= round_tol + E_MIN, sq.e2 <= round_tol + E_MIN
    if round1 and round2:
        return "sphere" if same(a1, a2) and same(a2, a3) and same(a1, a3) else "ellipsoid"
    if flat1 and round2:
        return "cylinder"
    if flat1 and flat2:
        return "cube" if same(a1, a2) and same(a2, a3) and same(a1, a3) else "box"
    return "superquadric"


def superquadric_mesh(params: np.ndarray | Superquadric, n: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """A closed triangle mesh of a superquadric: `(vertices (V, 3) cm, triangles (T, 3) int32)`.

    `n` rings of latitude (>= 3) and 2n meridians, plus two pole vertices; vertices are in the input
    frame of the fit (workspace frame for a map). `params` as `Superquadric.params()`.
    """
    sq = params if isinstance(params, Superquadric) else Superquadric.from_params(params)
    if n < 3:
        raise MappingError(f"superquadric mesh n is {n}, expected >= 3")

    def spow(v: np.ndarray, e: float) -> np.ndarray:
        return np.sign(v) * np.abs(v) ** e

    eta = np.linspace(-np.pi / 2, np.pi / 2, n + 2)[1:-1]
    omega = np.linspace(-np.pi, np.pi, 2 * n, endpoint=False)
    ce, se = spow(np.cos(eta), sq.e1), spow(np.sin(eta), sq.e1)
    cw, sw = spow(np.cos(omega), sq.e2), spow(np.sin(omega), sq.e2)
    a1, a2, a3 = sq.a_cm
    ring = np.stack([
        a1 * ce[:, None] * cw[None, :],
        a2 * ce[:, None] * sw[None, :],
        np.broadcast_to(a3 * se[:, None], (n, 2 * n)),
    ], axis=-1).reshape(-1, 3)
    local = np.vstack([ring, [[0.0, 0.0, -a3], [0.0, 0.0, a3]]])
    m = 2 * n
    south, north = n * m, n * m + 1
    tris: list[np.ndarray] = []
    j = np.arange(m)
    jn = (j + 1) % m
    for i in range(n - 1):
        a, b = i * m + j, i * m + jn
        c, d = (i + 1) * m + j, (i + 1) * m + jn
        tris.append(np.stack([a, b, d], axis=1))
        tris.append(np.stack([a, d, c], axis=1))
    tris.append(np.stack([np.full(m, south), jn, j], axis=1))
    top = (n - 1) * m
    tris.append(np.stack([np.full(m, north), top + j, top + jn], axis=1))
    vertices = local @ sq.rotation.T + sq.centre_cm
    return vertices, np.vstack(tris).astype(np.int32)


# ---------------------------------------------------------------------------------------------
# moments and stray removal


def _as_points(points: np.ndarray) -> np.ndarray:
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise MappingError(f"points have shape {p.shape}, expected (N, 3) cm")
    if not np.all(np.isfinite(p)):
        raise MappingError("points hold NaN or infinite coordinates, expected finite cm")
    return p


def _as_weights(weights: np.ndarray | None, n: int) -> np.ndarray:
    if weights is None:
        return np.ones(n)
    w = np.asarray(weights, dtype=float).reshape(-1)
    if w.shape != (n,) or not np.all(np.isfinite(w)) or np.any(w < 0) or (n and w.sum() <= 0):
        raise MappingError(f"weights have shape {w.shape}, expected ({n},) finite, >= 0, not all 0")
    return w


def principal_axes(points: np.ndarray, weights: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weighted central moments of (N, 3) points: `(centroid (3,), axes (3, 3), variances (3,))`.

    axes: one unit axis per row, by decreasing variance (eigenvalues of the covariance, i.e. of
    the second central moments / M000); each axis signed so its largest component is positive.
    """
    p = _as_points(points)
    if p.shape[0] == 0:
        raise MappingError("principal axes of no points")
    w = _as_weights(weights, p.shape[0])
    c = np.average(p, axis=0, weights=w)
    d = p - c
    cov = (d * w[:, None]).T @ d / w.sum()
    var, vec = np.linalg.eigh(cov)
    order = np.argsort(var)[::-1]
    axes = vec[:, order].T
    return c, _sign_axes(axes), var[order]


def _sign_axes(axes: np.ndarray) -> np.ndarray:
    out = axes.copy()
    for i in range(3):
        if out[i, np.argmax(np.abs(out[i]))] < 0:
            out[i] = -out[i]
    return out


def cluster_cells(points: np.ndarray, weights: np.ndarray, link_cm: float, min_neighbours: int = 3,
                  keep_fraction: float = 0.05, density_factor: float = 2.0) -> np.ndarray:
    """Keep mask (N,) of the object's cells among (N, 3) occupied cell centres (cm).

    A density test, then a tolerant linking (DBSCAN-like): a cell is a core cell when its
    `min_neighbours`-th nearest other cell lies within `link` = max(`link_cm`, `density_factor` x
    the median of that distance over all cells), so the tolerance follows how scattered the map is
    (the seed's model leaves most surface cells empty). Core cells within `link` of each other form
    clusters; a non-core cell is kept when a core cell lies within `link` and it has a second
    neighbour there too, so the isolated trail of the reach is dropped while the sparse rim of the
    object stays. Clusters are ranked by evidence (sum of `weights`); every cluster holding at
    least `keep_fraction` of the best one's evidence is kept (an object mapped in patches keeps
    its patches; a far island of strays does not).
    """
    p = _as_points(points)
    n = p.shape[0]
    if n == 0:
        return np.zeros(0, dtype=bool)
    w = _as_weights(weights, n)
    k = int(min_neighbours)
    if n <= k:
        return np.ones(n, dtype=bool)
    tree = cKDTree(p)
    dist, _ = tree.query(p, k + 1)
    d_k = dist[:, k]
    link = max(float(link_cm), density_factor * float(np.median(d_k)))
    core = d_k <= link
    pairs = tree.query_pairs(link, output_type="ndarray")
    if not core.any() or pairs.size == 0:
        return np.ones(n, dtype=bool)
    cc = pairs[core[pairs[:, 0]] & core[pairs[:, 1]]]
    graph = coo_matrix((np.ones(len(cc)), (cc[:, 0], cc[:, 1])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    labels = np.where(core, labels, -1)
    # border cells: non-core cells with a core neighbour and at least two neighbours in all
    deg = np.bincount(pairs.reshape(-1), minlength=n)
    for a_col, b_col in ((0, 1), (1, 0)):
        a, b = pairs[:, a_col], pairs[:, b_col]
        sel = ~core[a] & core[b] & (deg[a] >= 2)
        labels[a[sel]] = labels[b[sel]]
    valid = labels >= 0
    if not valid.any():
        return np.ones(n, dtype=bool)
    evidence = np.bincount(labels[valid], weights=w[valid])
    keep_labels = np.flatnonzero(evidence >= keep_fraction * evidence.max())
    return np.isin(labels, keep_labels) & valid


def robust_span(values: np.ndarray, weights: np.ndarray | None = None, *, trim: float = 0.0,
                gap_cm: float = math.inf, max_trim: float = 0.03) -> float:
    """Span of (N,) projected cell positions (cm) without the strays at either end.

    First the weighted `trim` quantile is cut at each end (strays carry little evidence), then,
    from each end, the outermost `max_trim` fraction of the values left is searched for gaps wider
    than `gap_cm` and everything beyond the innermost such gap is cut: a stray hovering off the
    surface leaves such a gap; the sparse top of a bottle, contiguous with its neck, does not.
    """
    order = np.argsort(np.asarray(values, dtype=float).reshape(-1))
    v = np.asarray(values, dtype=float).reshape(-1)[order]
    if v.size == 0:
        return math.nan
    if trim > 0:
        w = np.ones(v.size) if weights is None else np.asarray(weights, dtype=float)[order]
        cw = np.cumsum(w) / w.sum()
        lo = min(int(np.searchsorted(cw, trim)), v.size - 1)
        hi = max(min(int(np.searchsorted(cw, 1.0 - trim)), v.size - 1), lo)
        v = v[lo:hi + 1]
    k = min(v.size - 1, max(1, math.ceil(max_trim * v.size)))
    lo_i, hi_i = 0, v.size - 1
    gaps = np.diff(v)
    low = np.flatnonzero(gaps[:k] > gap_cm)  # gap i lies between v[i] and v[i + 1]
    if low.size:
        lo_i = int(low[-1]) + 1
    high = np.flatnonzero(gaps[v.size - 1 - k:] > gap_cm)
    if high.size:
        hi_i = v.size - 1 - k + int(high[0])
    return float(v[hi_i] - v[lo_i])


# ---------------------------------------------------------------------------------------------
# the report


@dataclass(frozen=True)
class ShapeReport:
    """Measured attributes of the explored object (cm, frame of the input).

    occupied_cells: cells given; removed_cells: dropped as strays; kept_cm (K, 3) and kept_weight (K,):
    the cells measured. centroid_cm (3,): evidence-weighted centroid of the kept cells.
    principal_axes (3, 3): one unit axis per row, in the order of extent_cm (3,), largest first:
    the central-moment axes with extent_method "span", the superquadric's own axes (which the
    moments initialised) with "superquadric". height_cm: along the tracker vertical (-Z);
    max_diameter_cm: the largest width across the vertical; volume_cm3: of the superquadric when
    fit_accepted, else of the convex hull of the kept cells. superquadric: the fit (None with too
    few cells); primitive: its nearest named shape; notes: why the fit was not used, if it was not.
    """

    occupied_cells: int
    removed_cells: int
    kept_cm: np.ndarray
    kept_weight: np.ndarray
    centroid_cm: np.ndarray
    principal_axes: np.ndarray
    extent_cm: np.ndarray
    height_cm: float
    max_diameter_cm: float
    volume_cm3: float
    superquadric: Superquadric | None
    primitive: str
    extent_method: str = "span"
    fit_accepted: bool = False
    notes: tuple[str, ...] = field(default_factory=tuple)

    def to_npz_fields(self) -> dict[str, np.ndarray]:
        """Arrays for the npz export; `superquadric` (11,) is `SUPERQUADRIC_FIELDS` (NaN without a fit)."""
        sq = self.superquadric.params() if self.superquadric is not None else np.full(11, np.nan)
        return {
            "extent_cm": np.asarray(self.extent_cm, dtype=float),
            "principal_axes": np.asarray(self.principal_axes, dtype=float),
            "removed_cells": np.asarray(self.removed_cells, dtype=np.int64),
            "superquadric": sq,
            "height_cm": np.asarray(self.height_cm, dtype=float),
            "max_diameter_cm": np.asarray(self.max_diameter_cm, dtype=float),
            "volume_cm3": np.asarray(self.volume_cm3, dtype=float),
            "primitive": np.asarray(self.primitive),
            "shape_centroid_cm": np.asarray(self.centroid_cm, dtype=float),
        }

    def summary_lines(self) -> list[str]:
        """Short human-readable lines for the `map` / session summary."""
        e = ", ".join(f"{v:.1f}" for v in self.extent_cm)
        lines = [
            f"shape: {self.primitive}; extents {e} cm (largest first); "
            f"height {self.height_cm:.1f} cm, largest diameter {self.max_diameter_cm:.1f} cm, "
            f"volume {self.volume_cm3:.0f} cm^3",
            f"stray cells removed: {self.removed_cells} of {self.occupied_cells} occupied",
        ]
        if self.superquadric is not None:
            sq = self.superquadric
            a = ", ".join(f"{v:.2f}" for v in sq.a_cm)
            lines.append(f"superquadric: a = ({a}) cm, e1 = {sq.e1:.2f}, e2 = {sq.e2:.2f}, "
                         f"rms {sq.rms_cm:.2f} cm")
        lines.extend(self.notes)
        return lines


def _cells_of(source: Any, weights: np.ndarray | None, cell_cm: float | None
              ) -> tuple[np.ndarray, np.ndarray, float]:
    """(centres (M, 3) cm, weights (M,), cell_cm) from a map or from arrays."""
    if hasattr(source, "occupied_ijk") and hasattr(source, "spec"):
        spec = source.spec
        centres = spec.cell_centres_ws(source.occupied_ijk())
        if weights is None:
            lq = np.asarray(source.logodds_q).reshape(-1)
            w = lq[source.occupied_flat()].astype(float) if hasattr(source, "occupied_flat") else \
                np.ones(centres.shape[0])
        else:
            w = _as_weights(weights, centres.shape[0])
        return centres, np.maximum(w, 0.0) + 1e-12, float(spec.cell_cm)
    pts = _as_points(source)
    if cell_cm is None or not cell_cm > 0:
        raise MappingError(f"cell_cm is {cell_cm}, expected > 0 with an array of cell centres")
    return pts, _as_weights(weights, pts.shape[0]) + 1e-12, float(cell_cm)


def measure(
    source: Any,
    *,
    weights: np.ndarray | None = None,
    cell_cm: float | None = None,
    link_cells: float = 4.0,
    min_neighbours: int = 3,
    keep_fraction: float = 0.05,
    density_factor: float = 2.5,
    extent_method: str = "auto",
    trim: float = 0.0,
    gap_cells: float = 4.0,
    max_trim: float = 0.03,
    up: tuple[float, float, float] = UP_TRACKER,
    fit: bool = True,
) -> ShapeReport:
    """Measure the object in a map (`ProbabilisticMap`) or in (M, 3) cell centres (cm, with `cell_cm`).

    Steps: (1) drop stray cells (`cluster_cells`, links of at least `link_cells` cells); (2) the
    central moments of the kept cells weighted by evidence (log-odds for a map) give the principal
    axes; (3) a robust superquadric fit initialised from them; it is *accepted* when at most
    `MAX_OUTLIER_FRACTION` of the cells lie off it (|radial residual| > max(3 robust sigma, 2 cells))
    and it reaches nowhere more than a cell beyond the cells (the bottle's neck makes a
    superquadric overshoot); the cells off an accepted fit are strays too (the reach's last,
    slow approach leaves a dense trail no density test can tell from the surface);
    (4) extents: `extent_method` "superquadric" = the accepted fit's 2a along its own axes (which
    then become `principal_axes`), "span" = `robust_span` (the weighted `trim` quantile, then gaps
    over `gap_cells` cells, at most `max_trim` of the cells per end, cut) along the moment axes,
    "auto" = the first when the fit is accepted, else the second; height along `up` and the
    largest width across it the same way; volume from the accepted fit, else the convex hull.
    """
    if extent_method not in ("auto", "span", "superquadric"):
        raise MappingError(f"extent_method is {extent_method!r}, expected auto, span or superquadric")
    pts, w, cell = _cells_of(source, weights, cell_cm)
    m = pts.shape[0]
    if m == 0:
        nan3 = np.full(3, np.nan)
        return ShapeReport(0, 0, np.zeros((0, 3)), np.zeros(0), nan3, np.full((3, 3), np.nan),
                           nan3, math.nan, math.nan, math.nan, None, "none", "none",
                           notes=("no occupied cells to measure",))
    keep = cluster_cells(pts, w, link_cells * cell, min_neighbours, keep_fraction, density_factor)
    if keep.sum() < 4:  # too little structure to judge strays: measure everything
        keep = np.ones(m, dtype=bool)
    notes: list[str] = []
    sq: Superquadric | None = None
    accepted = False
    if fit and keep.sum() >= 11:
        kp, kw = pts[keep], w[keep]
        sq = fit_superquadric(kp, kw, scale_cm=cell)
        r = np.abs(sq.radial_distance(kp))
        sigma = 1.4826 * float(np.median(r))
        off = r > max(3.0 * sigma, 2.0 * cell)
        reach = _overshoot_cm(sq, kp)
        accepted = bool(off.mean() <= MAX_OUTLIER_FRACTION and reach <= cell)
        if accepted and off.any():
            idx = np.flatnonzero(keep)
            keep[idx[off]] = False
            sq = fit_superquadric(pts[keep], w[keep], scale_cm=cell, init=sq)
        if not accepted:
            notes.append(f"superquadric not used for sizes: {off.mean():.0%} of cells off it, "
                         f"reaches {reach:.1f} cm beyond them")
    elif fit:
        notes.append(f"superquadric not fitted: {int(keep.sum())} cells, expected at least 11")
    kp, kw = pts[keep], w[keep]
    centroid, axes, _ = principal_axes(kp, kw)
    up_v = np.asarray(up, dtype=float)
    up_v = up_v / np.linalg.norm(up_v)
    use_sq = sq is not None and (extent_method == "superquadric" or
                                 (extent_method == "auto" and accepted))
    if use_sq:
        assert sq is not None
        verts, _ = superquadric_mesh(sq, 32)
        axes = _sign_axes(sq.rotation.T.copy())
        ext = 2.0 * np.asarray(sq.a_cm, dtype=float)
        height = float(np.ptp(verts @ up_v))
        diam = float(max(np.ptp(verts @ d) for d in _across(up_v)))
    else:
        gap = gap_cells * cell
        def span(d: np.ndarray) -> float:
            return robust_span(kp @ d, kw, trim=trim, gap_cm=gap, max_trim=max_trim)

        ext = np.array([span(a) for a in axes])
        height = span(up_v)
        diam = max(span(d) for d in _across(up_v))
    order = np.argsort(ext, kind="stable")[::-1]
    volume = sq.volume_cm3 if (sq is not None and accepted) else _hull_volume(kp)
    return ShapeReport(
        occupied_cells=m,
        removed_cells=int(m - keep.sum()),
        kept_cm=kp,
        kept_weight=kw,
        centroid_cm=centroid,
        principal_axes=axes[order],
        extent_cm=ext[order],
        height_cm=height,
        max_diameter_cm=diam,
        volume_cm3=volume,
        superquadric=sq,
        primitive=primitive_name(sq) if sq is not None else "unknown",
        extent_method="superquadric" if use_sq else "span",
        fit_accepted=accepted,
        notes=tuple(notes),
    )


def _overshoot_cm(sq: Superquadric, points: np.ndarray) -> float:
    """How far (cm) the superquadric reaches beyond `points` along its own axes (max of 6 sides)."""
    q = (points - sq.centre_cm) @ sq.rotation
    hi = sq.a_cm - q.max(axis=0)
    lo = sq.a_cm + q.min(axis=0)
    return float(max(hi.max(), lo.max()))


def _across(up: np.ndarray, n_dir: int = 90) -> np.ndarray:
    """(n_dir, 3) unit directions perpendicular to `up`, half a turn apart evenly."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(up, helper)
    u /= np.linalg.norm(u)
    v = np.cross(up, u)
    ang = np.linspace(0.0, np.pi, n_dir, endpoint=False)
    return np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * v


def _hull_volume(points: np.ndarray) -> float:
    try:
        return float(ConvexHull(points).volume)
    except (QhullError, ValueError):
        return 0.0
