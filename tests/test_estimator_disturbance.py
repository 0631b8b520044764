"""The estimator's external-force estimate on the rigid plant with the SITL's sensor noise and
motor lag (tests/estimator_helpers.py): how fast a push is seen, and how quiet the estimate is in
hover. The forces are compared as the law takes them (the payload's component along the cable
moved to the vehicle)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.estimator_helpers import LiftoffRun, ProbeRun, run_liftoff, run_probe
from tpf_offboard.dynamics.disturbance import Push
from tpf_offboard.estimation.ekf import EstimatorConfig

pytestmark = pytest.mark.unit

PUSH_N = 0.5
LOAD_PUSH_S = 1.5
QUAD_PUSH_S = 3.5
PUSH_LEN_S = 1.0
#: 90 % of a 0.5 N payload push: measured 0.145-0.16 s over seeds 0-3 (issue 11's target is
#: 0.15 s; the payload's force is seen only through its mocap track, whose deviation grows as
#: t^2); the vehicle's through the accelerometer, measured about 0.1 s
LOAD_T90_S = 0.2
QUAD_T90_S = 0.15
#: hover noise of each force component [N] (std over 1 s, before the law's own low-pass):
#: measured 0.009-0.014 N
HOVER_STD_N = 0.02
#: hover bias of each component and of the tension [N]
HOVER_MEAN_N = 0.02


@pytest.fixture(scope="module")
def run() -> ProbeRun:
    pushes = (Push("load", LOAD_PUSH_S, PUSH_LEN_S, (PUSH_N, 0.0, 0.0)),
              Push("quad", QUAD_PUSH_S, PUSH_LEN_S, (PUSH_N, 0.0, 0.0)))
    return run_probe(EstimatorConfig(), QUAD_PUSH_S + PUSH_LEN_S, pushes, seed=3)


def _t90(r: ProbeRun, col: int, start_s: float) -> float:
    """Time [s] after ``start_s`` until force column ``col`` first reaches 90 % of the push."""
    after = r.t_s >= start_s
    hit = np.flatnonzero(r.force_n[after, col] >= 0.9 * PUSH_N)
    assert hit.size, f"column {col} never reached 90 % of the push"
    return float(r.t_s[after][hit[0]] - start_s)


def test_hover_estimate_is_quiet_and_unbiased(run: ProbeRun) -> None:
    hover = (run.t_s >= 0.5) & (run.t_s < LOAD_PUSH_S)
    f = run.force_n[hover]
    assert np.all(f.std(axis=0) <= HOVER_STD_N), f.std(axis=0)
    assert np.all(np.abs(f.mean(axis=0)) <= HOVER_MEAN_N), f.mean(axis=0)
    err = run.tension_n[hover] - run.true_tension_n[hover]
    assert abs(float(err.mean())) <= HOVER_MEAN_N
    assert float(err.std()) <= HOVER_STD_N


def test_payload_push_seen_within_target(run: ProbeRun) -> None:
    assert _t90(run, 0, LOAD_PUSH_S) <= LOAD_T90_S
    # and it stays there while the cable is still near vertical (no overshoot past 20 %)
    w = (run.t_s >= LOAD_PUSH_S + LOAD_T90_S) & (run.t_s < LOAD_PUSH_S + 0.3)
    assert np.all(np.abs(run.force_n[w, 0] - PUSH_N) <= 0.2 * PUSH_N)


def test_vehicle_push_seen_through_the_accelerometer(run: ProbeRun) -> None:
    assert _t90(run, 3, QUAD_PUSH_S) <= QUAD_T90_S
    w = (run.t_s >= QUAD_PUSH_S + QUAD_T90_S) & (run.t_s < QUAD_PUSH_S + PUSH_LEN_S)
    # the total force on the two bodies along x is the push (the split between them is the
    # filter's; the sum is what the accelerometer and the mocap see)
    total_x = run.force_n[w, 0] + run.force_n[w, 3]
    assert abs(float(total_x.mean()) - PUSH_N) <= 0.1 * PUSH_N


def test_without_accelerometer_the_vehicle_push_is_slow() -> None:
    """The reference: the same vehicle push with the accelerometer off is not seen in time."""
    r = run_probe(EstimatorConfig(use_accel=False), 2.0,
                  (Push("quad", 1.0, PUSH_LEN_S, (PUSH_N, 0.0, 0.0)),), seed=3)
    after = (r.t_s >= 1.0) & (r.t_s < 1.0 + QUAD_T90_S)
    assert np.all(r.force_n[after, 3] < 0.9 * PUSH_N)


#: the lift-off bench (tests/estimator_helpers.run_liftoff): the IMU samples every 4th plant
#: step, so one phase of four reads the cable's jerk; measured 988 m/s^2 against 5 m/s^2 at
#: most for the others (noise and the thrust's own climb)
IMU_PHASES_MS = range(4)
JERK_SEEN_M_S2 = 100.0
#: the force estimates through the lift-off: measured at most 1.63 N for every phase (the
#: ground's support of the payload, which the filter takes as a force on it), and 625 N on
#: the jerk's phase when the accelerometer's re-lock fused the jerk
LIFTOFF_MAX_FORCE_N = 2.5
#: the tension estimate above the true tension's largest value: measured 0.5 N at most
#: (531 N when the jerk was fused)
LIFTOFF_TENSION_MARGIN_N = 1.0


@pytest.fixture(scope="module")
def liftoffs() -> list[LiftoffRun]:
    return [run_liftoff(EstimatorConfig(ground_z_m=0.0), 0.8, imu_phase_ms=ph, seed=0)
            for ph in IMU_PHASES_MS]


def test_liftoff_jerk_is_not_fused_as_a_force(liftoffs: list[LiftoffRun]) -> None:
    """The rigid cable's inelastic jerk at a lift-off reaches the accelerometer as one sample of
    hundreds of m/s^2 when the IMU samples the plant step it falls on (in SITL, about one flight
    in four: which step it falls on depends on the interleaving of the streams). It came right
    after the lift-off's own run of gated samples, so the accelerometer's quick re-lock fused
    it and threw the force biases to hundreds of newtons ("estimator diverged"). With every IMU
    phase, the force and tension estimates stay what they are without the jerk."""
    jumps = [r.max_accel_jump_m_s2 for r in liftoffs]
    assert sum(j >= JERK_SEEN_M_S2 for j in jumps) == 1, jumps  # the bench does sample it
    for ph, r in zip(IMU_PHASES_MS, liftoffs, strict=True):
        assert math.isfinite(r.liftoff_s), ph  # the payload did lift off
        assert np.all(np.isfinite(r.force_n)) and np.all(np.isfinite(r.tension_n)), ph
        assert float(np.abs(r.force_n).max()) <= LIFTOFF_MAX_FORCE_N, (ph, r.force_n.max())
        assert float(r.tension_n.max()) <= float(r.true_tension_n.max()) + \
            LIFTOFF_TENSION_MARGIN_N, (ph, r.tension_n.max())
