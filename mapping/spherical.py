"""The object-centred spherical view of a map: probability resampled on an (r, theta, phi) grid,
its outer surface as a radius function r(theta, phi) (the "spherical shell"), and that as a mesh.

Conventions (object frame = workspace axes, origin at the centroid; tracker +Z points down):
theta in [0, pi] is the polar angle from the +Z axis (theta = 0 points down, towards the table),
phi in [0, 2 pi) the azimuth from +X towards +Y. A direction is
(sin theta cos phi, sin theta sin phi, cos theta). Angles are cell-centred: theta_k = (k + 0.5) pi /
n_theta, phi_m = (m + 0.5) 2 pi / n_phi, so no sample sits on a pole.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mapping.errors import MappingError
from mapping.grid import GridSpec, ProbabilisticMap, probability_from_q

DEFAULT_N_THETA = 36  # 5 degree steps
DEFAULT_N_PHI = 72


@dataclass(frozen=True)
class SphericalGrid:
    """values (n_r, n_theta, n_phi) float64 probability at r_cm (n_r,), theta (n_theta,), phi (n_phi,)."""

    values: np.ndarray
    r_cm: np.ndarray
    theta: np.ndarray
    phi: np.ndarray
    centroid_ws_cm: np.ndarray


def angles(n_theta: int = DEFAULT_N_THETA, n_phi: int = DEFAULT_N_PHI) -> tuple[np.ndarray, np.ndarray]:
    """Cell-centred (theta (n_theta,), phi (n_phi,)) in radians."""
    if n_theta < 2 or n_phi < 3:
        raise MappingError(f"spherical grid is {n_theta} x {n_phi} angles, expected >= 2 x 3")
    theta = (np.arange(n_theta) + 0.5) * (math.pi / n_theta)
    phi = (np.arange(n_phi) + 0.5) * (2.0 * math.pi / n_phi)
    return theta, phi


def directions(theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """(n_theta, n_phi, 3) unit vectors for the angle grids."""
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    return np.stack(np.broadcast_arrays(st * np.cos(phi)[None, :], st * np.sin(phi)[None, :], ct), axis=-1)


def spherical_grid(
    probability: np.ndarray,
    spec: GridSpec,
    centroid_ws_cm: np.ndarray,
    n_r: int | None = None,
    n_theta: int = DEFAULT_N_THETA,
    n_phi: int = DEFAULT_N_PHI,
    *,
    order: int = 0,
) -> SphericalGrid:
    """Resample `probability` (n, n, n) around `centroid_ws_cm` (3,) workspace cm.

    Radii run from 0 in steps of half a cell (unless `n_r` is given) out to the farthest workspace
    corner, so a ray cannot step over a cell. Outside the workspace the prior 0.5 is used.
    order 0 (nearest, the default) gives each point exactly its containing cell's probability, so
    a ray "hits" wherever it crosses an occupied cell; order 1 (trilinear) is smoother on dense maps
    but misses isolated cells.
    """
    prob = np.asarray(probability, dtype=np.float64)
    if prob.shape != spec.shape:
        raise MappingError(f"probability has shape {prob.shape}, expected {spec.shape}")
    c = np.asarray(centroid_ws_cm, dtype=np.float64).reshape(3)
    if not np.isfinite(c).all():
        raise MappingError(f"centroid is {c.tolist()}, expected finite numbers")
    # scipy.ndimage for the dense resampling only: nothing else here (the coverage estimate uses the
    # angles and directions) needs it
    from scipy.ndimage import map_coordinates

    r, theta, phi, coords = _sample_coords(spec, c, n_r, n_theta, n_phi)
    n_r = r.size
    values = map_coordinates(prob, coords, order=order, mode="constant", cval=0.5, prefilter=False)
    return SphericalGrid(values.reshape(n_r, n_theta, n_phi), r, theta, phi, c)


def spherical_grid_of_map(
    pmap: ProbabilisticMap,
    centroid_ws_cm: np.ndarray,
    n_r: int | None = None,
    n_theta: int = DEFAULT_N_THETA,
    n_phi: int = DEFAULT_N_PHI,
) -> SphericalGrid:
    """`spherical_grid(pmap.probability(), ...)` with order 0, without the dense probability grid.

    Each point looks up its nearest cell's log-odds (the rounding map_coordinates uses for order 0:
    floor(coordinate + 0.5), cval outside the cell centres' span), so the values are the same bits
    while memory follows the points, a few radii at a time, not the grid (a 1000^3 grid has 8 GB of
    float64 probability).
    """
    spec = pmap.spec
    c = np.asarray(centroid_ws_cm, dtype=np.float64).reshape(3)
    if not np.isfinite(c).all():
        raise MappingError(f"centroid is {c.tolist()}, expected finite numbers")
    r, theta, phi = _radii_and_angles(spec, c, n_r, n_theta, n_phi)
    d = directions(theta, phi).reshape(-1, 3)  # (T*P, 3)
    lq = pmap.logodds_q.reshape(-1)
    values = np.full((r.size, d.shape[0]), 0.5)
    step = max(1, (1 << 18) // d.shape[0])  # radii per chunk: ~256 k points
    for r0 in range(0, r.size, step):
        rr = r[r0 : r0 + step]
        # cell centre i sits at index coordinate i: coordinate = p / cell - 0.5
        coords = (c + rr[:, None, None] * d[None]) / spec.cell_cm - 0.5  # (r, T*P, 3)
        inside = ((coords >= 0.0) & (coords <= spec.n - 1.0)).all(axis=-1)
        idx = np.floor(coords[inside] + 0.5).astype(np.int64)
        flat = (idx[:, 0] * spec.n + idx[:, 1]) * spec.n + idx[:, 2]
        values[r0 : r0 + step][inside] = probability_from_q(lq[flat])
    return SphericalGrid(values.reshape(r.size, theta.size, phi.size), r, theta, phi, c)


def _radii_and_angles(
    spec: GridSpec, c: np.ndarray, n_r: int | None, n_theta: int, n_phi: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(r (R,), theta, phi) of the spherical sample points: half-cell radius steps out to the
    farthest workspace corner unless `n_r` is given."""
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)]) * spec.side_cm
    r_max = float(np.linalg.norm(corners - c, axis=1).max())
    dr = spec.cell_cm / 2.0
    if n_r is None:
        n_r = math.ceil(r_max / dr) + 1
    if n_r < 2:
        raise MappingError(f"spherical grid n_r is {n_r}, expected >= 2")
    theta, phi = angles(n_theta, n_phi)
    return np.arange(n_r, dtype=np.float64) * dr, theta, phi


