"""Rotations and rigid poses: the one place that converts Liberty Euler angles, quaternions and matrices.

Conventions: Liberty Euler angles are (azimuth, elevation, roll) in degrees, azimuth about Z, then
elevation about Y', then roll about X'' (R = Rz(az) Ry(el) Rx(roll)); quaternions are scalar first
(w, x, y, z) as the Liberty's item 7, except `quat_xyzw_*` (Rerun's order). A rotation matrix R of a
sensor maps sensor-frame vectors into the tracker frame (`tracker_from_sensor`). Every function accepts
one value or a stack: (3,) / (4,) / (3, 3) or (N, 3) / (N, 4) / (N, 3, 3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mapping.errors import MappingError

# A Liberty quaternion is sent as float32 (about 7 digits): a norm further than this from 1 is not a
# rounding effect but a wrong column or byte order.
QUAT_NORM_TOL = 1e-3
# An orthonormality error beyond this means the 3x3 block is not a rotation (a scale or shear).
ROTATION_TOL = 1e-6


def _stack(a: object, tail: tuple[int, ...], what: str) -> tuple[np.ndarray, bool]:
    """`a` as float64 of shape (N, *tail) and whether it was a single value; checks finiteness."""
    arr = np.asarray(a, dtype=np.float64)
    single = arr.shape == tail
    if single:
        arr = arr.reshape((1, *tail))
    if arr.ndim != len(tail) + 1 or arr.shape[1:] != tail:
        dims = ", ".join(map(str, tail))
        raise MappingError(f"{what} has shape {arr.shape}, expected {tail} or (N, {dims})")
    if not np.isfinite(arr).all():
        raise MappingError(f"{what} holds NaN or infinite values, expected finite numbers")
    return arr, single


def _out(arr: np.ndarray, single: bool) -> np.ndarray:
    return arr[0] if single else arr


# ----------------------------------------------------------------------------- Euler angles


def rotation_from_euler_deg(euler_deg: object) -> np.ndarray:
    """R = Rz(az) Ry(el) Rx(roll) from Liberty Euler angles.

    euler_deg: (3,) or (N, 3) azimuth, elevation, roll in degrees. Returns (3, 3) or (N, 3, 3).
    """
    e, single = _stack(euler_deg, (3,), "euler_deg")
    az, el, ro = np.deg2rad(e).T
    ca, sa, ce, se, cr, sr = np.cos(az), np.sin(az), np.cos(el), np.sin(el), np.cos(ro), np.sin(ro)
    r = np.empty((e.shape[0], 3, 3))
    r[:, 0, 0] = ca * ce
    r[:, 0, 1] = ca * se * sr - sa * cr
    r[:, 0, 2] = ca * se * cr + sa * sr
    r[:, 1, 0] = sa * ce
    r[:, 1, 1] = sa * se * sr + ca * cr
    r[:, 1, 2] = sa * se * cr - ca * sr
    r[:, 2, 0] = -se
    r[:, 2, 1] = ce * sr
    r[:, 2, 2] = ce * cr
    return _out(r, single)


def euler_deg_from_rotation(rotation: object) -> np.ndarray:
    """Liberty Euler angles (az, el, roll) in degrees of R = Rz Ry Rx; el in [-90, 90], az and roll in
    (-180, 180].

    rotation: (3, 3) or (N, 3, 3). At gimbal lock (|el| = 90 deg) only az -/+ roll is defined: roll is
    set to 0 and the whole turn goes into azimuth. Returns (3,) or (N, 3).
    """
    r, single = _stack(rotation, (3, 3), "rotation")
    _check_rotation(r)
    sin_el = np.clip(-r[:, 2, 0], -1.0, 1.0)
    cos_el = np.hypot(r[:, 0, 0], r[:, 1, 0])
    el = np.arctan2(sin_el, cos_el)
    locked = cos_el < 1e-9
    az = np.where(locked, np.arctan2(-r[:, 0, 1], r[:, 1, 1]), np.arctan2(r[:, 1, 0], r[:, 0, 0]))
    ro = np.where(locked, 0.0, np.arctan2(r[:, 2, 1], r[:, 2, 2]))
    return _out(np.rad2deg(np.stack([az, el, ro], axis=1)), single)


# ----------------------------------------------------------------------------- quaternions


def normalize_quat_wxyz(quat_wxyz: object, tol: float = QUAT_NORM_TOL) -> np.ndarray:
    """Unit quaternions from `quat_wxyz` (4,) or (N, 4); raises if a norm is further than `tol` from 1."""
    q, single = _stack(quat_wxyz, (4,), "quat_wxyz")
    norm = np.linalg.norm(q, axis=1)
    bad = np.abs(norm - 1.0) > tol
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise MappingError(
            f"quat_wxyz[{i}] = {q[i].tolist()} has norm {norm[i]:.6g}, expected a unit quaternion "
            f"(within {tol}); is the order w, x, y, z?"
        )
    return _out(q / norm[:, None], single)


def rotation_from_quat_wxyz(quat_wxyz: object, tol: float = QUAT_NORM_TOL) -> np.ndarray:
    """Rotation matrices of scalar-first quaternions (Hamilton convention, active rotation).

    quat_wxyz: (4,) or (N, 4), unit within `tol` (renormalised). Returns (3, 3) or (N, 3, 3).
    """
    q = np.atleast_2d(normalize_quat_wxyz(quat_wxyz, tol))
    single = np.asarray(quat_wxyz).ndim == 1
    w, x, y, z = q.T
    r = np.empty((q.shape[0], 3, 3))
    r[:, 0, 0] = 1 - 2 * (y * y + z * z)
    r[:, 0, 1] = 2 * (x * y - w * z)
    r[:, 0, 2] = 2 * (x * z + w * y)
    r[:, 1, 0] = 2 * (x * y + w * z)
    r[:, 1, 1] = 1 - 2 * (x * x + z * z)
    r[:, 1, 2] = 2 * (y * z - w * x)
    r[:, 2, 0] = 2 * (x * z - w * y)
    r[:, 2, 1] = 2 * (y * z + w * x)
    r[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return _out(r, single)


def quat_wxyz_from_rotation(rotation: object) -> np.ndarray:
    """Unit scalar-first quaternions of rotation matrices, with w >= 0 (q and -q are the same turn).

    rotation: (3, 3) or (N, 3, 3). Returns (4,) or (N, 4). Uses the largest of the four diagonal
    combinations (Shepperd's method) so no division by a small number.
    """
    r, single = _stack(rotation, (3, 3), "rotation")
    _check_rotation(r)
    n = r.shape[0]
    tr = r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2]
    cand = np.stack([tr, r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]], axis=1)
    pick = np.argmax(cand, axis=1)
    q = np.empty((n, 4))
    for case in range(4):
        m = pick == case
        if not m.any():
            continue
        rm = r[m]
        if case == 0:
            s = 2.0 * np.sqrt(1.0 + tr[m])
            q[m] = np.stack(
                [
                    0.25 * s,
                    (rm[:, 2, 1] - rm[:, 1, 2]) / s,
                    (rm[:, 0, 2] - rm[:, 2, 0]) / s,
                    (rm[:, 1, 0] - rm[:, 0, 1]) / s,
                ],
                axis=1,
            )
        elif case == 1:
            s = 2.0 * np.sqrt(1.0 + rm[:, 0, 0] - rm[:, 1, 1] - rm[:, 2, 2])
            q[m] = np.stack(
                [
                    (rm[:, 2, 1] - rm[:, 1, 2]) / s,
                    0.25 * s,
                    (rm[:, 0, 1] + rm[:, 1, 0]) / s,
                    (rm[:, 0, 2] + rm[:, 2, 0]) / s,
                ],
                axis=1,
            )
        elif case == 2:
            s = 2.0 * np.sqrt(1.0 + rm[:, 1, 1] - rm[:, 0, 0] - rm[:, 2, 2])
            q[m] = np.stack(
                [
                    (rm[:, 0, 2] - rm[:, 2, 0]) / s,
                    (rm[:, 0, 1] + rm[:, 1, 0]) / s,
                    0.25 * s,
                    (rm[:, 1, 2] + rm[:, 2, 1]) / s,
                ],
                axis=1,
            )
        else:
            s = 2.0 * np.sqrt(1.0 + rm[:, 2, 2] - rm[:, 0, 0] - rm[:, 1, 1])
            q[m] = np.stack(
                [
                    (rm[:, 1, 0] - rm[:, 0, 1]) / s,
                    (rm[:, 0, 2] + rm[:, 2, 0]) / s,
                    (rm[:, 1, 2] + rm[:, 2, 1]) / s,
                    0.25 * s,
                ],
                axis=1,
            )
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1.0
    return _out(q, single)


def quat_xyzw_from_wxyz(quat_wxyz: object) -> np.ndarray:
    """Reorder scalar-first (w, x, y, z) to scalar-last (x, y, z, w), Rerun's `rr.Quaternion(xyzw=...)`.

    quat_wxyz: (4,) or (N, 4). No normalisation: a pure reorder.
    """
    q, single = _stack(quat_wxyz, (4,), "quat_wxyz")
    return _out(q[:, [1, 2, 3, 0]], single)


def quat_wxyz_from_xyzw(quat_xyzw: object) -> np.ndarray:
    """Reorder scalar-last (x, y, z, w) to scalar-first (w, x, y, z). (4,) or (N, 4)."""
    q, single = _stack(quat_xyzw, (4,), "quat_xyzw")
    return _out(q[:, [3, 0, 1, 2]], single)


quat_wxyz_to_xyzw = quat_xyzw_from_wxyz


def quat_wxyz_from_euler_deg(euler_deg: object) -> np.ndarray:
    """Scalar-first quaternion of Liberty Euler angles (degrees). (3,) -> (4,), (N, 3) -> (N, 4)."""
    return quat_wxyz_from_rotation(rotation_from_euler_deg(euler_deg))


def euler_deg_from_quat_wxyz(quat_wxyz: object) -> np.ndarray:
    """Liberty Euler angles (degrees) of a scalar-first quaternion. (4,) -> (3,), (N, 4) -> (N, 3)."""
    return euler_deg_from_rotation(rotation_from_quat_wxyz(quat_wxyz))


def rotation_from_rotvec(rotvec_rad: object) -> np.ndarray:
    """Rotation matrices of rotation vectors (axis times angle, rad; Rodrigues). (3,) -> (3, 3),
    (N, 3) -> (N, 3, 3)."""
    v, single = _stack(rotvec_rad, (3,), "rotvec_rad")
    if single:  # the fitting loops turn one frame at a time: plain floats are 10x faster here
        x, y, z = (float(c) for c in v[0])
        t = math.sqrt(x * x + y * y + z * z)
        s1 = 1.0 - t * t / 6.0 if t < 1e-8 else math.sin(t) / t
        c1 = 0.5 - t * t / 24.0 if t < 1e-8 else (1.0 - math.cos(t)) / (t * t)
        return np.array(
            [
                [1.0 - c1 * (y * y + z * z), c1 * x * y - s1 * z, c1 * x * z + s1 * y],
                [c1 * x * y + s1 * z, 1.0 - c1 * (x * x + z * z), c1 * y * z - s1 * x],
                [c1 * x * z - s1 * y, c1 * y * z + s1 * x, 1.0 - c1 * (x * x + y * y)],
            ]
        )
    angle = np.linalg.norm(v, axis=1)
    small = angle < 1e-8
    safe = np.where(small, 1.0, angle)
    # sin(t)/t and (1 - cos t)/t^2 by their series near 0, where the quotients lose precision
    s = np.where(small, 1.0 - angle**2 / 6.0, np.sin(safe) / safe)
    c = np.where(small, 0.5 - angle**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    k = np.zeros((v.shape[0], 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    k[:, 1, 0], k[:, 2, 0], k[:, 2, 1] = v[:, 2], -v[:, 1], v[:, 0]
    r = np.eye(3) + s[:, None, None] * k + c[:, None, None] * (k @ k)
    return _out(r, single)


def rotvec_from_rotation(rotation: object) -> np.ndarray:
    """Rotation vectors (rad, angle in [0, pi]) of rotation matrices. (3, 3) -> (3,), (N, 3, 3) -> (N, 3)."""
    q = np.atleast_2d(quat_wxyz_from_rotation(rotation))
    single = np.asarray(rotation).ndim == 2
    xyz = q[:, 1:]
    half = np.arctan2(np.linalg.norm(xyz, axis=1), q[:, 0])
    sin_half = np.sin(half)
    scale = np.where(sin_half > 1e-12, 2.0 * half / np.where(sin_half > 1e-12, sin_half, 1.0), 2.0)
    return _out(xyz * scale[:, None], single)


def rotation_angle_deg(rotation: object) -> np.ndarray:
    """Angle of each rotation in degrees, in [0, 180]. (3, 3) -> (), (N, 3, 3) -> (N,)."""
    r, single = _stack(rotation, (3, 3), "rotation")
    cos = np.clip((np.trace(r, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    return _out(np.rad2deg(np.arccos(cos)), single)


def _check_rotation(r: np.ndarray, tol: float = ROTATION_TOL) -> None:
    """Raise unless every (3, 3) in the stack `r` is orthonormal with determinant +1."""
    err = np.abs(np.einsum("nji,njk->nik", r, r) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(r)
    bad = (err > tol) | (det < 0)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise MappingError(
            f"rotation[{i}] is not a rotation (|R^T R - I| = {err[i]:.3g}, det = {det[i]:.6g}); "
            "expected an orthonormal matrix with determinant +1"
        )


# ----------------------------------------------------------------------------- rigid poses


@dataclass(frozen=True)
class Pose:
    """A rigid transform `<to>_from_<from>`: p_to = rotation @ p_from + translation_cm.

    rotation: (3, 3) or (N, 3, 3); translation_cm: (3,) or (N, 3), cm. A stack of N poses applies
    pose i to point i. Name variables after the frames: `tracker_from_object`, `tracker_from_ref`.
    """

    rotation: np.ndarray
    translation_cm: np.ndarray

    def __post_init__(self) -> None:
        r = np.asarray(self.rotation, dtype=np.float64)
        t = np.asarray(self.translation_cm, dtype=np.float64)
        if not (
            (r.shape == (3, 3) and t.shape == (3,))
            or (r.ndim == 3 and r.shape[1:] == (3, 3) and t.shape == (r.shape[0], 3))
        ):
            raise MappingError(
                f"Pose rotation {r.shape} and translation_cm {t.shape}, expected (3, 3) and (3,) "
                "or (N, 3, 3) and (N, 3)"
            )
        if not (np.isfinite(r).all() and np.isfinite(t).all()):
            raise MappingError("Pose holds NaN or infinite values, expected finite numbers")
        object.__setattr__(self, "rotation", r)
        object.__setattr__(self, "translation_cm", t)

    @classmethod
    def identity(cls) -> Pose:
        """The identity transform."""
        return cls(np.eye(3), np.zeros(3))

    @classmethod
    def from_matrix(cls, matrix: object) -> Pose:
        """From a 4x4 homogeneous matrix (or 16 numbers row-major), cm; raises if not rigid."""
        m = np.asarray(matrix, dtype=np.float64)
        if m.shape == (16,):
            m = m.reshape(4, 4)
        if m.shape != (4, 4):
            raise MappingError(f"pose matrix has shape {m.shape}, expected (4, 4) or 16 numbers")
        if not np.allclose(m[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
            raise MappingError(f"pose matrix last row is {m[3].tolist()}, expected [0, 0, 0, 1]")
        _check_rotation(m[None, :3, :3], tol=1e-4)
        return cls(m[:3, :3], m[:3, 3])

    @classmethod
    def from_quat_wxyz(cls, quat_wxyz: object, translation_cm: object) -> Pose:
        """From scalar-first quaternion(s) (4,) / (N, 4) and position(s) (3,) / (N, 3) in cm."""
        return cls(rotation_from_quat_wxyz(quat_wxyz), np.asarray(translation_cm, dtype=np.float64))

    @classmethod
    def from_euler_deg(cls, euler_deg: object, translation_cm: object) -> Pose:
        """From Liberty Euler angles (3,) / (N, 3) in degrees and position(s) in cm."""
        return cls(rotation_from_euler_deg(euler_deg), np.asarray(translation_cm, dtype=np.float64))

    def __len__(self) -> int:
        return 1 if self.rotation.ndim == 2 else int(self.rotation.shape[0])

    @property
    def is_stack(self) -> bool:
        """True for N poses, False for one."""
        return self.rotation.ndim == 3

    def __getitem__(self, index: object) -> Pose:
        if not self.is_stack:
            raise MappingError("cannot index a single Pose, expected a stack of poses")
        return Pose(self.rotation[index], self.translation_cm[index])  # type: ignore[index]

    def matrix(self) -> np.ndarray:
        """(4, 4) or (N, 4, 4) homogeneous matrix."""
        lead = self.rotation.shape[:-2]
        m = np.zeros((*lead, 4, 4))
        m[..., :3, :3] = self.rotation
        m[..., :3, 3] = self.translation_cm
        m[..., 3, 3] = 1.0
        return m

    def inverse(self) -> Pose:
        """`from_from_to`: p_from = R^T (p_to - t)."""
        rt = np.swapaxes(self.rotation, -1, -2)
        return Pose(rt, -np.einsum("...ij,...j->...i", rt, self.translation_cm))

    def __matmul__(self, other: Pose) -> Pose:
        """Composition: `a_from_b @ b_from_c = a_from_c`; stacks broadcast (one with N, or N with N)."""
        if not isinstance(other, Pose):
            return NotImplemented
        r = np.einsum("...ij,...jk->...ik", self.rotation, other.rotation)
        t = np.einsum("...ij,...j->...i", self.rotation, other.translation_cm) + self.translation_cm
        return Pose(r, t)

    def apply(self, points_cm: object) -> np.ndarray:
        """Transform points (3,) or (N, 3) cm; a stack of N poses needs N points (pose i to point i)."""
        p, single = _stack(points_cm, (3,), "points_cm")
        if self.is_stack and self.rotation.shape[0] != p.shape[0]:
            raise MappingError(
                f"{self.rotation.shape[0]} poses for {p.shape[0]} points, expected one pose per point"
            )
        if self.is_stack:
            out = np.einsum("nij,nj->ni", self.rotation, p) + self.translation_cm
        else:
            out = p @ self.rotation.T + self.translation_cm
        return _out(out, single)

    def quat_wxyz(self) -> np.ndarray:
        """Rotation as scalar-first quaternion(s), (4,) or (N, 4)."""
        return quat_wxyz_from_rotation(self.rotation)


def tracker_from_object(tracker_from_ref0: Pose, tracker_from_ref_t: Pose) -> Pose:
    """Where the object is now relative to where it started: `tracker_from_ref_t @ inv(tracker_from_ref0)`.

    With a reference sensor rigidly fixed to the object, this maps a point given in the object frame
    (the object's pose at session start, expressed in tracker coordinates) to tracker coordinates at t.
    Identity at session start. Either argument may be a stack.
    """
    return tracker_from_ref_t @ tracker_from_ref0.inverse()


def object_from_tracker(tracker_from_ref0: Pose, tracker_from_ref_t: Pose) -> Pose:
    """The inverse of `tracker_from_object`: `tracker_from_ref0 @ inverse(tracker_from_ref_t)`.

    Applied to a fingertip position measured at t, it gives the position the same point of the object
    had at session start, so a moving exploration maps where a fixed one would.
    """
    return tracker_from_ref0 @ tracker_from_ref_t.inverse()
