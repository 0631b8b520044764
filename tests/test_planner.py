"""The recovery's receding-horizon planner (tpf_offboard.control.planner): its model against the
plant's, the bounds of its plans, its worker thread against inline, the plans' timeline, and
the recovery law flying it on the rigid plant against the chain alone
(docs/control-in-the-large.md section 21)."""

from __future__ import annotations

import math
import sys
from concurrent.futures import Future
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from tpf_offboard.companion.runner import solve_times
from tpf_offboard.control.config import Recovery
from tpf_offboard.control.planner import Plan, PlanWorker, RecoveryPlanner
from tpf_offboard.control.recovery import RecoveryLaw
from tpf_offboard.core import state as S
from tpf_offboard.core.rotations import rotation_zyx_rows
from tpf_offboard.dynamics.integrate import rk4_step
from tpf_offboard.dynamics.models import build_model_functions, point_mass_rhs
from tpf_offboard.mission.schema import Mission, MissionError, load_mission
from tpf_offboard.paths.geometry import PathDistance

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
import push_bound  # noqa: E402  (the steady motion along a path)

PUSH_N = np.array([0.5, 0.0, 0.0])
#: where the sine row's 26 s push finds the payload (docs/control-in-the-large.md section 20)
SINE_AT_M = 21.67


def _sine() -> Mission:
    return load_mission(ROOT / "missions" / "sine.yaml")


def _steady(m: Mission, at_m: float) -> tuple[np.ndarray, np.ndarray]:
    return push_bound.problem(m, 1.0).steady_at(at_m)


def test_the_planners_model_is_the_plants_translation_with_the_thrust_vector_given() -> None:
    """point_mass_rhs with the thrust vector u_t R b3 is the rigid model's translational rows
    (the same tension expression): equal to a few ulp at random states."""
    m = _sine()
    rigid = build_model_functions(m.vehicle).rigid
    x12 = ca.SX.sym("x", 12)
    f = ca.SX.sym("f", 3)
    fl = ca.SX.sym("fl", 3)
    fq = ca.SX.sym("fq", 3)
    pm = ca.Function("pm", [x12, f, fl, fq], [point_mass_rhs(x12, f, m.vehicle, fl, fq)])
    rng = np.random.default_rng(3)
    for _ in range(50):
        x = rng.normal(size=S.N_PLANT)
        x[S.QUAD_POS] = x[S.LOAD_POS] + rng.normal(scale=0.3, size=3) + [0.0, 0.0, 1.0]
        u = np.r_[rng.normal(size=3), 5.0 + 5.0 * rng.random()]
        a, b = rng.normal(size=3), rng.normal(size=3)
        full = np.asarray(rigid(x, u, a, b)[0]).ravel()[:12]
        R = np.array(rotation_zyx_rows(*(float(v) for v in x[S.EULER])))
        mine = np.asarray(pm(x[:12], u[3] * R[:, 2], a, b)).ravel()
        np.testing.assert_allclose(mine, full, rtol=1e-12, atol=1e-12)


def test_a_plan_keeps_its_thrust_within_the_tilt_and_the_vehicle() -> None:
    """From the sine's steady motion at x 21.67 m with 0.5 N on the payload: IPOPT converges,
    and every planned thrust vector is within the 33 deg tilt bound, the vehicle's 16 N and
    above a tenth of its weight."""
    m = _sine()
    cfg = Recovery()
    planner = RecoveryPlanner(m.vehicle, m.path, cfg)
    x, u0 = _steady(m, SINE_AT_M)
    plan = planner.plan(x, np.array([0.0, 0.0, u0[3]]), PUSH_N, np.zeros(3))
    assert plan.flown, plan.status
    assert plan.thrust_sequence_n.shape == (planner.n, 3) == (30, 3)
    f = plan.thrust_sequence_n
    tilt = np.degrees(np.arctan2(np.hypot(f[:, 0], f[:, 1]), f[:, 2]))
    assert tilt.max() <= math.degrees(cfg.planner_max_tilt_rad) + 1e-3
    assert np.linalg.norm(f, axis=1).max() <= m.vehicle.max_thrust_n + 1e-3
    assert f[:, 2].min() >= 0.1 * m.vehicle.quad_mass_kg * m.vehicle.gravity_m_s2 - 1e-6
    # the payload's point: the path's parameter nearest to it (the sine's is its x)
    assert plan.progress == pytest.approx(x[0], abs=0.05)
    # the solve's wall time rides with the plan (the log's figure; IPOPT takes milliseconds)
    assert plan.solve_s > 0.0


