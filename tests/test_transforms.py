"""Tests of mapping.transforms: Liberty Euler angles, quaternions, Rerun's order and rigid poses.

Hand-worked cases first, then round trips (hypothesis) and a cross-check against scipy's Rotation.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from mapping.errors import MappingError
from mapping.transforms import (
    Pose,
    euler_deg_from_quat_wxyz,
    euler_deg_from_rotation,
    normalize_quat_wxyz,
    object_from_tracker,
    quat_wxyz_from_euler_deg,
    quat_wxyz_from_rotation,
    quat_wxyz_from_xyzw,
    quat_wxyz_to_xyzw,
    quat_xyzw_from_wxyz,
    rotation_angle_deg,
    rotation_from_euler_deg,
    rotation_from_quat_wxyz,
    tracker_from_object,
)

X, Y, Z = np.eye(3)
S = np.sqrt(0.5)


# ----------------------------------------------------------------------------- hand-worked Euler cases


def test_azimuth_90_maps_x_to_y() -> None:
    r = rotation_from_euler_deg([90.0, 0.0, 0.0])
    np.testing.assert_allclose(r @ X, Y, atol=1e-12)
    np.testing.assert_allclose(r @ Y, -X, atol=1e-12)
    np.testing.assert_allclose(r @ Z, Z, atol=1e-12)


def test_elevation_90_tilts_x_up() -> None:
    # Ry(90): x -> -z; the tracker's +Z is down, so the sensor's X points up.
    r = rotation_from_euler_deg([0.0, 90.0, 0.0])
    np.testing.assert_allclose(r @ X, -Z, atol=1e-12)
    np.testing.assert_allclose(r @ Z, X, atol=1e-12)
    np.testing.assert_allclose(r @ Y, Y, atol=1e-12)


def test_roll_90_maps_y_to_z() -> None:
    r = rotation_from_euler_deg([0.0, 0.0, 90.0])
    np.testing.assert_allclose(r @ Y, Z, atol=1e-12)
    np.testing.assert_allclose(r @ Z, -Y, atol=1e-12)
    np.testing.assert_allclose(r @ X, X, atol=1e-12)


def test_composite_az90_roll90_order_is_z_then_y_then_x() -> None:
    # Rz(90) Rx(90): Y -> Z (roll) -> Z (az); Z -> -Y (roll) -> X (az). The other order would differ.
    r = rotation_from_euler_deg([90.0, 0.0, 90.0])
    np.testing.assert_allclose(r @ Y, Z, atol=1e-12)
    np.testing.assert_allclose(r @ Z, X, atol=1e-12)
    np.testing.assert_allclose(r @ X, Y, atol=1e-12)


def test_composite_az90_el90() -> None:
    # Ry(90) X = -Z, then Rz(90) leaves -Z; Y stays Y under Ry, then Rz(90) Y = -X.
    r = rotation_from_euler_deg([90.0, 90.0, 0.0])
    np.testing.assert_allclose(r @ X, -Z, atol=1e-12)
    np.testing.assert_allclose(r @ Y, -X, atol=1e-12)


def test_general_angles_equal_product_of_elementary_matrices() -> None:
    az, el, ro = np.deg2rad([30.0, 45.0, 60.0])
    rz = np.array([[np.cos(az), -np.sin(az), 0], [np.sin(az), np.cos(az), 0], [0, 0, 1]])
    ry = np.array([[np.cos(el), 0, np.sin(el)], [0, 1, 0], [-np.sin(el), 0, np.cos(el)]])
    rx = np.array([[1, 0, 0], [0, np.cos(ro), -np.sin(ro)], [0, np.sin(ro), np.cos(ro)]])
    np.testing.assert_allclose(rotation_from_euler_deg([30.0, 45.0, 60.0]), rz @ ry @ rx, atol=1e-12)


def test_euler_matches_scipy_intrinsic_zyx() -> None:
    rng = np.random.default_rng(3)
    e = rng.uniform([-180, -89, -180], [180, 89, 180], size=(50, 3))
    ref = Rotation.from_euler("ZYX", e, degrees=True).as_matrix()
    np.testing.assert_allclose(rotation_from_euler_deg(e), ref, atol=1e-12)


def test_euler_from_rotation_hand_case() -> None:
    np.testing.assert_allclose(
        euler_deg_from_rotation(rotation_from_euler_deg([30, -20, 110])), [30, -20, 110], atol=1e-9
    )


def test_gimbal_lock_keeps_the_rotation() -> None:
    for el in (90.0, -90.0):
        r = rotation_from_euler_deg([40.0, el, 25.0])
        e = euler_deg_from_rotation(r)
        assert e[2] == 0.0
        assert abs(e[1] - el) < 1e-6
        np.testing.assert_allclose(rotation_from_euler_deg(e), r, atol=1e-9)


# ----------------------------------------------------------------------------- quaternions


def test_quaternion_90_about_z() -> None:
    q = np.array([S, 0.0, 0.0, S])
    np.testing.assert_allclose(rotation_from_quat_wxyz(q) @ X, Y, atol=1e-12)
    np.testing.assert_allclose(quat_wxyz_from_euler_deg([90.0, 0.0, 0.0]), q, atol=1e-12)


def test_quaternion_180_about_x_and_identity() -> None:
    np.testing.assert_allclose(
        rotation_from_quat_wxyz([0.0, 1.0, 0.0, 0.0]), np.diag([1.0, -1, -1]), atol=1e-12
    )
    np.testing.assert_allclose(rotation_from_quat_wxyz([1.0, 0, 0, 0]), np.eye(3))
    np.testing.assert_allclose(quat_wxyz_from_rotation(np.diag([1.0, -1, -1])), [0, 1, 0, 0], atol=1e-12)


def test_quaternion_matches_scipy() -> None:
    rng = np.random.default_rng(4)
    q = rng.normal(size=(100, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    ref = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()  # scipy is scalar last
    np.testing.assert_allclose(rotation_from_quat_wxyz(q), ref, atol=1e-12)


def test_rerun_order_is_xyzw() -> None:
    np.testing.assert_array_equal(quat_xyzw_from_wxyz([1.0, 2.0, 3.0, 4.0]), [2.0, 3.0, 4.0, 1.0])
    np.testing.assert_array_equal(quat_wxyz_to_xyzw([[1.0, 2.0, 3.0, 4.0]]), [[2.0, 3.0, 4.0, 1.0]])
    np.testing.assert_array_equal(quat_wxyz_from_xyzw([2.0, 3.0, 4.0, 1.0]), [1.0, 2.0, 3.0, 4.0])
    # the xyzw of a turn about Z has w last and z third
    np.testing.assert_allclose(
        quat_xyzw_from_wxyz(quat_wxyz_from_euler_deg([90.0, 0, 0])), [0, 0, S, S], atol=1e-12
    )


def test_rerun_accepts_our_xyzw_as_the_same_rotation() -> None:
    rr = pytest.importorskip("rerun")
    q = quat_wxyz_from_euler_deg([90.0, 0, 0])
    quat = rr.Quaternion(xyzw=quat_xyzw_from_wxyz(q))
    np.testing.assert_allclose(np.asarray(quat.xyzw, dtype=float), [0, 0, S, S], atol=1e-7)


angles = st.tuples(st.floats(-179.9, 179.9), st.floats(-89.0, 89.0), st.floats(-179.9, 179.9))


@settings(max_examples=200, deadline=None)
@given(angles)
def test_euler_round_trip(e: tuple[float, float, float]) -> None:
    np.testing.assert_allclose(euler_deg_from_rotation(rotation_from_euler_deg(e)), e, atol=1e-7)
    np.testing.assert_allclose(euler_deg_from_quat_wxyz(quat_wxyz_from_euler_deg(e)), e, atol=1e-6)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4).filter(lambda v: np.linalg.norm(v) > 0.1))
def test_quaternion_matrix_round_trip(v: list[float]) -> None:
    q = np.asarray(v) / np.linalg.norm(v)
    back = quat_wxyz_from_rotation(rotation_from_quat_wxyz(q))
    assert back[0] >= 0
    # q and -q are the same rotation
    assert min(np.abs(back - q).max(), np.abs(back + q).max()) < 1e-9
    np.testing.assert_allclose(rotation_from_quat_wxyz(back), rotation_from_quat_wxyz(q), atol=1e-12)


def test_stacks_keep_their_shape() -> None:
    e = np.array([[10.0, 20.0, 30.0], [-40.0, 5.0, 170.0]])
    r = rotation_from_euler_deg(e)
    assert r.shape == (2, 3, 3)
    assert quat_wxyz_from_rotation(r).shape == (2, 4)
    assert euler_deg_from_rotation(r).shape == (2, 3)
    np.testing.assert_allclose(rotation_angle_deg(rotation_from_euler_deg([[0, 0, 30.0]])), [30.0])


# ----------------------------------------------------------------------------- validation


def test_slightly_off_unit_quaternion_is_normalised() -> None:
    q = normalize_quat_wxyz([1.0004, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(q, [1.0, 0, 0, 0])


def test_non_unit_quaternion_is_an_error_naming_it() -> None:
    with pytest.raises(MappingError, match=r"quat_wxyz\[1\].*norm 2"):
        rotation_from_quat_wxyz([[1.0, 0, 0, 0], [2.0, 0, 0, 0]])


def test_bad_shapes_and_values_are_errors() -> None:
    with pytest.raises(MappingError, match="shape"):
        rotation_from_euler_deg([1.0, 2.0])
    with pytest.raises(MappingError, match="NaN"):
        rotation_from_euler_deg([np.nan, 0.0, 0.0])
    with pytest.raises(MappingError, match="not a rotation"):
        quat_wxyz_from_rotation(np.diag([1.0, 1.0, 2.0]))
    with pytest.raises(MappingError, match="not a rotation"):
        euler_deg_from_rotation(np.diag([1.0, 1.0, -1.0]))  # a reflection


# ----------------------------------------------------------------------------- poses


def test_pose_apply_inverse_and_compose() -> None:
    a = Pose.from_euler_deg([90.0, 0, 0], [1.0, 2.0, 3.0])
    np.testing.assert_allclose(a.apply([1.0, 0, 0]), [1.0, 3.0, 3.0], atol=1e-12)
    np.testing.assert_allclose(a.inverse().apply(a.apply([[4.0, -5, 6]])), [[4.0, -5, 6]], atol=1e-12)
    ident = a @ a.inverse()
    np.testing.assert_allclose(ident.matrix(), np.eye(4), atol=1e-12)
    b = Pose.from_quat_wxyz([S, S, 0, 0], [0.0, 0, 1])
    p = np.array([[0.3, -0.2, 0.9]])
    np.testing.assert_allclose((a @ b).apply(p), a.apply(b.apply(p)), atol=1e-12)
    np.testing.assert_allclose(Pose.from_matrix(a.matrix()).matrix(), a.matrix())
    np.testing.assert_allclose(Pose.from_matrix(a.matrix().ravel()).translation_cm, [1.0, 2.0, 3.0])


def test_pose_stack_applies_one_pose_per_point() -> None:
    poses = Pose.from_euler_deg([[0.0, 0, 0], [90.0, 0, 0]], [[0.0, 0, 0], [10.0, 0, 0]])
    out = poses.apply([[1.0, 0, 0], [1.0, 0, 0]])
    np.testing.assert_allclose(out, [[1.0, 0, 0], [10.0, 1.0, 0]], atol=1e-12)
    assert len(poses) == 2 and len(poses[1:]) == 1
    with pytest.raises(MappingError, match="one pose per point"):
        poses.apply(np.zeros((3, 3)))


def test_pose_from_matrix_rejects_non_rigid() -> None:
    m = np.eye(4)
    m[0, 0] = 1.1
    with pytest.raises(MappingError, match="not a rotation"):
        Pose.from_matrix(m)
    m = np.eye(4)
    m[3, 0] = 1.0
    with pytest.raises(MappingError, match="last row"):
        Pose.from_matrix(m)


def test_object_frame_undoes_the_object_motion() -> None:
    # a reference sensor fixed to the object; the object turns 30 deg about Z and slides 2 cm
    ref0 = Pose.from_euler_deg([5.0, 2.0, -3.0], [30.0, 0.0, -10.0])
    motion = Pose.from_euler_deg([30.0, 0, 0], [2.0, -1.0, 0.0])
    ref_t = motion @ ref0
    np.testing.assert_allclose(tracker_from_object(ref0, ref_t).matrix(), motion.matrix(), atol=1e-12)
    p0 = np.array([[31.0, 4.0, -12.0]])  # a point of the object at session start
    p_t = motion.apply(p0)  # where that point is at t
    np.testing.assert_allclose(object_from_tracker(ref0, ref_t).apply(p_t), p0, atol=1e-12)


def test_host_and_virtual_liberty_agree_on_the_conventions() -> None:
    # the simulator (device side) has its own conversions, as a real unit would: same conventions
    from devices.virtual.hand import euler_deg_to_matrix, matrix_to_quat_wxyz

    e = np.random.default_rng(8).uniform([-180, -89, -180], [180, 89, 180], size=(40, 3))
    r = rotation_from_euler_deg(e)
    np.testing.assert_allclose(euler_deg_to_matrix(e), r, atol=1e-12)
    np.testing.assert_allclose(matrix_to_quat_wxyz(r), quat_wxyz_from_rotation(r), atol=1e-9)


def test_rotation_vectors_round_trip_and_match_scipy() -> None:
    from scipy.spatial.transform import Rotation

    from mapping.transforms import rotation_from_rotvec, rotvec_from_rotation

    rng = np.random.default_rng(5)
    v = rng.normal(size=(200, 3))
    v[:3] = [[0.0, 0.0, 0.0], [1e-10, 0.0, 0.0], [0.0, 3.0, 0.0]]
    np.testing.assert_allclose(rotation_from_rotvec(v), Rotation.from_rotvec(v).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(rotation_from_rotvec(v[7]), Rotation.from_rotvec(v[7]).as_matrix(), atol=1e-12)
    back = rotation_from_rotvec(rotvec_from_rotation(rotation_from_rotvec(v)))
    np.testing.assert_allclose(back, rotation_from_rotvec(v), atol=1e-12)
