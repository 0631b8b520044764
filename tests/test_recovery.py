"""The large-signal supervisor and its recovery law (tpf_offboard.control.recovery): the switching
logic without sockets, the recovery law's limits, and an offline push on the rigid plant with
noise (docs/control-in-the-large.md, section 6)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from tpf_offboard.analysis.simulate import SimOptions, simulate
from tpf_offboard.control.config import Recovery
from tpf_offboard.control.factory import make_controller
from tpf_offboard.control.recovery import ChainErrors, ForceJump, Mode, RecoveryLaw, Supervisor
from tpf_offboard.control.transverse import ControllerRefusal, TransverseController
from tpf_offboard.core import state as S
from tpf_offboard.dynamics.disturbance import Push
from tpf_offboard.mission.schema import MissionError, load_mission

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[1]
SMALL = ChainErrors(0.01, 0.01, 0.05)


def test_supervisor_leaves_on_chain_error_and_tilt_but_not_during_the_approach() -> None:
    cfg = Recovery(trigger_error_m=0.06, arm_error_m=0.03, trigger_tilt_rad=math.radians(20.0))
    sup = Supervisor(cfg)
    # the approach and its transient: the chains start wherever the payload hangs; until
    # they have converged (below 3 cm after the approach) neither trigger counts
    assert sup.follow_step(1.0, math.radians(5.0), ChainErrors(0.3, 0, 0), approaching=True) \
        is None
    assert sup.follow_step(1.0, math.radians(5.0), ChainErrors(0.02, 0, 0), approaching=True) \
        is None
    assert sup.follow_step(1.5, math.radians(5.0), ChainErrors(0.2, 0, 0)) is None
    assert not sup.armed
    assert sup.follow_step(1.6, math.radians(5.0), ChainErrors(0.029, 0, 0)) is None
    assert sup.armed
    assert sup.follow_step(1.7, math.radians(5.0), ChainErrors(0.059, 0, 0)) is None
    sw = sup.follow_step(2.0, math.radians(5.0), ChainErrors(0.061, 0, 0))
    assert sw is not None and sw.to is Mode.RECOVER and "6.1 cm > 6.0 cm" in sw.why
    assert sup.mode is Mode.RECOVER
    sup.reset()
    assert sup.follow_step(3.0, math.radians(20.5), SMALL, approaching=True) is None
    assert sup.follow_step(3.1, 0.0, ChainErrors(0.01, 0, 0)) is None  # arms
    sw = sup.follow_step(3.2, math.radians(20.5), SMALL)
    assert sw is not None and "tilt 20.5 deg > 20.0 deg" in sw.why
    sup.reset()
    sup.follow_step(3.5, 0.0, ChainErrors(0.01, 0, 0))
    sw = sup.follow_step(4.0, 0.0, ChainErrors(math.nan, 0, 0))
    assert sw is not None  # a NaN error is not "inside"
    assert [s.t_s for s in sup.switches] == [2.0, 3.2, 4.0]
    off = Supervisor(dataclasses.replace(cfg, enabled=False))
    assert off.follow_step(1.0, 1.0, ChainErrors(1.0, 0, 0)) is None
    assert off.refused(1.0, "near singular") is None


def test_supervisor_returns_only_after_everything_was_small_for_the_hold_time() -> None:
    cfg = Recovery(reentry_hold_s=0.5)
    sup = Supervisor(cfg)
    sup.refused(0.0, "decoupling matrix near singular")
    assert sup.mode is Mode.RECOVER and "law refused" in sup.switches[-1].why
    t = 0.0
    # calm for 0.4 s, then one sample with the payload too fast: the hold starts over
    for _ in range(80):
        assert sup.recover_step(t, 0.01, 0.02, 0.05, SMALL) is None
        t += 0.005
    assert sup.recover_step(t, 0.01, 0.5, 0.05, SMALL) is None
    back = None
    steps = 0
    while back is None:
        t += 0.005
        steps += 1
        back = sup.recover_step(t, 0.01, 0.02, 0.05, SMALL)
    assert back.to is Mode.FOLLOW and sup.mode is Mode.FOLLOW
    assert steps * 0.005 == pytest.approx(0.5, abs=0.006)
    # each condition alone keeps it recovering
    for args in ((0.03, 0.02, 0.05, SMALL), (0.01, 0.2, 0.05, SMALL),
                 (0.01, 0.02, math.radians(15.0), SMALL),
                 (0.01, 0.02, 0.05, ChainErrors(0.01, 0.2, 0.05)),
                 (0.01, 0.02, 0.05, ChainErrors(0.01, 0.01, 0.8))):
        s = Supervisor(cfg)
        s.refused(0.0, "x")
        assert all(s.recover_step(0.005 * k, *args) is None for k in range(400))


def test_force_jump_is_the_departure_from_a_slow_mean() -> None:
    dt = 0.005
    fj = ForceJump(1.0, dt)
    assert fj.update(np.array([0.3, -0.1, 0.05])) == 0.0  # the first estimate starts the mean
    for _ in range(2000):  # 10 s: the mean has the steady force (wind) to 1e-4 N
        fj.update(np.array([0.3, -0.1, 0.05]))
    assert fj.update(np.array([0.3, -0.1, 0.05])) < 1e-4
    # a step of 0.2 N shows whole at once, then fades with the mean's time constant (1 s)
    assert fj.update(np.array([0.5, -0.1, 0.05])) == pytest.approx(0.2, abs=1e-4)
    for _ in range(200):
        jump = fj.update(np.array([0.5, -0.1, 0.05]))
    assert jump == pytest.approx(0.2 * math.exp(-1.0), rel=1e-3)
    # a ramp of 0.1 N/s (a wind that grows) stays near 0.1 N/s times the time constant
    fj.reset()
    f = np.zeros(3)
    for k in range(4000):
        f[1] = 0.1 * k * dt
        jump = fj.update(f)
    assert jump == pytest.approx(0.1, rel=0.01)


def test_supervisor_leaves_on_a_force_jump_once_armed_and_stays_armed_at_a_hand_back() -> None:
    cfg = Recovery(trigger_force_n=0.15)
    sup = Supervisor(cfg)
    # not while the approach is under way, nor before the chains have converged
    assert sup.follow_step(1.0, 0.0, ChainErrors(0.2, 0, 0), True, force_jump_n=0.5) is None
    assert sup.follow_step(1.1, 0.0, ChainErrors(0.05, 0, 0), force_jump_n=0.5) is None
    assert sup.follow_step(1.2, 0.0, ChainErrors(0.01, 0, 0), force_jump_n=0.149) is None
    assert sup.armed
    sw = sup.follow_step(1.3, 0.0, ChainErrors(0.01, 0, 0), force_jump_n=0.16)
    assert sw is not None and sw.to is Mode.RECOVER
    assert "payload force jumped 0.16 N > 0.15 N" in sw.why
    assert not sup.armed
    # the hand-back: armed at once, also while the paper's law's short approach runs
    t = 1.3
    while sup.mode is Mode.RECOVER:
        t += 0.005
        sup.recover_step(t, 0.01, 0.02, 0.05, SMALL)
    assert sup.armed
    sw = sup.follow_step(t + 0.005, 0.0, ChainErrors(0.04, 0, 0), True, force_jump_n=0.2)
    assert sw is not None and sw.to is Mode.RECOVER
    # a new flight (reset) starts disarmed; None turns the force trigger off
    sup.reset()
    assert not sup.armed
    off = Supervisor(dataclasses.replace(cfg, trigger_force_n=None))
    off.follow_step(1.0, 0.0, ChainErrors(0.01, 0, 0))
    assert off.armed and off.follow_step(1.1, 0.0, SMALL, force_jump_n=10.0) is None


def _hover(params: object, target: np.ndarray) -> np.ndarray:
    x = np.zeros(S.N_PLANT)
    x[S.LOAD_POS] = target
    x[S.QUAD_POS] = target + np.array([0.0, 0.0, params.cable_length_m])  # type: ignore[attr-defined]
    return x


def test_recovery_law_holds_a_hanging_payload_and_clamps_the_tilt() -> None:
    m = load_mission(ROOT / "missions" / "circle.yaml")
    p = m.vehicle
    cfg = Recovery(max_tilt_rad=math.radians(30.0))
    law = RecoveryLaw(p, cfg, 0.005)
    target = np.array([1.0, 0.0, 0.3])
    law.start(target, 0.0)
    cmd = law.step(_hover(p, target))
    assert cmd.thrust_n == pytest.approx(p.hover_thrust_n, rel=1e-9)
    np.testing.assert_allclose(cmd.torque_nm, 0.0, atol=1e-12)
    assert not cmd.saturated
    # 2 m off: the demanded thrust direction is clamped, the torque within the limit
    law.start(target + np.array([2.0, 0.0, 0.0]), 0.0)
    cmd = law.step(_hover(p, target))
    assert cmd.saturated
    assert np.all(np.abs(cmd.torque_nm) <= p.max_torque_nm)
    assert 0.0 < cmd.thrust_n <= p.max_thrust_n


def _push_flight(recovery: bool) -> dict[str, object]:
    m = load_mission(ROOT / "missions" / "circle.yaml")
    env = dataclasses.replace(m.envelope,
                              recovery=dataclasses.replace(m.envelope.recovery, enabled=recovery))
    m = dataclasses.replace(m, envelope=env)
    r = simulate(m, SimOptions(plant="rigid", duration_s=40.0, seed=0,
                               pushes=(Push("load", 26.0, 2.0, (0.5, 0.0, 0.0)),)))
    s = dict(r.summary)
    tilt = np.maximum(np.abs(r.states[:, S.ROLL]), np.abs(r.states[:, S.PITCH]))
    s["tilt_max_deg"] = float(np.degrees(tilt.max())) if len(tilt) else math.nan
    return s


def test_offline_push_of_half_a_newton_ends_without_refusal_with_the_supervisor() -> None:
    """Rigid plant, default perturbations and sensor noise, circle, 0.5 N on the payload along
    +x for 2 s at t = 26 s. The paper's law alone refuses (80 deg); with the supervisor the
    recovery law takes it, keeps the tilt below 35 deg, and the payload is back on the path.
    Measured (seed 0): peak 27.7 cm, tilt 23.5 deg, back within 2 cm 5.75 s after the push,
    final error 0.04 cm with the planner (offline there is no estimator: it plans with the
    recovery law's observer; docs/control-in-the-large.md section 21); 35.6 cm, 14.7 deg,
    5.6 s, 0.07 cm with the chain alone (36.3 cm, 24.1 deg, 6.3 s before section 18 of
    docs/control-in-the-large.md, without the velocity lead and the holding clamp; 36.2 cm,
    24.0 deg, 6.5 s before section 17, the integrators everywhere; 46.5 cm, 26.8 deg, 9.3 s, 0.21 cm
    before section 16: the observer at 10 rad/s, the clamp at 30 deg)."""
    paper = _push_flight(recovery=False)
    assert paper["refusal"] is not None and "exceeds" in str(paper["refusal"])
    s = _push_flight(recovery=True)
    assert s["refusal"] is None
    assert s["simulated_s"] == pytest.approx(40.0, abs=0.01)
    assert float(s["tilt_max_deg"]) <= 35.0  # type: ignore[arg-type]
    assert float(s["cross_track_peak_m"]) <= 0.5  # type: ignore[arg-type]
    assert s["recovered_after_s"] is not None
    assert float(s["cross_track_final_m"]) <= 0.02  # type: ignore[arg-type]


def test_recovery_section_is_validated_with_file_line_and_key(tmp_path: Path) -> None:
    src = (ROOT / "missions" / "circle.yaml").read_text(encoding="utf-8")
    bad = tmp_path / "m.yaml"
    bad.write_text(src + "recovery:\n  max_tilt_deg: 50\n", encoding="utf-8")
    with pytest.raises(MissionError, match=r"m\.yaml:\d+: recovery\.max_tilt_deg: 50"):
        load_mission(bad)
    bad.write_text(src + "recovery:\n  reentry_error_m: 0.1\n", encoding="utf-8")
    with pytest.raises(MissionError, match=r"recovery\.reentry_error_m: 0\.1 m must be below"):
        load_mission(bad)
    bad.write_text(src + "recovery:\n  horizontal_pole_factors: [-1, -2, 3, -4, -5]\n",
                   encoding="utf-8")
    with pytest.raises(MissionError, match=r"recovery\.horizontal_pole_factors"):
        load_mission(bad)
    ok = tmp_path / "ok.yaml"
    ok.write_text(src + "recovery:\n  enabled: false\n  trigger_error_m: 0.1\n",
                  encoding="utf-8")
    rec = load_mission(ok).envelope.recovery
    assert not rec.enabled and rec.trigger_error_m == 0.1
    bad.write_text(src + "recovery:\n  vehicle_velocity_lead_s: -0.1\n", encoding="utf-8")
    with pytest.raises(MissionError, match=r"m\.yaml:\d+: recovery\.vehicle_velocity_lead_s"):
        load_mission(bad)
    ok.write_text(src + "recovery:\n  hold_max_tilt_deg: null\n  vehicle_velocity_lead_s: 0\n"
                  "  max_velocity_gain_ratio: null\n", encoding="utf-8")
    rec = load_mission(ok).envelope.recovery
    assert rec.hold_max_tilt_rad is None and rec.vehicle_velocity_lead_s == 0.0
    ok.write_text(src + "recovery:\n  hold_max_tilt_deg: 15\n", encoding="utf-8")
    rec = load_mission(ok).envelope.recovery
    assert rec.hold_max_tilt_rad == pytest.approx(math.radians(15.0), rel=1e-15)
    assert rec.trigger_force_n == 0.15 and rec.trigger_force_mean_s == 1.0
    bad.write_text(src + "recovery:\n  trigger_force_n: -0.2\n", encoding="utf-8")
    with pytest.raises(MissionError, match=r"m\.yaml:\d+: recovery\.trigger_force_n"):
        load_mission(bad)
    ok.write_text(src + "recovery:\n  trigger_force_n: null\n  trigger_force_mean_s: 2\n",
                  encoding="utf-8")
    rec = load_mission(ok).envelope.recovery
    assert rec.trigger_force_n is None and rec.trigger_force_mean_s == 2.0


def _at(x: np.ndarray, load_pos_m: tuple[float, float, float]) -> np.ndarray:
    y = x.copy()
    y[S.LOAD_POS] = load_pos_m
    return y


def test_the_recovery_gives_up_off_the_path_not_along_it() -> None:
    """The recovery law holds a point of the path; a push along the path carries the payload
    away from that point but not off the path (the 1 N vehicle push of the hover-start suite:
    1.0 m from the target, 0.33 m from the path, which used to end the flight). It gives up
    only when the payload is beyond ``abort_error_m`` from the target and from the path."""
    m = load_mission(ROOT / "missions" / "circle.yaml")
    c = make_controller(m)
    assert isinstance(c, TransverseController)
    x = m.initial_state()
    limit = c.envelope.recovery.abort_error_m
    # the hand-over as after a refusal of the law at a finite state, at the circle's point at
    # angle 0 (at rest: the target is that point)
    assert c.supervisor.refused(0.0, "test") is not None
    c._start_recovery(_at(x, (1.0, 0.0, 0.3)))
    assert c.recovery_law.target_m is not None
    # on the path, diametrically across (2 m from the target): no refusal
    c.step(_at(x, (-1.0, 0.0, 0.3)))
    # 1.3 m above the path point: refused, naming both distances
    with pytest.raises(ControllerRefusal, match=r"1\.30 m from the path and .* from its target"):
        c.step(_at(x, (1.0, 0.0, 0.3 + limit + 0.3)))


def test_the_recovery_hands_back_on_the_path_anywhere_along_it() -> None:
    """On the path, slow and calm for ``reentry_hold_s``, the recovery hands back to the paper's
    law wherever along the path the payload is (its references are re-planned from there): 17 cm
    along the circle from the hold point it does, 3 cm off the path at the hold point it does
    not. (Waiting for the hold point held the x 0.5 N push 1.1 s longer.)"""
    m = load_mission(ROOT / "missions" / "circle.yaml")
    p = m.vehicle
    c = make_controller(m)
    assert isinstance(c, TransverseController)
    assert c.supervisor.refused(0.0, "test") is not None
    c._start_recovery(_hover(p, np.array([1.0, 0.0, 0.3])))  # at rest: held there
    np.testing.assert_allclose(c.recovery_law.target_m, (1.0, 0.0, 0.3), atol=1e-9)
    periods = round(c.envelope.recovery.reentry_hold_s / c.dt_s) + 5
    off_path = _hover(p, np.array([1.03, 0.0, 0.3]))
    for _ in range(periods):
        c.step(off_path)
    assert c.mode is Mode.RECOVER
    along = math.radians(10.0)  # 17.4 cm of the 1 m circle
    on_path = _hover(p, np.array([math.cos(along), math.sin(along), 0.3]))
    for _ in range(periods):
        c.step(on_path)
    assert c.mode is Mode.FOLLOW
    assert "from the path" in c.supervisor.switches[-1].why


@pytest.mark.parametrize("planner", [True, False])
def test_the_force_trigger_counts_after_a_hand_back_and_only_with_the_planner(
        planner: bool) -> None:
    """After a hand-back the triggers stay armed and the force trigger's mean starts at the
    force then: a jump of 0.3 N of the estimated payload force hands over at once where the
    planner flies the recovery; without it (real time by default: the chain) the force does not
    count (the chain, handed a push that early, did worse; docs/control-in-the-large.md 22)."""
    m = load_mission(ROOT / "missions" / "circle.yaml")
    p = m.vehicle
    c = make_controller(m)
    assert isinstance(c, TransverseController)
    if not planner:
        c.recovery_law.drop_planner()
    assert c.supervisor.refused(0.0, "test") is not None
    x = _hover(p, np.array([1.0, 0.0, 0.3]))
    c._start_recovery(x)
    steady = np.zeros(6)
    steady[:3] = (0.05, -0.02, 0.0)  # a wind's steady force: the new normal at the hand-back
    while c.mode is Mode.RECOVER:
        c.compensate(x, p.hover_tension_n, steady, p.cable_length_m)
        c.step(x)
    assert c.supervisor.armed
    for _ in range(3):  # the steady force: no jump
        c.compensate(x, p.hover_tension_n, steady, p.cable_length_m)
        c.step(x)
    assert c.mode is Mode.FOLLOW and c.force_jump_n < 1e-9
    pushed = steady + np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.0])
    c.compensate(x, p.hover_tension_n, pushed, p.cable_length_m)
    assert c.force_jump_n == pytest.approx(0.3, abs=1e-9)
    c.step(x)
    if planner:
        assert c.mode is Mode.RECOVER
        assert c.supervisor.switches[-1].why == "payload force jumped 0.30 N > 0.15 N"
    else:
        assert c.mode is Mode.FOLLOW


def test_the_holding_chain_is_never_faster_than_the_attitude_loop() -> None:
    """The recovery law holds on the mission's factors times sqrt(g / L), scaled down only where
    their sum (the law's feedback of the vehicle's velocity, through the payload's jerk) would
    exceed ``max_velocity_gain_ratio`` times the attitude gain: the circle's 0.4 m cable (sum
    15.8 1/s) is scaled to 13.2 1/s, a 2 m cable (7.1 1/s) is not; ``None`` keeps the poles as
    given. It arrests on the poles as given."""
    from tpf_offboard.control.recovery import hold_poles

    cfg = Recovery()
    assert cfg.max_velocity_gain_ratio is not None
    limit = cfg.max_velocity_gain_ratio * cfg.attitude_gain_1_s
    circle = load_mission(ROOT / "missions" / "circle.yaml").vehicle
    for p, scaled in ((circle, True), (circle.replace(cable_length_m=2.0), False)):
        pendulum = math.sqrt(p.gravity_m_s2 / p.cable_length_m)
        given = [pendulum * f for f in cfg.horizontal_pole_factors]
        poles = hold_poles(p, cfg)
        total = sum(abs(x) for x in poles)
        assert total <= limit * (1 + 1e-12)
        if scaled:
            assert sum(abs(x) for x in given) > limit
            assert total == pytest.approx(limit, rel=1e-12)
            ratios = [a / b for a, b in zip(poles, given, strict=True)]
            assert max(ratios) - min(ratios) < 1e-12  # one scale for all: the shape kept
        else:
            np.testing.assert_allclose(poles, given, rtol=1e-15)
        off = hold_poles(p, dataclasses.replace(cfg, max_velocity_gain_ratio=None))
        np.testing.assert_allclose(off, given, rtol=1e-15)
        # it arrests on the poles as given (its stop time from their second slowest)
        law = RecoveryLaw(p, cfg, 0.005)
        np.testing.assert_allclose(law.arrest_poles, given, rtol=1e-15)
        assert law.hold_poles == poles
        assert law.stop_time_s == pytest.approx(1.0 / sorted(abs(x) for x in given)[1])


def test_the_law_arrests_on_the_given_poles_and_holds_on_the_calmer_ones() -> None:
    """A payload still moving is arrested on the poles as given; once it is slower than
    ``hold_speed_m_s`` the law holds it on the calmer poles, and a new start arrests again."""
    p = load_mission(ROOT / "missions" / "circle.yaml").vehicle
    cfg = Recovery()
    law = RecoveryLaw(p, cfg, 0.005)
    target = np.array([1.0, 0.0, 0.3])
    moving = _hover(p, target)
    moving[S.LOAD_VEL] = (0.3, 0.0, 0.0)
    law.start(target, 0.0)
    law.step(moving)
    assert not law.holding
    law.step(_hover(p, target))
    assert law.holding
    law.step(moving)
    assert law.holding  # once per recovery
    law.start(target, 0.0)
    assert not law.holding


def test_the_integrators_take_only_a_small_error() -> None:
    """Outside ``integral_band_horizontal_m`` / ``integral_band_vertical_m`` of the target the
    recovery law's integrators stand still: a payload held 5 cm off horizontally gets the same
    command after 1 s as at the start, and so does one 3 cm high that moves vertically; 3 cm
    high at rest (held, slow: a model error's steady offset) the vertical integrator takes the
    band's 2 cm per second, within the band the whole error, and with no bands everything."""
    p = load_mission(ROOT / "missions" / "circle.yaml").vehicle
    target = np.array([1.0, 0.0, 0.3])
    dt_s, steps = 0.005, 200

    def thrust_and_torque(cfg: Recovery, offset_m: tuple[float, float, float],
                          vz_m_s: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        law = RecoveryLaw(p, cfg, dt_s)
        law.start(target, 0.0)
        # the payload hanging straight below the vehicle (the observer sees nothing)
        x = _hover(p, target + np.asarray(offset_m))
        x[S.LOAD_VEL] = (0.0, 0.0, vz_m_s)
        x[S.QUAD_VEL] = (0.0, 0.0, vz_m_s)
        first = law.step(x)
        for _ in range(steps - 1):
            last = law.step(x)
        assert not first.saturated and not last.saturated
        return (np.array([first.thrust_n, *first.torque_nm]),
                np.array([last.thrust_n, *last.torque_nm]))

    cfg = Recovery()
    assert cfg.integral_band_horizontal_m == 0.03 and cfg.integral_band_vertical_m == 0.02
    first, last = thrust_and_torque(cfg, (0.05, 0.0, 0.0))
    np.testing.assert_allclose(last, first, rtol=1e-12, atol=1e-12)
    first, last = thrust_and_torque(cfg, (0.0, 0.0, 0.03), vz_m_s=2 * cfg.hold_speed_m_s)
    np.testing.assert_allclose(last, first, rtol=1e-12, atol=1e-12)
    # vertically a = -(k_i int + ...): the thrust falls by m_q k_i times what was integrated
    k_i = float(np.prod(np.abs(cfg.vertical_poles)))
    integrated = {0.03: (steps - 1) * dt_s * cfg.integral_band_vertical_m,  # the band's worth
                  0.01: (steps - 1) * dt_s * 0.01}  # within the band: the whole error
    for dz_m, int_m_s in integrated.items():
        first, last = thrust_and_torque(cfg, (0.0, 0.0, dz_m))
        assert last[0] - first[0] == pytest.approx(-p.quad_mass_kg * k_i * int_m_s, rel=1e-9)
        np.testing.assert_allclose(last[1:], 0.0, atol=1e-12)
    first, last = thrust_and_torque(cfg, (0.01, 0.0, 0.0))
    assert np.max(np.abs(last - first)) > 1e-4  # within the horizontal band: integrates
    off = Recovery(integral_band_horizontal_m=None, integral_band_vertical_m=None)
    first, last = thrust_and_torque(off, (0.05, 0.0, 0.03))
    assert np.max(np.abs(last - first)) > 1e-4


def test_the_law_takes_the_vehicle_velocity_ahead_along_its_acceleration() -> None:
    """The recovery law feeds back the vehicle's velocity taken ``vehicle_velocity_lead_s``
    ahead along the vehicle's acceleration now (the last thrust along its body axis, less the
    cable's quasi-static pull, less gravity): a law with the lead at a state commands what a law
    without it commands at that state with the vehicle's velocity so advanced. Its first step
    has no last thrust and no lead."""
    from tpf_offboard.core.rotations import rotation_zyx_rows

    p = load_mission(ROOT / "missions" / "circle.yaml").vehicle
    cfg = Recovery()
    assert cfg.vehicle_velocity_lead_s == 0.05
    lead = RecoveryLaw(p, cfg, 0.005)
    plain = RecoveryLaw(p, dataclasses.replace(cfg, vehicle_velocity_lead_s=0.0), 0.005)
    target = np.array([1.0, 0.0, 0.3])
    x = _hover(p, target + np.array([0.01, -0.005, 0.0]))
    x[S.QUAD_POS] += (0.02, 0.01, 0.0)  # the cable a little off the vertical
    x[S.EULER] = (math.radians(4.0), math.radians(-3.0), 0.0)
    x[S.QUAD_VEL] = (0.1, -0.2, 0.05)
    x[S.LOAD_VEL] = (0.05, 0.02, 0.0)
    for law in (lead, plain):
        law.start(target, 0.0)
    first_lead, first_plain = lead.step(x), plain.step(x)
    assert first_lead.thrust_n == pytest.approx(first_plain.thrust_n, rel=1e-12)
    np.testing.assert_allclose(first_lead.torque_nm, first_plain.torque_nm, rtol=1e-12)
    # the vehicle's acceleration at x under the first command's thrust [m/s^2], world z-up
    d = x[S.QUAD_POS] - x[S.LOAD_POS]
    n = d / np.linalg.norm(d)
    tension_n = p.payload_mass_kg * p.gravity_m_s2 / n[2]
    R = np.array(rotation_zyx_rows(*(float(v) for v in x[S.EULER])))
    a_now = ((first_lead.thrust_n * R[:, 2] - tension_n * n) / p.quad_mass_kg
             - np.array([0.0, 0.0, p.gravity_m_s2]))
    assert np.linalg.norm(a_now[:2]) > 0.5  # the lead is not nothing here
    ahead = x.copy()
    ahead[S.QUAD_VEL] = x[S.QUAD_VEL] + cfg.vehicle_velocity_lead_s * a_now
    with_lead, without = lead.step(x), plain.step(ahead)
    assert with_lead.thrust_n == pytest.approx(without.thrust_n, rel=1e-12)
    np.testing.assert_allclose(with_lead.torque_nm, without.torque_nm, rtol=1e-9, atol=1e-12)
    # the thrust (its projection on the tilted body axis: never clipped here) tells the two apart
    assert abs(with_lead.thrust_n - plain.step(x).thrust_n) > 1e-3


def test_a_held_payload_gets_the_holding_clamp() -> None:
    """Once the payload is held the thrust's tilt is clamped at ``hold_max_tilt_rad``: a held
    law asked for far more than either clamp commands what a law of that maximum tilt does, and
    less than its own arrest clamp would give (None: the one clamp throughout)."""
    p = load_mission(ROOT / "missions" / "circle.yaml").vehicle
    cfg = Recovery()
    assert cfg.hold_max_tilt_rad == pytest.approx(math.radians(20.0), rel=1e-15)
    target = np.array([1.0, 0.0, 0.3])

    assert cfg.hold_max_tilt_rad is not None

    def held_command(c: Recovery) -> np.ndarray:
        law = RecoveryLaw(p, c, 0.005)
        law.start(target, 0.0)
        law.step(_hover(p, target))  # slow, no external force: held from here on
        assert law.holding
        law.target_m = target + np.array([2.0, 0.0, 0.0])  # far beyond either clamp
        # the vehicle already pitched 20 deg towards it: at the holding clamp, nothing to turn
        x = _hover(p, target)
        x[S.EULER] = (0.0, cfg.hold_max_tilt_rad, 0.0)
        cmd = law.step(x)
        assert cmd.saturated
        return np.array([cmd.thrust_n, *cmd.torque_nm])

    hold = held_command(cfg)
    as_max = held_command(dataclasses.replace(cfg, max_tilt_rad=cfg.hold_max_tilt_rad,
                                                 hold_max_tilt_rad=None))
    np.testing.assert_allclose(hold, as_max, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(hold[1:], 0.0, atol=1e-9)
    wide = held_command(dataclasses.replace(cfg, hold_max_tilt_rad=None))
    assert wide[2] > 0.1  # [N m] pitching on towards 28 deg