def _sample_coords(
    spec: GridSpec, c: np.ndarray, n_r: int | None, n_theta: int, n_phi: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(r (R,), theta, phi, index coordinates (3, R*T*P)) of the spherical sample points."""
    r, theta, phi = _radii_and_angles(spec, c, n_r, n_theta, n_phi)
    d = directions(theta, phi)  # (T, P, 3)
    pts = c + r[:, None, None, None] * d[None]  # (R, T, P, 3) workspace cm
    # cell centre i sits at index coordinate i: coordinate = p / cell - 0.5
    coords = (pts.reshape(-1, 3).T / spec.cell_cm) - 0.5
    return r, theta, phi, coords


def shell_radius_of_map(
    pmap: ProbabilisticMap,
    centroid_ws_cm: np.ndarray,
    threshold: float | None = None,
    n_theta: int = DEFAULT_N_THETA,
    n_phi: int = DEFAULT_N_PHI,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`shell_radius(pmap.probability(), pmap.spec, ...)` (order 0) without a dense grid."""
    c = np.asarray(centroid_ws_cm, dtype=np.float64).reshape(3)
    theta, phi = angles(n_theta, n_phi)
    if not np.isfinite(c).all():
        return np.full((n_theta, n_phi), np.nan), theta, phi
    thr = pmap.threshold if threshold is None else float(threshold)
    grid = spherical_grid_of_map(pmap, c, None, n_theta, n_phi)
    return shell_from_grid(grid, thr), grid.theta, grid.phi


def shell_from_grid(grid: SphericalGrid, threshold: float) -> np.ndarray:
    """(n_theta, n_phi) outermost radius (cm) where values >= threshold; NaN where none."""
    hit = grid.values >= threshold  # (R, T, P)
    any_hit = hit.any(axis=0)
    last = grid.r_cm.size - 1 - np.argmax(hit[::-1], axis=0)
    radius = grid.r_cm[last]
    return np.where(any_hit, radius, np.nan)


def shell_radius(
    probability: np.ndarray,
    spec: GridSpec,
    centroid_ws_cm: np.ndarray,
    threshold: float = 0.7,
    n_theta: int = DEFAULT_N_THETA,
    n_phi: int = DEFAULT_N_PHI,
    n_r: int | None = None,
    *,
    order: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The spherical shell: (radius_cm (n_theta, n_phi), theta (n_theta,), phi (n_phi,)).

    radius is the outermost r where the resampled probability >= threshold along each direction
    from the centroid, NaN where no direction hits an occupied cell (all NaN when the centroid is
    NaN, i.e. nothing is occupied).
    """
    c = np.asarray(centroid_ws_cm, dtype=np.float64).reshape(3)
    theta, phi = angles(n_theta, n_phi)
    if not np.isfinite(c).all():
        return np.full((n_theta, n_phi), np.nan), theta, phi
    grid = spherical_grid(probability, spec, c, n_r, n_theta, n_phi, order=order)
    return shell_from_grid(grid, threshold), grid.theta, grid.phi


def shell_mesh(radius: np.ndarray, theta: np.ndarray, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) float32 cm object frame, triangles (T, 3) uint32) of the shell r(theta, phi).

    One vertex per finite radius; quads between neighbouring angles (phi wraps around) become two
    triangles when all their corners are finite; each pole is closed by a fan from a vertex at the
    mean radius of the ring next to it. Ready for `rr.Mesh3D(vertex_positions=..., triangle_indices=...)`.
    """
    rad = np.asarray(radius, dtype=np.float64)
    nt, npf = theta.size, phi.size
    if rad.shape != (nt, npf):
        raise MappingError(f"radius has shape {rad.shape}, expected ({nt}, {npf})")
    ok = np.isfinite(rad)
    d = directions(theta, phi)
    verts = [(d * np.where(ok, rad, 0.0)[..., None])[ok]]
    index = np.full((nt, npf), -1, dtype=np.int64)
    index[ok] = np.arange(int(ok.sum()))
    nv = int(ok.sum())
    a = index[:-1, :]
    b = index[:-1, np.r_[1:npf, 0]]
    c = index[1:, :]
    e = index[1:, np.r_[1:npf, 0]]
    tris = []
    for t in (np.stack([a, c, b], -1), np.stack([b, c, e], -1)):
        t = t.reshape(-1, 3)
        tris.append(t[(t >= 0).all(axis=1)])
    for ring, z_sign in ((0, 1.0), (nt - 1, -1.0)):
        ring_ok = ok[ring]
        if ring_ok.sum() < 2:
            continue
        verts.append(np.array([[0.0, 0.0, z_sign * float(rad[ring][ring_ok].mean())]]))
        pole = nv
        nv += 1
        i0 = index[ring]
        i1 = index[ring, np.r_[1:npf, 0]]
        fan = (
            np.stack([np.full(npf, pole), i0, i1], -1)
            if ring == 0
            else np.stack([np.full(npf, pole), i1, i0], -1)
        )
        tris.append(fan[(fan >= 0).all(axis=1)])
    vertices = np.concatenate(verts).astype(np.float32)
    triangles = np.concatenate(tris).astype(np.uint32) if tris else np.empty((0, 3), np.uint32)
    return vertices, triangles
