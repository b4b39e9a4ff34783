"""A glove on the virtual hand: each coil rides on the nail, a set distance from the pad that touches,
with the orientation a real fingertip has; a pivot motion for calibrating one station; a stylus.

Sensor frame of a finger coil: +x along the finger towards its tip, +z out of the nail, so the pad
(the contact point) is at (0, 0, -glove_offset_cm) in the sensor frame. A stylus coil has its tip on
its own +x axis at the factory offset. Positions are tracker-frame cm (object frame before the
object's motion is applied), rotations `tracker_from_sensor` (v_tracker = R @ v_sensor).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from devices.errors import ConfigurationError
from devices.virtual.hand import Exploration, _min_jerk, rot_axis
from devices.virtual.objects import KnownObject

#: A typical stylus' factory tip offset (the PROM in its connector), inches, sensor frame.
STYLUS_TIP_IN: tuple[float, float, float] = (2.523, 0.004, 0.03)
CM_PER_INCH = 2.54
#: How a finger meets the surface: the mean pitch of the finger against the surface, the pitch's
#: swing and the roll about the finger's own axis (degrees), and their periods (s). A finger rolls
#: and pitches a little as it strokes; these are within what a hand does and leave the pad on the
#: surface.
_PITCH_DEG, _PITCH_SWING_DEG, _ROLL_SWING_DEG = 30.0, 12.0, 10.0
_PITCH_PERIOD_S, _ROLL_PERIOD_S = 3.7, 5.3
#: Where the pivot dimple is: a point on the table beside the object (cm from its base centre).
_DIMPLE_FROM_BASE_CM = np.array([-4.0, -14.0, 0.0])
#: Pivot rocking: the finger leans in every direction in turn (one circle per _CIRCLE_S, the lean
#: breathing with _BREATH_S) and twists a little; the range opens over the first _OPEN_S.
_CIRCLE_S, _BREATH_S, _OPEN_S, _TWIST_DEG = 2.3, 7.1, 2.0, 4.0


def rotvec_matrices(v: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) of rotation vectors v (N, 3) rad (axis times angle, Rodrigues)."""
    v = np.asarray(v, dtype=np.float64).reshape(-1, 3)
    ang = np.linalg.norm(v, axis=1)
    k = v / np.where(ang > 0, ang, 1.0)[:, None]
    kx = np.zeros((v.shape[0], 3, 3))
    kx[:, 0, 1], kx[:, 0, 2] = -k[:, 2], k[:, 1]
    kx[:, 1, 0], kx[:, 1, 2] = k[:, 2], -k[:, 0]
    kx[:, 2, 0], kx[:, 2, 1] = -k[:, 1], k[:, 0]
    s, c = np.sin(ang)[:, None, None], np.cos(ang)[:, None, None]
    return np.eye(3) + s * kx + (1.0 - c) * (kx @ kx)


def surface_normals(obj: KnownObject, points_cm: np.ndarray, eps_cm: float = 1e-3) -> np.ndarray:
    """Outward unit normals (..., 3) at points (..., 3) cm: the gradient of the signed distance."""
    p = np.asarray(points_cm, dtype=np.float64)
    flat = p.reshape(-1, 3)
    g = np.empty_like(flat)
    for k in range(3):
        d = np.zeros(3)
        d[k] = eps_cm
        g[:, k] = (np.asarray(obj.signed_distance(flat + d)) - np.asarray(obj.signed_distance(flat - d))) / (
            2 * eps_cm
        )
    norm = np.linalg.norm(g, axis=1, keepdims=True)
    g = np.where(norm > 1e-9, g / np.where(norm > 1e-9, norm, 1.0), np.array([0.0, 0.0, -1.0]))
    return g.reshape(p.shape)