def test_the_logs_solve_times_are_the_median_the_p90_and_the_most() -> None:
    """The recovery's hand-back line and summary give the plans' solve wall times in ms."""
    assert solve_times([]) == "no plan solved"
    # the p90 of 10, 20, 30 ms interpolates between the last two: 28 ms
    assert solve_times([0.010, 0.030, 0.020]) == "solves 20 ms median, 28 ms p90, 30 ms at most"


def test_a_plan_on_the_worker_thread_is_the_plan_inline() -> None:
    """The same request inline and on the thread gives the same plan (same solver, same
    inputs); the thread's comes through poll(), stamped with the request's time."""
    m = _sine()
    x, u0 = _steady(m, SINE_AT_M)
    args = (x, np.array([0.0, 0.0, u0[3]]), PUSH_N, np.zeros(3))
    inline = PlanWorker(RecoveryPlanner(m.vehicle, m.path, Recovery()))
    p1 = inline.request(1.25, *args)
    assert p1 is not None and p1.flown
    thread = PlanWorker(RecoveryPlanner(m.vehicle, m.path, Recovery()))
    thread.set_background(True)
    try:
        assert thread.request(1.25, *args) is None
        assert thread.request(1.30, *args) is None  # busy: this one is not queued
        p2 = None
        while p2 is None:
            p2 = thread.poll()
            if p2 is None:
                assert thread._future is not None
                thread._future.result(timeout=120)
        assert p2.t_s == 1.25
        np.testing.assert_allclose(p2.thrust_sequence_n, p1.thrust_sequence_n, rtol=0,
                                   atol=1e-9)
        np.testing.assert_allclose(thread.thrust_at(1.25), p1.thrust_n, rtol=0, atol=1e-9)
    finally:
        thread.close()


def _plan(t_s: float, n: int = 4) -> Plan:
    seq = np.arange(3.0 * n).reshape(n, 3)
    return Plan(thrust_sequence_n=seq, t_s=t_s, progress=0.0, status="Solve_Succeeded",
                iterations=1, flown=True)


def test_the_plans_timeline_and_a_new_recovery_drops_the_old_plan() -> None:
    """thrust_at reads the newest flown plan by its intervals (0.05 s) from its start, none
    before it, past its horizon or past its age limit; reset() drops it, and a thread's plan of
    an earlier recovery is dropped when it comes."""
    m = _sine()
    w = PlanWorker(RecoveryPlanner(m.vehicle, m.path, Recovery()))
    assert w.thrust_at(0.0) is None
    w._latest = _plan(1.0)
    dt = 0.005  # the controller's period: the law's clock is a sum of them
    t = 1.0 + 10 * dt  # ten periods: the second interval
    np.testing.assert_array_equal(w.thrust_at(1.0), [0.0, 1.0, 2.0])
    np.testing.assert_array_equal(w.thrust_at(sum([1.0] + [dt] * 10)), [3.0, 4.0, 5.0])
    np.testing.assert_array_equal(w.thrust_at(t + 0.049), [3.0, 4.0, 5.0])
    np.testing.assert_array_equal(w.thrust_at(1.0 + 0.19), [9.0, 10.0, 11.0])
    assert w.thrust_at(0.99) is None
    assert w.thrust_at(1.0 + 0.2) is None  # past the horizon (4 intervals)
    # a longer plan flies only planner_max_age_s (0.2 s) past its start: a late planner's
    # stale plan is not flown open-loop
    w._latest = _plan(1.0, n=30)
    np.testing.assert_array_equal(w.thrust_at(1.0 + 0.19), [9.0, 10.0, 11.0])
    assert w.thrust_at(1.0 + 0.21) is None
    w.reset()
    assert w.thrust_at(1.0) is None
    # a plan of the recovery before the reset, finished on the thread after it: not flown
    w._latest = None
    old: Future[tuple[int, Plan]] = Future()
    old.set_result((w._generation - 1, _plan(2.0)))
    w._future = old
    assert w.poll() is None and w.thrust_at(2.0) is None
    new: Future[tuple[int, Plan]] = Future()
    new.set_result((w._generation, _plan(2.0)))
    w._future = new
    assert w.poll() is not None
    np.testing.assert_array_equal(w.thrust_at(2.0), [0.0, 1.0, 2.0])


