"""How much of the object has been touched, and where to touch next: estimated from the contacts alone.

The object's surface is estimated as a radius function r(theta, phi) about a centre (the object-
centred sphere of `mapping.spherical`): where contacts fall in a direction, r is their mean distance;
elsewhere it is filled in smoothly from the explored directions around it. The estimated share
explored is the share of that surface's area lying within `touch_cm` of a contact, counting only the
part a fingertip can reach (not the face on the table). The suggestion is the stroke round the object
that would touch the most unexplored surface: where it goes (a target and its direction from the
centre), how far round, and a hint in plain words ("the top, facing -Y", "the middle, all round").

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
#: A stroke of the fingertips round the object touches a band this wide (cm): three fingertips side
#: by side, each touching within `TOUCH_CM`. The suggestion is the stroke that would touch the most.
STROKE_BAND_CM = 5.0
#: A suggestion leaves out surface facing down within this height (cm) of the table.
UNDER_CM = 2.0
#: Unexplored area within this distance (cm) below the highest contacts, or above them, counts this
#: many times over in choosing the stroke.
FRONTIER_BELOW_TOP_CM = 1.0
FRONTIER_WEIGHT = 2.0
#: The top is open (not found yet) while the surface at the highest contacts faces up less than this.
OPEN_TOP_FACING = 0.5
#: ... and a stroke just above them is expected to find this share of a band of side there.
OPEN_TOP_FINDS = 0.5
#: How much the explored area a stroke would pass over counts against its unexplored area.
OVERLAP_COST = 0.5
#: The arc a suggested stroke sweeps leaves out azimuths holding less than this share of its area.
ARC_TRIM_SHARE = 0.1
#: Azimuth bins round the vertical axis for the arcs of strokes.
N_AZIMUTH_BINS = 48
#: A stroke round this much of the object (rad) is "all round" in words.
ALL_ROUND_RAD = 1.75 * math.pi
#: A contact near a bin's ray also touches it when within this distance (cm) of the estimated
#: surface along the ray; the nearest contacts by direction looked at per bin.
RADIAL_SLACK_CM = 3.0
LATERAL_NEIGHBOURS = 12
#: Fewest contacts (after the stray filter) for an estimate.
MIN_CONTACTS = 20
#: Unexplored regions smaller than this share of the estimated surface are not suggested.
MIN_REGION_SHARE = 0.01


@dataclass(frozen=True)
class Suggestion:
    """Where to touch next: the stroke round the object that would touch the most unexplored area.

    direction: (3,) unit vector from the estimate's centre; target_cm (3,): the estimated surface
    point there, the middle of the stroke (frame of the contacts); area_cm2 and share: the
    unexplored area the stroke would touch and its share of the reachable surface; hint: plain
    words, e.g. "the top, facing -Y"; span_rad: the angle the stroke goes round the object's
    vertical axis (rad), at most once round.
    """

    direction: np.ndarray
    target_cm: np.ndarray
    area_cm2: float
    share: float
    hint: str
    span_rad: float = 0.0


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


def _near_ray(
    pts: np.ndarray,
    centre: np.ndarray,
    radius: np.ndarray,
    dirs: np.ndarray,
    contacts: np.ndarray,
    touch_cm: float,
    among: np.ndarray | None = None,
) -> np.ndarray:
    """(T, P) bins (of those in `among` (T, P) bool, default all; the others False) with a contact
    (N, 3) within `touch_cm` of the bin's ray from `centre` (along
    `dirs` (T, P, 3)) and within `RADIAL_SLACK_CM` of its estimated `radius` (T, P) along it, the
    slack shrinking as the estimated surface (points `pts` (T, P, 3)) turns edge-on to the ray.
    Between sparse contacts the estimate sags a little inside the object (a filled surface between
    strokes), so its points there lie beyond touch of contacts that did touch the surface there;
    the slack keeps a contact in the air, or one further along a slanting surface, from counting."""
    rel = contacts - centre
    r_c = np.linalg.norm(rel, axis=1)
    ok = r_c > 1e-9
    if ok.sum() == 0:
        return np.zeros(radius.shape, dtype=bool)
    rel, r_c = rel[ok], r_c[ok]
    k = min(LATERAL_NEIGHBOURS, r_c.size)
    pick = np.flatnonzero(np.ones(radius.size, dtype=bool) if among is None else among.reshape(-1))
    out = np.zeros(radius.size, dtype=bool)
    if not pick.size:
        return out.reshape(radius.shape)
    r_b = radius.reshape(-1)[pick]
    d_b = dirs.reshape(-1, 3)[pick]
    facing = np.abs(np.sum(_normals(pts) * dirs, axis=-1)).reshape(-1)[pick]
    # chords between unit directions, bounded by the widest the touch can make at any radius here
    chord, idx = cKDTree(rel / r_c[:, None]).query(
        d_b, k=k, distance_upper_bound=2.0 * touch_cm / max(float(radius.min()), 0.5)
    )
    chord, idx = np.asarray(chord).reshape(r_b.size, k), np.asarray(idx).reshape(r_b.size, k)
    found = np.isfinite(chord)
    idx = np.where(found, idx, 0)
    rq = r_c[idx]
    # the contact's distance from the bin's ray: r sin(angle), with chord = 2 sin(angle / 2)
    half = np.clip(np.where(found, chord, 2.0) / 2.0, 0.0, 1.0)
    lateral = rq * 2.0 * half * np.sqrt(1.0 - half * half)
    slack = RADIAL_SLACK_CM * facing[:, None]
    ray = found & (lateral <= touch_cm) & (np.abs(rq - r_b[:, None]) <= slack) & (half < 0.7)
    out[pick] = ray.any(axis=1)
    return out.reshape(radius.shape)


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


def hint_words(
    offset_cm: np.ndarray,
    up: np.ndarray | tuple[float, float, float] = UP_TRACKER,
    height_share: float | None = None,
    *,
    normal: np.ndarray | None = None,
    all_round: bool = False,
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
    if all_round:
        return where if where == "the top" else f"{where}, all round"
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
    # where next: away from what a contact has probably touched, the estimate's sag aside
    # (only the bins not explored already need the rays)
    return _with_suggestion(est, explored | _near_ray(pts, c, radius, dirs, p_all, touch_cm, ~explored))


def _horizontal_axes(up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (3,) completing `up` to a right-handed frame (for azimuths about it)."""
    seed = np.eye(3)[int(np.argmin(np.abs(up)))]
    e1 = seed - (seed @ up) * up
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(up, e1)