def finger_frames(
    normals: np.ndarray, along: np.ndarray, pitch_rad: np.ndarray, roll_rad: np.ndarray
) -> np.ndarray:
    """tracker_from_sensor (..., 3, 3) of fingertips whose pads touch a surface.

    normals: (..., 3) outward surface normals; along: (..., 3) the direction the finger lies along
    (projected onto the surface); pitch_rad: the finger's tip dips this far into the surface (the nail
    leans back by as much); roll_rad: turn about the finger's own axis. The nail (+z) faces away from
    the surface and the pad (-z) onto it.
    """
    n = np.asarray(normals, dtype=np.float64)
    a = np.asarray(along, dtype=np.float64)
    x0 = a - np.sum(a * n, axis=-1, keepdims=True) * n
    bad = np.linalg.norm(x0, axis=-1) < 1e-6
    if bad.any():
        # along parallel to the normal: any tangent will do
        alt = np.cross(n, np.array([1.0, 0.0, 0.0]))
        alt = np.where(np.linalg.norm(alt, axis=-1, keepdims=True) < 1e-6, np.cross(n, [0.0, 1.0, 0.0]), alt)
        x0 = np.where(bad[..., None], alt, x0)
    x0 = x0 / np.linalg.norm(x0, axis=-1, keepdims=True)
    cp, sp = np.cos(pitch_rad)[..., None], np.sin(pitch_rad)[..., None]
    x = cp * x0 - sp * n
    z = cp * n + sp * x0
    y = np.cross(z, x)
    r = np.stack([x, y, z], axis=-1)  # columns: the sensor's axes in tracker coordinates
    return r @ rot_axis((1.0, 0.0, 0.0), roll_rad)


