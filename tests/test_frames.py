"""NED/FRD <-> ENU/FLU conversions: known vectors and round trips."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tpf_offboard.core import rotations as rot
from tpf_offboard.mavlink import frames as F

angles = st.floats(-3.0, 3.0)
small = st.floats(-1.4, 1.4)


def test_world_vectors_known() -> None:
    # 1 m north, 2 m east, 3 m down -> 2 m east, 1 m north, 3 m down = -3 up
    np.testing.assert_array_equal(F.ned_to_enu([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])
    np.testing.assert_array_equal(F.enu_to_ned([2.0, 1.0, -3.0]), [1.0, 2.0, 3.0])


def test_body_vectors_known() -> None:
    # body rates FRD (p, q, r) -> FLU (p, -q, -r)
    np.testing.assert_array_equal(F.frd_to_flu([0.1, 0.2, 0.3]), [0.1, -0.2, -0.3])
    np.testing.assert_array_equal(F.flu_to_frd([0.1, -0.2, -0.3]), [0.1, 0.2, 0.3])


def test_yaw_known() -> None:
    assert F.yaw_ned_to_enu(0.0) == pytest.approx(math.pi / 2)  # facing north
    assert F.yaw_ned_to_enu(math.pi / 2) == pytest.approx(0.0)  # facing east
    assert F.yaw_enu_to_ned(math.pi) == pytest.approx(-math.pi / 2)  # facing west
    assert abs(F.yaw_ned_to_enu(-math.pi / 2)) == pytest.approx(math.pi)


def test_level_north_quaternion() -> None:
    # level, nose north: NED quaternion identity; internal yaw pi/2
    e = F.euler_enu_flu_from_quat_ned_frd([1.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(e, [0.0, 0.0, math.pi / 2], atol=1e-12)
    q = F.quat_ned_frd_from_euler_enu_flu([0.0, 0.0, math.pi / 2])
    np.testing.assert_allclose(q, [1.0, 0.0, 0.0, 0.0], atol=1e-12)


def test_roll_right_is_roll_right() -> None:
    # right wing down is +roll in both conventions; nose up is +pitch in FRD and -pitch in FLU
    e = F.euler_enu_flu_to_ned_frd([0.2, 0.1, math.pi / 2])
    np.testing.assert_allclose(e, [0.2, -0.1, 0.0], atol=1e-12)


def test_quaternion_composition_matches_matrices() -> None:
    rng = np.random.default_rng(1)
    for _ in range(50):
        e = rng.uniform([-1, -1, -3], [1, 1, 3])
        q_int = F.quat_enu_flu_from_euler(e)
        q_ned = F.quat_enu_flu_to_ned_frd(q_int)
        r_ned = F.rotation_enu_flu_to_ned_frd(rot.euler_zyx_to_rotation(*e))
        np.testing.assert_allclose(rot.quat_to_rotation(q_ned), r_ned, atol=1e-12)
        np.testing.assert_allclose(F.quat_ned_frd_to_enu_flu(q_ned), q_int, atol=1e-12)
        # a body vector maps to the same world direction in both conventions
        v_flu = rng.normal(size=3)
        w_enu = rot.euler_zyx_to_rotation(*e) @ v_flu
        w_ned = rot.quat_to_rotation(q_ned) @ F.flu_to_frd(v_flu)
        np.testing.assert_allclose(F.ned_to_enu(w_ned), w_enu, atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3), st.floats(-1e3, 1e3)))
def test_vector_round_trips(v: tuple[float, float, float]) -> None:
    np.testing.assert_array_equal(F.enu_to_ned(F.ned_to_enu(v)), v)
    np.testing.assert_array_equal(F.flu_to_frd(F.frd_to_flu(v)), v)


@settings(max_examples=200, deadline=None)
@given(small, small, angles)
def test_euler_round_trips(roll: float, pitch: float, yaw: float) -> None:
    e = np.array([roll, pitch, yaw])
    back = F.euler_ned_frd_to_enu_flu(F.euler_enu_flu_to_ned_frd(e))
    np.testing.assert_allclose(back, e, atol=1e-9)
    back_q = F.euler_enu_flu_from_quat_ned_frd(F.quat_ned_frd_from_euler_enu_flu(e))
    np.testing.assert_allclose(back_q, e, atol=1e-9)
    assert F.yaw_ned_to_enu(F.yaw_enu_to_ned(yaw)) == pytest.approx(yaw, abs=1e-12)


def test_bad_quaternion_names_problem() -> None:
    with pytest.raises(ValueError, match="no direction"):
        rot.quat_normalize([0.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="3-vector"):
        F.ned_to_enu([1.0, 2.0])


@settings(max_examples=200, deadline=None)
@given(angles, small, angles)
def test_float_rotation_is_the_model_rotation(roll: float, pitch: float, yaw: float) -> None:
    # the plain-float R is the casadi model's R to the last bit (same products, same order)
    import casadi as ca

    from tpf_offboard.dynamics.models import rotation_zyx

    r, p, y = ca.SX.sym("r"), ca.SX.sym("p"), ca.SX.sym("y")
    model = np.asarray(ca.Function("R", [r, p, y], [rotation_zyx(r, p, y)])(roll, pitch, yaw))
    np.testing.assert_array_equal(rot.euler_zyx_to_rotation(roll, pitch, yaw), model)


@settings(max_examples=200, deadline=None)
@given(angles, small, angles)
def test_float_paths_equal_the_matrix_forms(roll: float, pitch: float, yaw: float) -> None:
    # the telemetry's float paths are the matrix compositions, bit for bit
    R = rot.euler_zyx_to_rotation(roll, pitch, yaw)
    r_ned = F.R_ENU_NED @ R @ F.R_FLU_FRD
    e_ned = F.euler_ned_frd_of_enu_flu(roll, pitch, yaw)
    q_ned = F.quat_ned_frd_of_euler_enu_flu(roll, pitch, yaw)
    assert np.array_equal(np.array(e_ned), rot.rotation_to_euler_zyx(r_ned))
    assert np.array_equal(np.array(q_ned), rot.rotation_to_quat(r_ned))
    np.testing.assert_array_equal(F.euler_enu_flu_to_ned_frd([roll, pitch, yaw]), e_ned)
    np.testing.assert_array_equal(F.quat_ned_frd_from_euler_enu_flu([roll, pitch, yaw]), q_ned)
    np.testing.assert_allclose(rot.quat_to_rotation(q_ned), r_ned, atol=1e-12)


@settings(max_examples=300, deadline=None)
@given(st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3), st.floats(-1e3, 1e3)),
       st.tuples(*[st.floats(-1.0, 1.0)] * 4).filter(lambda q: sum(c * c for c in q) > 1e-3))
def test_companion_float_paths_equal_the_array_forms(
        v: tuple[float, float, float], q: tuple[float, float, float, float]) -> None:
    # the companion converts every telemetry message with these: bit for bit the array forms
    assert np.array_equal(np.array(F.ned_to_enu_floats(v)), F.ned_to_enu(v))
    assert np.array_equal(np.array(F.frd_to_flu_floats(v)), F.frd_to_flu(v))
    assert np.array_equal(np.array(F.quat_ned_frd_to_enu_flu_floats(*q)),
                          F.quat_ned_frd_to_enu_flu(q))
    # and back: FLU->ENU -> FRD->NED -> FLU->ENU is the same rotation
    back = F.quat_enu_flu_to_ned_frd(F.quat_ned_frd_to_enu_flu_floats(*q))
    np.testing.assert_allclose(rot.quat_to_rotation(back), rot.quat_to_rotation(q), atol=1e-12)