def _offline_push(planner: bool, at_m: float = SINE_AT_M) -> dict[str, float]:
    """The rigid plant (18 states, the torque inputs) from the sine's steady motion at
    ``at_m`` with 0.5 N on the payload along +x for 2 s; the recovery law flies from 0.02 s on
    with the push known (no noise, no estimator: what the law itself does with it)."""
    m = _sine()
    vp = m.vehicle
    dt = 1.0 / m.control_rate_hz
    cfg = Recovery()
    x, u0 = _steady(m, at_m)
    model = build_model_functions(vp)
    xs, us, ps = ca.SX.sym("x", S.N_PLANT), ca.SX.sym("u", 4), ca.SX.sym("p", 3)
    xe, _ = rk4_step(lambda z: model.rigid(z, us, ps, ca.DM.zeros(3))[0], xs, dt / 2)
    xe, _ = rk4_step(lambda z: model.rigid(z, us, ps, ca.DM.zeros(3))[0], xe, dt / 2)
    step = ca.Function("step", [xs, us, ps], [xe])
    law = RecoveryLaw(vp, cfg, dt, RecoveryPlanner(vp, m.path, cfg) if planner else None)
    dist = PathDistance(m.path)
    u = u0.copy()
    peak, back, tilt_max = 0.0, None, 0.0
    started = False
    for k in range(round(5.0 / dt)):
        t = k * dt
        push = PUSH_N if t < 2.0 else np.zeros(3)
        if t >= 0.02:
            if not started:
                lam = dist.nearest_lam(x[S.LOAD_POS] + law.stop_time_s * x[S.LOAD_VEL])
                law.start(np.asarray(m.path.sigma(lam)).ravel(), m.reference.heading_rad,
                          float(u[3]))
                started = True
            c = law.step(x.copy(), push, None, np.r_[push, 0.0, 0.0, 0.0])
            u = np.r_[c.torque_nm, c.thrust_n]
        x = np.asarray(step(x, u, push)).ravel()
        e = dist(x[S.LOAD_POS])
        peak = max(peak, e)
        tilt_max = max(tilt_max, math.degrees(math.acos(
            min(1.0, math.cos(x[S.ROLL]) * math.cos(x[S.PITCH])))))
        if (k + 1) * dt > 2.0:
            back = None if e > 0.02 else (back if back is not None else (k + 1) * dt - 2.0)
    return {"peak_m": peak, "back_s": math.nan if back is None else back, "tilt_deg": tilt_max,
            "plans": float(law.plans), "not_flown": float(law.plans_not_flown)}


def test_the_planner_halves_the_sines_push_against_the_chain() -> None:
    """The recovery law on the rigid plant, the sine's 0.5 N push along the path known from
    0.02 s: with the planner the peak is 19.2 cm, back within 2 cm 1.8 s after the push, tilt
    32 deg; the chain alone 42.3 cm, 2.7 s (the flights' figures: the planner's 32.2 cm in
    lockstep SITL, where the paper's law hands over 0.24 s into the push)."""
    chain = _offline_push(planner=False)
    plan = _offline_push(planner=True)
    assert 0.40 <= chain["peak_m"] <= 0.45
    assert plan["peak_m"] <= 0.21
    assert plan["back_s"] <= 2.0
    assert plan["tilt_deg"] <= 35.0
    assert plan["plans"] == 100 and plan["not_flown"] == 0


def test_the_planners_mission_keys_are_checked_with_file_line_and_key(tmp_path: Path) -> None:
    text = (ROOT / "missions" / "circle.yaml").read_text()
    bad = tmp_path / "bad.yaml"
    bad.write_text(text + "recovery:\n  planner_max_tilt_deg: 50\n")
    with pytest.raises(MissionError) as e:
        load_mission(bad)
    msg = str(e.value)
    assert "recovery.planner_max_tilt_deg" in msg and "flight.max_tilt_deg" in msg
    assert "bad.yaml" in msg
    bad.write_text(text + "recovery:\n  planner_interval_s: 2.0\n")
    with pytest.raises(MissionError) as e:
        load_mission(bad)
    assert "recovery.planner_interval_s" in str(e.value)
    ok = tmp_path / "ok.yaml"
    ok.write_text(text + "recovery:\n  planner_max_tilt_deg: 30\n  planner_enabled: false\n")
    m = load_mission(ok)
    assert m.envelope.recovery.planner_max_tilt_rad == pytest.approx(math.radians(30.0))
    assert not m.envelope.recovery.planner_enabled
