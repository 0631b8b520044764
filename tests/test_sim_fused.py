"""The vehicle's fused steps (rate loop, actuation, drag and, where the plant's mode allows, the
RK4 step in one compiled call) against the step by step path, which evaluates the same pieces
one call each: the same flight to the last bit."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tpf_sim.px4 import FlightMode
from tpf_sim.setpoints import Setpoint
from tpf_sim.vehicle import SimVehicle, VehicleConfig

from tpf_offboard.core.compiled import find_compiler
from tpf_offboard.core.params import default_vehicle
from tpf_offboard.dynamics.disturbance import Push, WindConfig
from tpf_offboard.dynamics.models import hover_state

P = default_vehicle()

pytestmark = pytest.mark.skipif(find_compiler() is None, reason="no C compiler")


def _fly(cfg: VehicleConfig, fused: bool) -> tuple[list[np.ndarray], list[tuple], dict]:
    v = SimVehicle(cfg, P, hover_state(P, (0.0, 0.0, 2.0)))
    if not fused:
        v._fused = None
    assert (v._fused is not None) == fused
    v.autopilot.mode = FlightMode.OFFBOARD
    states, msgs = [], []
    hover = P.hover_thrust_n
    for k in range(1500):  # 7.5 s at 200 Hz
        t = k * 0.005
        thrust = 0.05 * hover if 2.0 < t < 2.12 else hover * (1.0 + 0.1 * math.sin(3 * t))
        rates = np.array([0.8 * math.sin(2 * t), 0.8 * math.cos(1.7 * t), 0.3])
        v.autopilot.on_setpoint(Setpoint("rates", thrust, rate_sp_flu_rad_s=rates), v.t_us)
        if k == 700:  # new gains mid-flight
            v.param_set.set("MC_ROLLRATE_P", 0.3)
            v.rate_pid.set_gains(v._gains_from_params())
        v.advance(v.control_steps)
        states.append(np.r_[v.plant.state, v.plant.applied_input, v.plant.tension_n,
                            v.rate_pid.state()])
        msgs += [(o.msg.get_type(), *[repr(getattr(o.msg, f)) for f in o.msg.get_fieldnames()])
                 for o in v.pop_due()]
    return states, msgs, {**v.plant_summary(), **vars(v.plant.counters)}


@pytest.mark.parametrize("cfg", [
    VehicleConfig(start="hover"),
    VehicleConfig(start="hover", motor_time_constant_s=0.02, saturate=True,
                  wind=WindConfig(steady_m_s=(2.0, -1.0, 0.0), gust_std_m_s=0.8),
                  pushes=(Push("load", 1.0, 0.5, (0.4, 0.0, 0.1)),
                          Push("quad", 1.2, 0.5, (0.0, -0.5, 0.0)),
                          Push("quad", 1.4, 0.1, (0.2, 0.0, 0.0))), seed=5),
    VehicleConfig(start="hover", motor_time_constant_s=0.0, saturate=False,
                  wind=WindConfig(quad_drag_n_s2_m2=0.0, load_drag_n_s2_m2=0.0)),
    VehicleConfig(plant="paper", start="hover", motor_time_constant_s=0.02,
                  wind=WindConfig(steady_m_s=(1.0, 0.5, 0.0), gust_std_m_s=0.5),
                  pushes=(Push("load", 1.0, 0.5, (0.4, 0.0, 0.1)),), seed=3),
], ids=["default", "wind-pushes-lag", "bare", "paper"])
def test_fused_step_is_the_step_by_step_path(cfg: VehicleConfig) -> None:
    a_states, a_msgs, a_sum = _fly(cfg, fused=True)
    b_states, b_msgs, b_sum = _fly(cfg, fused=False)
    assert a_sum == b_sum
    if cfg.plant == "rigid":  # the hybrid logic ran: the pieces kernel while slack
        assert a_sum["slack_events"] >= 1 and a_sum["retaut_events"] >= 1
    for k, (a, b) in enumerate(zip(a_states, b_states, strict=True)):
        np.testing.assert_array_equal(a, b, err_msg=f"period {k}")
    assert a_msgs == b_msgs


def test_fused_step_takes_every_mode_of_the_rigid_cable() -> None:
    # slack: the pieces kernel (rate loop, actuation, drag) and the plant's own slack step
    v = SimVehicle(VehicleConfig(start="hover"), P, hover_state(P, (0.0, 0.0, 2.0)))
    w = SimVehicle(VehicleConfig(start="hover"), P, hover_state(P, (0.0, 0.0, 2.0)))
    w._fused = None
    assert v._fused is not None
    for veh in (v, w):
        veh.plant.taut = False
        veh.autopilot.mode = FlightMode.OFFBOARD
        veh.autopilot.on_setpoint(Setpoint("rates", 0.5 * P.hover_thrust_n,
                                           rate_sp_flu_rad_s=np.array([0.3, -0.2, 0.1])),
                                  veh.t_us)
        veh.advance(50)
    assert v.plant.counters.steps == 50
    np.testing.assert_array_equal(v.plant.state, w.plant.state)
    np.testing.assert_array_equal(v.plant.applied_input, w.plant.applied_input)
    assert v.rate_pid.state() == w.rate_pid.state()
