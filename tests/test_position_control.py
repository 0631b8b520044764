"""The hold/land position controller (used by the plant's autopilot and the companion's
take-off, lift and landing phases): equilibrium, directions, limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tpf_offboard.control.position import PositionController, PositionGains
from tpf_offboard.core import state as S
from tpf_offboard.core.params import default_vehicle


def _state(pos: tuple[float, float, float], euler: tuple[float, float, float] = (0, 0, 0),
           vel: tuple[float, float, float] = (0, 0, 0)) -> np.ndarray:
    x = np.zeros(S.N_PLANT)
    x[S.QUAD_POS], x[S.QUAD_VEL], x[S.EULER] = pos, vel, euler
    return x


@pytest.mark.parametrize("yaw", [0.0, 1.0, -2.5])
def test_hover_at_the_target_is_an_equilibrium(yaw: float) -> None:
    p = default_vehicle()
    c = PositionController(p)
    c.hold(np.array([1.0, 2.0, 3.0]), yaw)
    cmd = c.update(_state((1.0, 2.0, 3.0), (0.0, 0.0, yaw)), 0.005)
    assert cmd.thrust_n == pytest.approx(p.total_mass_kg * p.gravity_m_s2, rel=1e-12)
    assert np.abs(cmd.rate_sp_flu_rad_s).max() < 1e-12


def test_a_target_ahead_tilts_towards_it_and_a_heading_error_turns() -> None:
    p = default_vehicle()
    c = PositionController(p)
    c.hold(np.array([2.0, 0.0, 1.0]), 0.0)
    cmd = c.update(_state((0.0, 0.0, 1.0)), 0.005)
    # +x world (= +x body at zero yaw) needs a nose-down pitch: positive FLU pitch rate
    assert cmd.rate_sp_flu_rad_s[1] > 0.1
    assert abs(cmd.rate_sp_flu_rad_s[0]) < 1e-12 and abs(cmd.rate_sp_flu_rad_s[2]) < 1e-12
    c.hold(np.array([0.0, 0.0, 1.0]), 0.3)
    cmd = c.update(_state((0.0, 0.0, 1.0)), 0.005)
    np.testing.assert_allclose(cmd.rate_sp_flu_rad_s, [0.0, 0.0, PositionGains().k_yaw
                                                       * math.sin(0.3)], atol=1e-12)


def test_limits_hold_far_from_the_target() -> None:
    p = default_vehicle()
    g = PositionGains()
    c = PositionController(p, g)
    c.hold(np.array([100.0, -80.0, 50.0]), math.pi)
    for euler in [(0.0, 0.0, 0.0), (0.5, -0.4, 2.0)]:
        cmd = c.update(_state((0.0, 0.0, 1.0), euler), 0.005)
        assert np.abs(cmd.rate_sp_flu_rad_s).max() <= g.max_rate_rad_s + 1e-12
        assert 0.0 <= cmd.thrust_n <= p.max_thrust_n


def test_landing_descends_at_the_set_speed() -> None:
    p = default_vehicle()
    c = PositionController(p)
    c.land(np.array([0.0, 0.0, 0.0]), 0.0, 0.4)
    sinking = c.update(_state((0.0, 0.0, 2.0), vel=(0.0, 0.0, -0.4)), 0.005)
    c.reset()
    still = c.update(_state((0.0, 0.0, 2.0)), 0.005)
    # descending at the set speed needs hover thrust; at rest it starts the descent
    assert sinking.thrust_n == pytest.approx(p.total_mass_kg * p.gravity_m_s2, rel=1e-9)
    assert still.thrust_n < sinking.thrust_n


def test_swing_damping_follows_the_payload_only_when_asked() -> None:
    """With ``damp_swing`` the vehicle accelerates with the payload's velocity relative to it
    (r'' = -(g/L) r - k r' for the relative offset r: the pendulum's swing decays); without it,
    or with k = 0 (the plant's position mode), the payload's velocity does not enter."""
    p = default_vehicle()
    x = _state((0.0, 0.0, 1.0))
    x[S.LOAD_POS] = (0.0, 0.0, 0.6)
    x[S.LOAD_VEL] = (0.2, -0.1, 0.0)
    damped = PositionController(p, PositionGains(k_swing_xy=1.5))
    plain = PositionController(p)
    for c in (damped, plain):
        c.hold(np.array([0.0, 0.0, 1.0]), 0.0)
    off = damped.update(x, 0.005).rate_sp_flu_rad_s
    np.testing.assert_allclose(off, plain.update(x, 0.005, damp_swing=True).rate_sp_flu_rad_s,
                               atol=1e-15)
    assert np.abs(off).max() < 1e-12  # at the target, at rest: nothing to do
    on = damped.update(x, 0.005, damp_swing=True).rate_sp_flu_rad_s
    # towards +x (nose down: positive FLU pitch rate) and -y (right: positive roll rate); the
    # heading hardly moves (the attitude error of a diagonal tilt has a small yaw part)
    assert on[1] > 0.05 and on[0] > 0.02 and abs(on[2]) < 0.01 * on[1]
