"""How much of the object has been touched, and where to touch next: estimated from the contacts alone.

The object's surface is estimated as a radius function r(theta, phi) about a centre (the object-
centred sphere of `mapping.spherical`): where contacts fall in a direction, r is their mean distance;
elsewhere it is filled in smoothly from the explored directions around it. The estimated share
explored is the share of that surface's area lying within `touch_cm` of a contact, counting only the
part a fingertip can reach (not the face on the table). The largest unexplored region gives the
suggestion: a direction from the centre and a hint in plain words ("the top, facing -Y").

No ground truth is used. Pure numpy/scipy. Points are (N, 3) float cm in the tracker frame (or any
frame whose `up` is given: the direction away from the table); angles follow `mapping.spherical`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import ConvexHull, QhullError, cKDTree

from mapping.contacts import kept_mask
from mapping.errors import MappingError
from mapping.spherical import angles, directions

#: Tracker "up", away from the table (the Liberty's +Z points down).
UP_TRACKER: tuple[float, float, float] = (0.0, 0.0, -1.0)
#: A point of the surface counts as explored within this distance (cm) of a contact (the truth that
#: `graspmap evaluate` compares with uses the same distance on the true surface).
TOUCH_CM = 1.0
#: Angular grid of the estimate (3.75 degree bins: under 1 cm at 15 cm from the centre).
N_THETA = 48
N_PHI = 96
#: A fingertip is modelled as a ball of this radius (cm) touching the surface from outside; where
#: that ball would have to go below the table the surface counts as out of reach (it is not counted
#: at all: a ball's underside resting on the table is not "unexplored").
FINGER_RADIUS_CM = 1.0
#: The table is at the contact this far up from the lowest (rank, or share of all contacts), so that
#: a few noisy samples do not lower it.
FLOOR_RANK = 5
FLOOR_SHARE = 0.003
#: Iterations of the smooth fill of r over unexplored directions.
FILL_ITERATIONS = 400
#: Unexplored bins farther than HULL_FROM_CM from a measured bin blend towards the convex hull's
#: radius, reaching it HULL_BLEND_CM farther on.
HULL_FROM_CM = 1.5
HULL_BLEND_CM = 2.0
HULL_MARGIN_CM = 1.0
#: Directions x hull faces handled at once by `hull_radius` (1.6 MB of float64 per temporary).
HULL_CHUNK_ELEMENTS = 1 << 18
#: The suggestion aims at the direction with the most unexplored area within this angle.
AIM_CAP_DEG = 25.0
#: Fewest contacts (after the stray filter) for an estimate.
MIN_CONTACTS = 20
#: Unexplored regions smaller than this share of the estimated surface are not suggested.
MIN_REGION_SHARE = 0.01


@dataclass(frozen=True)
class Suggestion:
    """Where to touch next: the largest unexplored region.

    direction: (3,) unit vector from the estimate's centre; target_cm (3,): the estimated surface
    point there (frame of the contacts); area_cm2 and share: the region's estimated area and its
    share of the reachable surface; hint: plain words, e.g. "the top, facing -Y".
    """

    direction: np.ndarray
    target_cm: np.ndarray
    area_cm2: float
    share: float
    hint: str


@dataclass(frozen=True)
class CoverageEstimate:
    """The estimate on the (theta, phi) grid (each array (n_theta, n_phi) unless said).

    coverage: estimated share (0-1) of the reachable surface within `touch_cm` of a contact.
    centre_cm (3,): the centre of the sphere; radius_cm: the estimated surface's distance from it
    (measured where `measured`, filled elsewhere); area_cm2: the surface area of each bin;
    explored: within touch of a contact; reachable: counted at all (not under the object, on the
    table); floor_cm: the table's height along `up` (the contacts' frame, cm).
    """

    coverage: float
    centre_cm: np.ndarray
    theta: np.ndarray
    phi: np.ndarray
    radius_cm: np.ndarray
    area_cm2: np.ndarray
    measured: np.ndarray
    explored: np.ndarray
    reachable: np.ndarray
    floor_cm: float
    up: np.ndarray
    contacts: int
    suggestion: Suggestion | None

    @property
    def surface_cm2(self) -> float:
        """Estimated reachable surface area, cm^2."""
        return float(self.area_cm2[self.reachable].sum())

    def points_cm(self) -> np.ndarray:
        """(n_theta, n_phi, 3) the estimated surface point of each bin (frame of the contacts)."""
        return self.centre_cm + self.radius_cm[..., None] * directions(self.theta, self.phi)


def floor_height(heights_cm: np.ndarray) -> float:
    """The table's height from contact heights (N,) along up: the lowest but a few."""
    h = np.sort(np.asarray(heights_cm, dtype=np.float64).reshape(-1))
    if h.size == 0:
        return math.nan
    return float(h[min(h.size - 1, max(FLOOR_RANK, int(FLOOR_SHARE * h.size)))])