@dataclass(frozen=True, eq=False)
class Glove:
    """Coils `offset_cm` from the pads of an exploration's fingers, plus an optional stylus station.

    `poses_object(t_s)` gives every finger's coil position (N, n, 3) and orientation (N, n, 3, 3) in
    the object frame; the pads follow `exploration.positions_object_cm` exactly. `tip_offset_cm(st)`
    is the true offset of a station in its sensor frame (what a perfect calibration finds).
    """

    exploration: Exploration
    offset_cm: float = 0.0
    stylus_station: int | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.offset_cm) and 0.0 <= self.offset_cm <= 5.0):
            raise ConfigurationError(f"glove offset {self.offset_cm!r} cm, expected 0-5")
        if self.stylus_station is not None and self.stylus_station not in self.exploration.stations:
            raise ConfigurationError(
                f"stylus station {self.stylus_station}, expected one of the finger stations "
                f"{self.exploration.stations}"
            )

    def tip_offset_cm(self, station: int) -> np.ndarray:
        """(3,) the contact point of `station` in its sensor frame, cm."""
        if station == self.stylus_station:
            return np.asarray(STYLUS_TIP_IN) * CM_PER_INCH
        return np.array([0.0, 0.0, -self.offset_cm])

    def orientations_object(self, t_s: np.ndarray) -> np.ndarray:
        """(N, n, 3, 3) tracker_from_sensor of every finger (object frame) at times t_s (N,)."""
        ex = self.exploration
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        pads = ex.positions_object_cm(t).reshape(t.shape[0], -1, 3)
        normals = surface_normals(ex.obj, pads)
        # fingers lie round the object (along the contour's angle), as a hand grasping it does
        c = ex.obj.base_centre_cm
        ang = np.arctan2(pads[..., 1] - c[1], pads[..., 0] - c[0])
        along = np.stack([-np.sin(ang), np.cos(ang), np.zeros_like(ang)], axis=-1)
        k = np.arange(len(ex.stations))[None, :]
        phase = 1.3 * k + 0.1 * ex.seed
        pitch = np.radians(
            _PITCH_DEG + _PITCH_SWING_DEG * np.sin(2 * math.pi * t[:, None] / _PITCH_PERIOD_S + phase)
        )
        roll = np.radians(_ROLL_SWING_DEG * np.sin(2 * math.pi * t[:, None] / _ROLL_PERIOD_S + 0.7 * phase))
        r = finger_frames(normals, along, pitch, roll)
        if self.stylus_station is not None:
            # a stylus is held with its tip (+x) pointing into the surface, where a pad would face
            i = ex.stations.index(self.stylus_station)
            r[:, i] = r[:, i] @ rot_axis((0.0, 1.0, 0.0), math.pi / 2.0)
        return r

    def poses_object(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Coil positions (N, n, 3) cm and orientations (N, n, 3, 3), object frame, at t_s (N,)."""
        ex = self.exploration
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        pads = ex.positions_object_cm(t).reshape(t.shape[0], -1, 3)
        r = self.orientations_object(t)
        offs = np.stack([self.tip_offset_cm(st) for st in ex.stations])  # (n, 3)
        coils = pads - np.einsum("tnij,nj->tni", r, offs)
        return coils, r


@dataclass(frozen=True)
class PivotMotion:
    """A fingertip (or stylus tip) resting in a dimple while the finger rocks about it.

    The tip stays at `dimple_cm` (tracker frame); the sensor leans up to `rocking_deg / 2` from its
    rest orientation in every direction in turn (so the largest angle between two poses approaches
    `rocking_deg`) and twists a little about its own axis. The range opens over the first seconds.
    """

    dimple_cm: tuple[float, float, float]
    tip_offset_cm: tuple[float, float, float]
    rocking_deg: float = 40.0
    rest: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rocking_deg) and 0.0 <= self.rocking_deg <= 120.0):
            raise ConfigurationError(f"pivot rocking {self.rocking_deg!r} deg, expected 0-120")

    @classmethod
    def for_station(
        cls, obj: KnownObject, tip_offset_cm: np.ndarray, rocking_deg: float = 40.0, pad_down: bool = True
    ) -> PivotMotion:
        """A dimple on the table beside `obj`; a finger rests pad down (nail up, -Z), pointing +X, and
        a stylus (`pad_down=False`) stands with its tip (+x) pointing down into the dimple."""
        dimple = obj.base_centre_cm + _DIMPLE_FROM_BASE_CM
        up = np.array([0.0, 0.0, -1.0])
        rest = finger_frames(up, np.array([1.0, 0.0, 0.0]), np.array(math.radians(_PITCH_DEG)), np.array(0.0))
        if not pad_down:
            rest = rest @ rot_axis((0.0, 1.0, 0.0), math.pi / 2.0)
        return cls(
            tuple(float(v) for v in dimple),  # type: ignore[arg-type]
            tuple(float(v) for v in tip_offset_cm),  # type: ignore[arg-type]
            float(rocking_deg),
            tuple(float(v) for v in np.asarray(rest).reshape(9)),
        )

    def rotations(self, t_s: np.ndarray) -> np.ndarray:
        """tracker_from_sensor (N, 3, 3) at session times t_s (N,)."""
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        lean = math.radians(self.rocking_deg / 2.0) * _min_jerk(t / _OPEN_S)
        lean = lean * (0.75 + 0.25 * np.sin(2 * math.pi * t / _BREATH_S))
        psi = 2 * math.pi * t / _CIRCLE_S
        # leaning about a horizontal axis that goes round (tracker frame, through the dimple)
        axis = np.stack([np.cos(psi), np.sin(psi), np.zeros_like(psi)], axis=-1)
        rest = np.asarray(self.rest).reshape(3, 3)
        twist = math.radians(_TWIST_DEG) * _min_jerk(t / _OPEN_S) * np.sin(2 * math.pi * t / _BREATH_S * 1.7)
        return rotvec_matrices(axis * lean[:, None]) @ rest @ rot_axis((1.0, 0.0, 0.0), twist)

    def poses(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Coil positions (N, 3) cm and orientations (N, 3, 3), tracker frame, at t_s (N,)."""
        r = self.rotations(t_s)
        coil = np.asarray(self.dimple_cm) - r @ np.asarray(self.tip_offset_cm)
        return coil, r


def glove_sample(
    ex: Exploration,
    glove: Glove,
    duration_s: float,
    rate_hz: float = 15.0,
    noise_cm: float = 0.2,
    orientation_noise_deg: float = 0.15,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Sample a gloved exploration without the protocol (vectorised; for evaluation).

    Returns t_s (N,), station (N,), coil xyz_cm (N, 3) and tracker_from_sensor (N, 3, 3), time-major
    then station order as `hand.sample`. Position noise is drawn exactly as `hand.sample` draws it (the
    same seed gives the same noise), so with the true offsets the contact points equal its samples up
    to the orientation noise times the offset.
    """
    if duration_s <= 0 or rate_hz <= 0 or noise_cm < 0 or orientation_noise_deg < 0:
        raise ConfigurationError(
            f"duration_s {duration_s}, rate_hz {rate_hz}, noise_cm {noise_cm}, orientation_noise_deg "
            f"{orientation_noise_deg}: expected > 0, > 0, >= 0, >= 0"
        )
    n_t = round(duration_s * rate_hz)
    t = np.arange(n_t) / float(rate_hz)
    coils, rot = glove.poses_object(t)
    rng = np.random.default_rng([int(ex.seed), 7])
    coils = coils + rng.normal(0.0, noise_cm, size=coils.shape)
    n_st = len(ex.stations)
    rot = rot.reshape(-1, 3, 3)
    if orientation_noise_deg > 0:
        orng = np.random.default_rng([int(ex.seed), 13])
        rot = rotvec_matrices(orng.normal(0.0, math.radians(orientation_noise_deg), (rot.shape[0], 3))) @ rot
    return (
        np.repeat(t, n_st),
        np.tile(np.asarray(ex.stations, dtype=np.int64), n_t),
        coils.reshape(-1, 3),
        rot,
    )