def _arcs(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each row of `w` (K, A), unexplored area per azimuth bin (A bins round the axis): the
    shortest arc holding all but the nearly empty bins (under `ARC_TRIM_SHARE` of the row's mean),
    as (first bin (K,), number of bins (K,)) — a stroke round the object that covers the row."""
    n = w.shape[1]
    return arc_around_gaps(w <= ARC_TRIM_SHARE * w.sum(axis=1, keepdims=True) / n)


def arc_around_gaps(empty: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each row of `empty` (K, A) bool, bins round the axis with nothing to touch: the arc that
    leaves out the widest run of them, wrapping round, as (first bin (K,), number of bins (K,)); a
    row with nothing but empty bins is the whole circle."""
    empty = np.array(empty, dtype=bool)
    n_k, n = empty.shape
    empty[empty.all(axis=1)] = False
    run = np.zeros(n_k, dtype=np.int64)
    best = np.zeros(n_k, dtype=np.int64)
    end = np.zeros(n_k, dtype=np.int64)
    for i in range(2 * n):
        run = np.where(empty[:, i % n], run + 1, 0)
        longer = run > best
        best = np.where(longer, np.minimum(run, n), best)
        end = np.where(longer, i, end)
    first = np.where(best > 0, (end + 1) % n, 0)
    return first, n - best


def _with_suggestion(est: CoverageEstimate, touched: np.ndarray | None = None) -> CoverageEstimate:
    """The estimate with the suggestion filled in: the stroke round the object that would touch the
    most unexplored reachable area.

    A stroke is modelled as the fingertips sliding round the object's vertical axis (through the
    centre along `up`) at a fixed height and distance from it, touching a band `STROKE_BAND_CM` wide
    across the circle it follows (a ring round the side, an annulus on the top), over the arc that
    holds the band's unexplored area. Candidate circles go through the unexplored bins; each scores
    the unexplored area it would touch less `OVERLAP_COST` times the explored area its arc passes
    over (time lost). The best one gives the arc to sweep (`span_rad`) and the target: the middle
    of the arc, on the circle through the mean height and distance from the axis of the unexplored
    area it touches. While no top has been found (the surface at the highest contacts faces
    sideways), a stroke all round just above them is expected to find `OPEN_TOP_FINDS` of a band of
    side, and wins when no candidate scores more. `touched` (T, P): bins to count as explored for
    this (default `est.explored`).
    """
    todo = est.reachable & ~(est.explored if touched is None else touched)
    # not under the object: a surface facing the table just above it is where a filled estimate
    # closes the object's underside, which no fingertip reaches
    pts = est.points_cm()
    under = (pts @ est.up - est.floor_cm < UNDER_CM) & (_normals(pts) @ est.up < -0.5)
    done = est.reachable & ~todo
    todo &= ~under
    total = est.surface_cm2
    if not todo.any() or not total > 0:
        return est
    u = est.up
    e1, e2 = _horizontal_axes(u)
    rel = est.points_cm() - est.centre_cm  # (T, P, 3)
    height = rel @ u
    flat = rel - height[..., None] * u
    rho = np.linalg.norm(flat, axis=-1)
    n_az = N_AZIMUTH_BINS
    az_bin = np.mod(np.floor(np.arctan2(flat @ e2, flat @ e1) / (2.0 * math.pi) * n_az), n_az).astype(
        np.int64
    )
    # above the highest contacts the estimate is the hull's lid, but the object may go on up: count
    # what lies there as more than its estimated area (a frontier worth finding first)
    top = float(np.max(est.points_cm()[est.measured] @ u)) if est.measured.any() else math.nan
    above = (est.points_cm() @ u) > top - FRONTIER_BELOW_TOP_CM  # all False without a top
    area = np.where(above & todo, FRONTIER_WEIGHT, 1.0) * est.area_cm2
    step = max(1, math.ceil(int(todo.sum()) / 400))  # candidates among a subset: the score varies slowly
    rho_k, h_k = rho[todo][::step], height[todo][::step]
    reach = (0.5 * STROKE_BAND_CM) ** 2

    def per_azimuth(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(K, M) which of the `mask` bins each candidate's band holds, and (K, A) their area by azimuth."""
        d2 = (rho_k[:, None] - rho[mask][None, :]) ** 2 + (h_k[:, None] - height[mask][None, :]) ** 2
        inside = d2 <= reach
        onehot = np.zeros((int(mask.sum()), n_az))
        onehot[np.arange(onehot.shape[0]), az_bin[mask]] = area[mask]
        return inside, inside.astype(np.float64) @ onehot

    band_todo, w_todo = per_azimuth(todo)
    first, count = _arcs(w_todo)
    in_arc = np.mod(np.arange(n_az)[None, :] - first[:, None], n_az) < count[:, None]  # (K, A)
    gain = (w_todo * in_arc).sum(axis=1)
    score = gain.copy()
    if done.any():
        score -= OVERLAP_COST * (per_azimuth(done)[1] * in_arc).sum(axis=1)
    k = int(np.argmax(score))
    if gain[k] < MIN_REGION_SHARE * total:
        return est
    bins = band_todo[k] & in_arc[k][az_bin[todo]]
    w = area[todo][bins]
    length = float(count[k]) * 2.0 * math.pi / n_az
    mid = (float(first[k]) + 0.5 * float(count[k])) * 2.0 * math.pi / n_az
    rho_t = float(np.average(rho[todo][bins], weights=w))
    h_t = float(np.average(height[todo][bins], weights=w))
    gain_cm2 = float(est.area_cm2[todo][bins].sum())
    # while the highest contacts are on a side (their surface faces sideways, no top found yet), the
    # object goes on up beyond the estimate's lid: a stroke round it just above them finds at least
    # half a band of side
    rim = est.measured & above
    if rim.any() and float(np.median(_normals(pts)[rim] @ u)) < OPEN_TOP_FACING:
        rho_rim = float(np.median(rho[rim]))
        found = 2.0 * math.pi * rho_rim * OPEN_TOP_FINDS * STROKE_BAND_CM
        if found > score[k]:
            rho_t, h_t = rho_rim, float(np.max(height[rim])) + 0.5 * STROKE_BAND_CM
            mid, length, gain_cm2 = 0.0, 2.0 * math.pi, found
    target = est.centre_cm + h_t * u + rho_t * (math.cos(mid) * e1 + math.sin(mid) * e2)
    aim = _unit(target - est.centre_cm)
    it = int(np.argmin(np.abs(est.theta - math.acos(max(-1.0, min(1.0, float(aim[2])))))))
    ip = int(np.argmin(np.abs(np.angle(np.exp(1j * (est.phi - math.atan2(aim[1], aim[0])))))))
    normal = _normals(est.points_cm())[it, ip]
    span = top - est.floor_cm
    share_up = (float(target @ est.up) - est.floor_cm) / span if span > 0 else None
    sug = Suggestion(
        direction=aim,
        target_cm=target,
        area_cm2=gain_cm2,
        share=gain_cm2 / total,
        hint=hint_words(
            target - est.centre_cm, est.up, share_up, normal=normal, all_round=length >= ALL_ROUND_RAD
        ),
        span_rad=length,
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