def _unit(v: np.ndarray | tuple[float, float, float]) -> np.ndarray:
    u = np.asarray(v, dtype=np.float64).reshape(3)
    n = float(np.linalg.norm(u))
    if not (n > 0 and math.isfinite(n)):
        raise MappingError(f"direction {u.tolist()} has no length, expected a non-zero vector")
    return u / n


def _fill(r: np.ndarray, known: np.ndarray, iterations: int = FILL_ITERATIONS) -> np.ndarray:
    """r with the unknown bins filled by a smooth (harmonic) interpolation of the known ones: each
    step sets every unknown bin to the mean of its four neighbours in the previous step (phi wraps,
    a pole row sees its own row half a turn round: the bin across the pole)."""
    n_theta, n_phi = r.shape
    idx = np.arange(n_theta * n_phi).reshape(n_theta, n_phi)
    half = np.roll(np.arange(n_phi), n_phi // 2)
    # the four neighbours of every unknown bin (flat indices), summed in this order below
    above = np.vstack([idx[:1, half], idx[:-1]])
    below = np.vstack([idx[1:], idx[-1:, half]])
    unknown = np.flatnonzero(~known.ravel())
    nb = [m.ravel()[unknown] for m in (above, below, np.roll(idx, 1, axis=1), np.roll(idx, -1, axis=1))]
    out = np.where(known, r, np.mean(r[known])).ravel()
    for _ in range(iterations):  # every mean from the previous step's values (gathered first)
        out[unknown] = 0.25 * (out[nb[0]] + out[nb[1]] + out[nb[2]] + out[nb[3]])
    return out.reshape(n_theta, n_phi)


def hull_radius(points: np.ndarray, centre: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Distance (...,) from `centre` (3,) along unit `dirs` (..., 3) to the boundary of the convex hull
    of `points` (N, 3) (NaN where the hull cannot be built: too few or flat points)."""
    try:
        hull = ConvexHull(points)
    except (QhullError, ValueError):
        return np.full(dirs.shape[:-1], np.nan)
    n, b = hull.equations[:, :3], hull.equations[:, 3]  # n . x + b <= 0 inside
    d = dirs.reshape(-1, 3)
    gap = -(n @ centre + b)  # (F,) >= 0 for a centre inside
    out = np.empty(d.shape[0])
    # a few hundred directions at a time: each (rows, F) temporary stays small (a whole grid's
    # would be tens of MB, fresh pages for every call)
    step = max(1, HULL_CHUNK_ELEMENTS // max(1, n.shape[0]))
    for lo in range(0, d.shape[0], step):
        rate = d[lo : lo + step] @ n.T  # (rows, F)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(rate > 1e-12, gap[None, :] / rate, np.inf)
        out[lo : lo + step] = t.min(axis=1)
    out[~np.isfinite(out)] = np.nan
    return out.reshape(dirs.shape[:-1])


def _bins_from_measured(measured: np.ndarray) -> np.ndarray:
    """(T, P) Euclidean distance in bins from each bin to the nearest measured bin (phi wraps; inf
    with none measured). Exact: the nearest measured row in each column, then across the columns."""
    n_theta, n_phi = measured.shape
    rows = np.arange(n_theta, dtype=np.float64)
    along = np.abs(rows[:, None] - rows[None, :])  # (T, T) rows apart
    # (P, T, T) -> (T, P): rows to the nearest measured bin of the same column
    g = np.where(measured.T[:, None, :], along[None], np.inf).min(axis=2).T
    cols = np.arange(n_phi)
    apart = np.abs(cols[:, None] - cols[None, :])
    apart = np.minimum(apart, n_phi - apart).astype(np.float64)  # (P, P) columns apart, wrapping
    return np.sqrt((g[:, None, :] ** 2 + apart[None] ** 2).min(axis=2))


def _radius(
    r_measured: np.ndarray, measured: np.ndarray, points: np.ndarray, centre: np.ndarray, dirs: np.ndarray
) -> np.ndarray:
    """The estimated surface radius (T, P): measured where contacts are; a smooth fill across small
    gaps between strokes; the convex hull of the contacts across large unexplored areas (a fill
    there would sag inside the object), blended over `HULL_BLEND_CM`."""
    fill = _fill(r_measured, measured)
    hull = hull_radius(points, centre, dirs)
    if not np.isfinite(hull).all():
        return fill
    # distance to the nearest measured bin, in cm on the filled surface (a bin spans r * pi / n_theta)
    gap_cm = _bins_from_measured(measured) * fill * (math.pi / measured.shape[0])
    w = np.clip((gap_cm - HULL_FROM_CM) / HULL_BLEND_CM, 0.0, 1.0)
    # the object goes on past its outermost contacts: far from them, expect its surface a little
    # beyond their hull rather than on it (so a hull's rim never counts as touched)
    return np.where(measured, r_measured, (1.0 - w) * fill + w * (hull + HULL_MARGIN_CM))


def _bin_areas(r: np.ndarray, theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Surface area (cm^2) of each bin of the radial surface r(theta, phi): r |grad| sin(theta) dtheta
    dphi with the slope factor (capped, so that a jump in r between bins counts as a steep wall and
    not as an infinite one)."""
    d_theta = math.pi / theta.size
    d_phi = 2.0 * math.pi / phi.size
    r_t = np.gradient(r, d_theta, axis=0)
    r_p = (np.roll(r, -1, axis=1) - np.roll(r, 1, axis=1)) / (2.0 * d_phi)
    st = np.sin(theta)[:, None]
    slope = np.sqrt(1.0 + (r_t**2 + (r_p / st) ** 2) / np.maximum(r, 1e-6) ** 2)
    return r * r * np.minimum(slope, 4.0) * st * d_theta * d_phi


def _normals(points: np.ndarray) -> np.ndarray:
    """(T, P, 3) unit normals of the grid of surface points (T, P, 3), pointing away from the centre
    on a star-shaped surface (cross product of the theta and phi tangents)."""
    n_phi = points.shape[1]
    half = np.roll(np.arange(n_phi), n_phi // 2)
    # central differences in theta everywhere, across the pole (half a turn round) at the end rows
    before = np.concatenate([points[:1, half], points[:-1]])
    after = np.concatenate([points[1:], points[-1:, half]])
    t_tan = after - before
    p_tan = np.roll(points, -1, axis=1) - np.roll(points, 1, axis=1)
    n = np.cross(t_tan, p_tan)
    # the rings round the poles are too small for the phi tangent: take the next ring's normals
    n[0], n[-1] = n[1], n[-2]
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    return n / np.maximum(norm, 1e-12)


def _regions(mask: np.ndarray) -> np.ndarray:
    """Labels (T, P) of the connected regions of `mask` on the sphere: neighbours along theta and
    phi (phi wraps), and across each pole (half a turn round). 0 = not in mask; a region's label is
    1 + the flat index of its first bin, so labels sort as the regions' first bins do."""
    n_theta, n_phi = mask.shape
    idx = np.arange(n_theta * n_phi).reshape(n_theta, n_phi)
    half = np.roll(np.arange(n_phi), n_phi // 2)
    a = np.concatenate([idx[:-1].ravel(), idx.ravel(), idx[0], idx[-1]])
    b = np.concatenate([idx[1:].ravel(), np.roll(idx, -1, axis=1).ravel(), idx[0, half], idx[-1, half]])
    flat = mask.ravel()
    both = flat[a] & flat[b]
    a, b = a[both], b[both]
    # union by the smaller root, then pointer jumping: every bin ends on its region's first bin
    root = np.arange(n_theta * n_phi)
    while True:
        ra, rb = root[a], root[b]
        if np.array_equal(ra, rb):
            break
        low = np.minimum(ra, rb)
        np.minimum.at(root, ra, low)
        np.minimum.at(root, rb, low)
        while True:
            up = root[root]
            if np.array_equal(up, root):
                break
            root = up
    return np.where(flat, root + 1, 0).reshape(n_theta, n_phi)


def hint_words(
    offset_cm: np.ndarray,
    up: np.ndarray | tuple[float, float, float] = UP_TRACKER,
    height_share: float | None = None,
    *,
    normal: np.ndarray | None = None,
) -> str:
    """Plain words for a place on the object: "the top, facing -Y", "the lower part, facing +X",
    "the base, facing +X and -Y".

    offset_cm (3,): the place relative to the object's centre; height_share: its height between the
    table (0) and the highest contact (1), which names the part ("the top" above 0.85, "the upper
    part", "the middle", "the lower part", "the base" below 0.12); without it the elevation of the
    offset does. The facing is the horizontal part of the offset along the frame's two horizontal
    axes (the tracker's X and Y), left out when the place lies over the centre.
    """
    d = _unit(offset_cm)
    u = _unit(up)
    elevation = math.degrees(math.asin(max(-1.0, min(1.0, float(d @ u)))))
    share = (0.5 + elevation / 180.0) if height_share is None else float(height_share)
    if share >= 0.85 or (share >= 0.6 and elevation > 55.0):
        where = "the top"
    elif share >= 0.6:
        where = "the upper part"
    elif share >= 0.35:
        where = "the middle"
    elif share >= 0.12:
        where = "the lower part"
    else:
        where = "the base"
    look = d if normal is None or not np.all(np.isfinite(normal)) else d + _unit(normal)
    horizontal = look - (look @ u) * u
    if np.linalg.norm(horizontal) < 0.3 * max(1.0, float(np.linalg.norm(look))):
        return where
    axes = [a for a in range(3) if a != int(np.argmax(np.abs(u)))]
    comp = {a: float(horizontal[a]) for a in axes}
    order = sorted(axes, key=lambda a: -abs(comp[a]))
    names = [f"{'+' if comp[a] > 0 else '-'}{'XYZ'[a]}" for a in order]
    if abs(comp[order[1]]) >= 0.5 * abs(comp[order[0]]):
        return f"{where}, facing {names[0]} and {names[1]}"
    return f"{where}, facing {names[0]}"


def estimate(
    contacts_cm: np.ndarray,
    centre_cm: np.ndarray | None = None,
    *,
    up: np.ndarray | tuple[float, float, float] = UP_TRACKER,
    touch_cm: float = TOUCH_CM,
    n_theta: int = N_THETA,
    n_phi: int = N_PHI,
    filtered: bool = False,
    table_cm: float | None = None,
) -> CoverageEstimate | None:
    """The coverage estimate from contacts (N, 3) cm (see the module docstring); None with fewer than
    `MIN_CONTACTS` after the stray filter (`filtered`: the contacts are already filtered). The
    stray filter shapes the surface; every contact counts as a touch.

    centre_cm: the centre of the sphere (e.g. the map's centroid); default the middle of the
    contacts' bounding box. table_cm: the table's height along `up` when it is known (a calibrated
    plane); without it the table is taken to be at the lowest contacts, so a band above the table
    that nobody touched is not counted (the estimate is then high by that band's share).
    Contacts are best thinned first (`mapping.contacts.ContactSet`).
    """
    if not touch_cm > 0:
        raise MappingError(f"touch distance is {touch_cm} cm, expected > 0")
    p = np.asarray(contacts_cm, dtype=np.float64).reshape(-1, 3)
    p_all = p[np.all(np.isfinite(p), axis=1)]
    # one tree of all contacts: the stray filter's and the touch test's
    tree = cKDTree(p_all) if p_all.shape[0] else None
    # the shape comes from the contacts that form surfaces; any contact counts as a touch
    p = p_all[kept_mask(p_all, tree=tree)] if not filtered and tree is not None else p_all
    if p.shape[0] < MIN_CONTACTS:
        return None
    u = _unit(up)
    c = (
        0.5 * (p.min(axis=0) + p.max(axis=0))
        if centre_cm is None or not np.all(np.isfinite(centre_cm))
        else np.asarray(centre_cm, dtype=np.float64).reshape(3)
    )
    theta, phi = angles(n_theta, n_phi)
    d = p - c
    r = np.linalg.norm(d, axis=1)
    ok = r > 1e-9
    d, r = d[ok], r[ok]
    th = np.arccos(np.clip(d[:, 2] / r, -1.0, 1.0))
    ph = np.mod(np.arctan2(d[:, 1], d[:, 0]), 2.0 * math.pi)
    it = np.minimum((th / math.pi * n_theta).astype(np.int64), n_theta - 1)
    ip = np.minimum((ph / (2.0 * math.pi) * n_phi).astype(np.int64), n_phi - 1)
    flat = it * n_phi + ip
    count = np.bincount(flat, minlength=n_theta * n_phi).reshape(n_theta, n_phi)
    r_sum = np.bincount(flat, weights=r, minlength=n_theta * n_phi).reshape(n_theta, n_phi)
    measured = count > 0
    dirs = directions(theta, phi)
    hull_pts = p
    if table_cm is not None:
        # the object stands on the table: its hull reaches down to it under the contacts
        hull_pts = np.vstack([p, p - ((p @ u) - float(table_cm))[:, None] * u])
    radius = _radius(np.where(measured, r_sum / np.maximum(count, 1), 0.0), measured, hull_pts, c, dirs)
    area = _bin_areas(radius, theta, phi)
    pts = c + radius[..., None] * dirs
    # the table: known (a calibrated plane, its height along `up`), else the lowest contacts
    floor = floor_height(p @ u) if table_cm is None else float(table_cm)
    height = pts @ u - floor
    # a fingertip ball touching here from outside must stay above the table
    reachable = height + FINGER_RADIUS_CM * (_normals(pts) @ u) >= 0.0
    assert tree is not None  # at least MIN_CONTACTS contacts
    dist, _ = tree.query(pts.reshape(-1, 3), k=1, distance_upper_bound=touch_cm * 1.001)
    explored = (np.asarray(dist) <= touch_cm).reshape(n_theta, n_phi)
    total = float(area[reachable].sum())
    coverage = float(area[reachable & explored].sum() / total) if total > 0 else 0.0
    est = CoverageEstimate(
        coverage=coverage,
        centre_cm=c,
        theta=theta,
        phi=phi,
        radius_cm=radius,
        area_cm2=area,
        measured=measured,
        explored=explored,
        reachable=reachable,
        floor_cm=floor,
        up=u,
        contacts=int(p.shape[0]),
        suggestion=None,
    )
    return _with_suggestion(est)


def _with_suggestion(est: CoverageEstimate) -> CoverageEstimate:
    """The estimate with the suggestion filled in: within the largest unexplored reachable region,
    the bin with the most unexplored area within `AIM_CAP_DEG` of it."""
    todo = est.reachable & ~est.explored
    total = est.surface_cm2
    if not todo.any() or not total > 0:
        return est
    lab = _regions(todo)
    area = est.area_cm2
    ids, inverse = np.unique(lab[todo], return_inverse=True)
    region_area = np.bincount(inverse, weights=area[todo])
    best = int(np.argmax(region_area))
    if region_area[best] < MIN_REGION_SHARE * total:
        return est
    in_region = lab == ids[best]
    dirs = directions(est.theta, est.phi)
    cand = dirs[in_region]  # (K, 3)
    todo_dirs = dirs[todo]
    todo_area = area[todo]
    if cand.shape[0] > 400:  # aim among a subset: the density varies slowly
        cand = cand[:: math.ceil(cand.shape[0] / 400)]
    cap = math.cos(math.radians(AIM_CAP_DEG))
    score = ((cand @ todo_dirs.T) >= cap) @ todo_area
    aim = cand[int(np.argmax(score))]
    # the target is that bin's estimated surface point; the direction is from the centre to it
    it = int(np.argmin(np.abs(est.theta - math.acos(max(-1.0, min(1.0, float(aim[2])))))))
    ip = int(np.argmin(np.abs(np.angle(np.exp(1j * (est.phi - math.atan2(aim[1], aim[0])))))))
    target = est.centre_cm + est.radius_cm[it, ip] * aim
    normal = _normals(est.points_cm())[it, ip]
    top = float(np.max(est.points_cm()[est.measured] @ est.up)) if est.measured.any() else math.nan
    span = top - est.floor_cm
    share_up = (float(target @ est.up) - est.floor_cm) / span if span > 0 else None
    sug = Suggestion(
        direction=aim,
        target_cm=target,
        area_cm2=float(region_area[best]),
        share=float(region_area[best] / total),
        hint=hint_words(target - est.centre_cm, est.up, share_up, normal=normal),
    )
    return replace(est, suggestion=sug)


#: Shell colours (RGBA): explored, unexplored, out of reach (on the table).
EXPLORED_RGBA = (60, 180, 100, 255)
UNEXPLORED_RGBA = (245, 110, 30, 255)
UNREACHABLE_RGBA = (170, 170, 170, 255)


def shell_colours(est: CoverageEstimate) -> np.ndarray:
    """(V, 4) uint8 vertex colours for `mapping.spherical.shell_mesh(est.radius_cm, est.theta,
    est.phi)` (every radius is finite: one vertex per bin row by row, then one per pole)."""
    col = np.empty((*est.radius_cm.shape, 4), dtype=np.uint8)
    col[:] = UNEXPLORED_RGBA
    col[est.explored] = EXPLORED_RGBA
    col[~est.reachable] = UNREACHABLE_RGBA
    flat = col.reshape(-1, 4)
    poles = [col[0].mean(axis=0), col[-1].mean(axis=0)]
    return np.vstack([flat, np.round(poles).astype(np.uint8)])


def resample(est: CoverageEstimate, n_theta: int, n_phi: int) -> CoverageEstimate:
    """The estimate on a coarser (n_theta, n_phi) grid, each bin taking the nearest fine bin (for
    drawing; the coverage and the suggestion are the fine grid's)."""
    theta, phi = angles(n_theta, n_phi)
    it = np.minimum((theta / math.pi * est.theta.size).astype(np.int64), est.theta.size - 1)
    ip = np.minimum((phi / (2.0 * math.pi) * est.phi.size).astype(np.int64), est.phi.size - 1)
    pick = np.ix_(it, ip)
    scale = (est.theta.size * est.phi.size) / float(n_theta * n_phi)
    return replace(
        est,
        theta=theta,
        phi=phi,
        radius_cm=est.radius_cm[pick],
        area_cm2=est.area_cm2[pick] * scale,
        measured=est.measured[pick],
        explored=est.explored[pick],
        reachable=est.reachable[pick],
    )


def true_coverage(surface_cm: np.ndarray, contacts_cm: np.ndarray, touch_cm: float = TOUCH_CM) -> float:
    """The truth the estimate is judged by: the share of (S, 3) points sampled uniformly on the true
    surface that lie within `touch_cm` of a contact (N, 3)."""
    s = np.asarray(surface_cm, dtype=np.float64).reshape(-1, 3)
    p = np.asarray(contacts_cm, dtype=np.float64).reshape(-1, 3)
    p = p[np.all(np.isfinite(p), axis=1)]
    if s.shape[0] == 0:
        raise MappingError("the true surface has no points, expected at least one")
    if p.shape[0] == 0:
        return 0.0
    d, _ = cKDTree(p).query(s, k=1, distance_upper_bound=touch_cm * 1.001)
    return float(np.mean(np.asarray(d) <= touch_cm))
