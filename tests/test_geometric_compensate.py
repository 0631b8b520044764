"""The geometric law takes the estimator's external forces as feedforward
(:meth:`~tpf_offboard.control.geometric.GeometricController.compensate`, the
``PathFollowingController`` contract the companion calls)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from tpf_offboard.control.config import Compensation, Reference, RefMode
from tpf_offboard.control.factory import make_controller
from tpf_offboard.control.geometric import GeometricController
from tpf_offboard.dynamics.plant import CablePlant
from tpf_offboard.mission.schema import Mission, load_mission

MISSIONS = Path(__file__).resolve().parent.parent / "missions"
#: a constant push on the payload and one on the vehicle (world z-up [N])
FORCE_LOAD_N = np.array([0.1, -0.05, 0.05])
FORCE_QUAD_N = np.array([0.0, 0.1, 0.0])
SECONDS = 20.0


@pytest.fixture(scope="module")
def held() -> Mission:
    """The circle mission held still on the path (speed 0), no integral action (it would take
    a steady offset out by itself), the force compensation on."""
    m = load_mission(MISSIONS / "circle.yaml")
    return dataclasses.replace(m, start_load_position_m=(1.0, 0.0, 0.3),
                               reference=Reference(mode=RefMode.SPEED, speed=0.0),
                               integral=False,
                               # the true forces, whole (the default leaves out the vehicle
                               # force's part along the thrust axis, where the estimate errs)
                               compensation=Compensation(payload_force=True, vehicle_force=True,
                                                         vehicle_force_across_thrust=False))


def _settled_offset_m(m: Mission, feed: bool) -> float:
    """|x_l - x_d| after SECONDS on the rigid plant, no noise, nominal parameters, under the
    constant forces; with ``feed`` the true forces go through ``compensate`` every step."""
    c = make_controller(m, "geometric")
    assert isinstance(c, GeometricController)
    dt = 1.0 / m.control_rate_hz
    plant = CablePlant(m.vehicle, model="rigid", dt_s=dt / 5, state=m.initial_state())
    u = np.zeros(4)
    forces = np.r_[FORCE_LOAD_N, FORCE_QUAD_N]
    for _ in range(round(SECONDS / dt)):
        if feed:
            c.compensate(plant.state, m.vehicle.hover_tension_n, forces,
                         m.vehicle.cable_length_m)
        cmd = c.step(plant.state)
        u[:3], u[3] = cmd.torque_nm, cmd.thrust_n
        plant.step_held(u, 5, FORCE_LOAD_N, FORCE_QUAD_N)
    e = c.last_errors
    assert e is not None
    return float(np.linalg.norm(e.e_x_m))


@pytest.mark.unit
def test_force_feedforward_removes_the_steady_offset(held: Mission) -> None:
    """Without the estimates the forces hold the payload off its point (tens of cm: the
    payload force acts through the cable's tilt, (m_q + m_l)/m_l times on the payload loop);
    with them fed in, the offset is below 1 % of that (below 1 mm)."""
    without = _settled_offset_m(held, feed=False)
    with_ff = _settled_offset_m(held, feed=True)
    assert without > 0.05
    assert with_ff < 0.01 * without
    assert with_ff < 1e-3


@pytest.mark.unit
def test_compensation_off_or_reset_is_the_paper_law(held: Mission) -> None:
    """With both forces off the forces are ignored; ``reset`` restores the nominal
    constants (no force, the design cable): the command is then the uncompensated one."""
    ref = make_controller(held, "geometric")
    x = held.initial_state()
    x[0] += 0.02
    want = ref.step(x)
    off = make_controller(dataclasses.replace(held, compensation=Compensation(
        payload_force=False, vehicle_force=False, cable_length=False)), "geometric")
    off.compensate(x, 2.0, np.r_[FORCE_LOAD_N, FORCE_QUAD_N], 0.5)
    got = off.step(x)
    assert got.thrust_n == pytest.approx(want.thrust_n, rel=1e-12)
    np.testing.assert_allclose(got.torque_nm, want.torque_nm, rtol=1e-10, atol=1e-13)
    on = make_controller(held, "geometric")
    on.compensate(x, 2.0, np.r_[FORCE_LOAD_N, FORCE_QUAD_N], 0.5)
    assert abs(on.step(x).thrust_n - want.thrust_n) > 1e-3  # the estimates act
    on.reset()
    got = on.step(x)
    assert got.thrust_n == pytest.approx(want.thrust_n, rel=1e-12)
    np.testing.assert_allclose(got.torque_nm, want.torque_nm, rtol=1e-10, atol=1e-13)


@pytest.mark.unit
def test_vehicle_force_off_ignores_the_vehicle_estimate(held: Mission) -> None:
    """The default (payload force on, vehicle force off): the vehicle's force estimate does not
    change the command, the payload's does."""
    x = held.initial_state()
    x[0] += 0.02
    payload_only = dataclasses.replace(held, compensation=Compensation(
        payload_force=True, vehicle_force=False, cable_length=False))
    a = make_controller(payload_only, "geometric")
    a.compensate(x, 2.0, np.r_[FORCE_LOAD_N, FORCE_QUAD_N], 0.5)
    b = make_controller(payload_only, "geometric")
    b.compensate(x, 2.0, np.r_[FORCE_LOAD_N, 0.0, 0.0, 0.0], 0.5)
    ua, ub = a.step(x), b.step(x)
    assert ua.thrust_n == pytest.approx(ub.thrust_n, rel=1e-12)
    np.testing.assert_allclose(ua.torque_nm, ub.torque_nm, rtol=1e-10, atol=1e-13)
    c = make_controller(payload_only, "geometric")
    c.compensate(x, 2.0, np.zeros(6), 0.5)
    assert abs(c.step(x).thrust_n - ua.thrust_n) > 1e-3  # the payload's force acts
