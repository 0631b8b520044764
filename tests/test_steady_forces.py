"""Steady forces along the path (issue 11): the wind's drag on the vehicle, which the law's
model leaves out, must not slow the payload down.

Without anything against it the eta chain of speed mode (eq. 21) settles at a speed error of
about ``k2 d / k1`` for a steady disturbance ``d`` at the level of eta'': in SITL, 2 m/s of wind
along +x stopped the circle's payload where the wind's along-path part made that error the
whole 0.5 m/s. Two remedies: the vehicle force's estimate in the law (the default: its part
across the thrust axis, low-passed) and, optionally, integral action along the path
(``integral.along_pole``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tpf_offboard.analysis.simulate import SimOptions, simulate
from tpf_offboard.control.config import ETA_ORDER, Poles, RefMode, across_thrust, law_gains
from tpf_offboard.control.transverse import DIST_FORCE_QUAD, TransverseController
from tpf_offboard.core import state as S
from tpf_offboard.core.rotations import euler_zyx_to_rotation
from tpf_offboard.dynamics.disturbance import Push
from tpf_offboard.mission.schema import parse_mission

ETA_POLES = {RefMode.SPEED: (-2.0, -2.5, -3.0, -3.5, -4.0),
             RefMode.STOP: (-2.0, -2.5, -3.0, -3.5, -4.0, -4.5),
             RefMode.ACCELERATION: (-2.0, -2.5, -3.0, -3.5)}
XI = (-3.0, -3.5, -4.0, -4.5, -5.0, -5.5)


def _closed_loop_poles(k: np.ndarray) -> np.ndarray:
    """Eigenvalues of the chain ``x_n^(n) = -k . x`` (lowest state first)."""
    n = len(k)
    a = np.eye(n, k=1)
    a[-1, :] = -k
    return np.sort(np.linalg.eigvals(a).real)


@pytest.mark.unit
@pytest.mark.parametrize("mode", list(RefMode))
def test_the_eta_chain_with_its_integrator_has_the_given_poles(mode: RefMode) -> None:
    poles = Poles(xi=XI, zeta=XI, eta=ETA_POLES[mode], mu=(-2.0, -3.0))
    g = law_gains(mode, poles, True, (-1.0, -1.0), along_pole=-0.7)
    n = ETA_ORDER[mode]
    assert np.all(g.k_eta[: 6 - n] == 0.0)
    k = np.r_[g.ki[2], g.k_eta[6 - n:]]  # the integrator is the chain's lowest state
    np.testing.assert_allclose(_closed_loop_poles(k), sorted((*ETA_POLES[mode], -0.7)),
                               rtol=1e-7)
    # the transverse chains are as without it
    plain = law_gains(mode, poles, True, (-1.0, -1.0))
    np.testing.assert_array_equal(g.k_xi, plain.k_xi)
    np.testing.assert_array_equal(g.ki[:2], plain.ki[:2])
    assert plain.ki[2] == 0.0
    np.testing.assert_allclose(_closed_loop_poles(plain.k_eta[6 - n:]), sorted(ETA_POLES[mode]),
                               rtol=1e-7)


@pytest.mark.unit
def test_without_integral_action_there_is_none_along_the_path_either() -> None:
    poles = Poles(xi=XI, zeta=XI, eta=ETA_POLES[RefMode.SPEED], mu=(-2.0, -3.0))
    g = law_gains(RefMode.SPEED, poles, False, (-1.0, -1.0), along_pole=-1.0)
    assert np.all(g.ki == 0.0)


LINE = """path:
  type: line
  start_m: [0.0, 0.0, 1.0]
  direction: [1.0, 0.0, 0.0]
  length_m: 40.0
reference:
  mode: speed
  speed: 0.5
start:
  load_position_m: [0.0, 0.0, 1.0]
duration_s: 30
"""
#: a steady pull on the vehicle along the line, from the start to the end [N]
PULL_N = 0.3


def _speed_error_at_end(along_pole: str) -> float:
    """Mean along-path speed error [m/s] over the last 5 s of an offline flight (rigid plant,
    no noise) with a steady pull against the motion on the vehicle."""
    m = parse_mission(LINE + f"integral:\n  along_pole: {along_pole}\n")
    res = simulate(m, SimOptions(plant="rigid", ideal=True, pushes=(
        Push(body="quad", start_s=0.0, duration_s=60.0, force_n=(-PULL_N, 0.0, 0.0)),)))
    assert res.refusal is None
    t = res.t_s
    late = t >= t[-1] - 5.0
    speed = np.asarray(res.states[late, 3])  # the payload's world x velocity: along the line
    return float(np.mean(speed) - 0.5)


@pytest.mark.unit
def test_a_steady_pull_along_the_path_leaves_no_speed_error() -> None:
    without = _speed_error_at_end("null")
    with_ = _speed_error_at_end("-1.0")
    # the paper's eta chain: a steady error of about k2 d / k1 (d = 0.3 N over both masses, at
    # eta''), here more than the reference speed: the payload goes backwards (-1.25 m/s)
    assert without < -0.5, without
    assert abs(with_) < 2e-3, with_


@pytest.mark.unit
def test_the_vehicle_force_enters_the_law_across_the_thrust_axis_and_slowly() -> None:
    x = np.zeros(S.N_PLANT)
    x[S.ROLL], x[S.PITCH], x[S.YAW] = 0.3, -0.2, 1.1
    f = np.array([0.4, -0.1, 0.7])
    out = across_thrust(x, f)
    # body z of ZYX angles: the rotation matrix's third column
    b3 = euler_zyx_to_rotation(0.3, -0.2, 1.1)[:, 2]
    assert abs(float(out @ b3)) < 1e-15
    np.testing.assert_allclose(out + float(f @ b3) * b3, f, rtol=0, atol=1e-15)
    # level: the horizontal part alone
    np.testing.assert_allclose(across_thrust(np.zeros(S.N_PLANT), f), [0.4, -0.1, 0.0],
                               rtol=0, atol=1e-15)

    m = parse_mission(LINE)
    c = TransverseController(path=m.path, params=m.vehicle, reference=m.reference,
                             poles=m.poles, compensation=m.compensation, backend="casadi",
                             dt_s=1.0 / m.control_rate_hz)
    x18 = m.initial_state()
    bias = np.r_[np.zeros(3), 0.2, 0.0, 0.5]  # on the vehicle: horizontal and along thrust
    for _ in range(round(0.3 * m.control_rate_hz)):  # one time constant
        c.compensate(x18, m.vehicle.hover_tension_n, bias, m.vehicle.cable_length_m)
    quad = c.disturbance[DIST_FORCE_QUAD]
    assert quad[0] == pytest.approx(0.2 * (1.0 - math.exp(-1.0)), rel=1e-9)
    assert abs(quad[2]) < 1e-12  # the vehicle hangs level at the start: thrust along z
