"""Time one predict+update of the payload EKF (median and p99 [us]) on a hovering vehicle with
mocap at 120 Hz, attitude, gyro and accelerometer at 250 Hz and inputs at 200 Hz, on time and
20 ms late.

Usage: .venv/bin/python scripts/bench_estimator.py [seconds]
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np

from tpf_offboard.core import state as S
from tpf_offboard.core.params import VehicleParams
from tpf_offboard.dynamics.models import hover_state
from tpf_offboard.estimation.ekf import (
    AccelSample,
    AttitudeSample,
    GyroSample,
    InputSample,
    PayloadEKF,
    PayloadPositionSample,
    QuadPoseSample,
    Sample,
)


def stream(p: VehicleParams, duration_s: float, rng: np.random.Generator) -> list[Sample]:
    x = hover_state(p, (0.0, 0.0, 2.0))
    out: list[Sample] = []
    for k in range(int(duration_s * 120)):
        t = k / 120.0
        qp, lp = x[S.QUAD_POS] + rng.normal(0, 1e-3, 3), x[S.LOAD_POS] + rng.normal(0, 1e-3, 3)
        out.append(QuadPoseSample(t, (qp[0], qp[1], qp[2])))
        out.append(PayloadPositionSample(t, (lp[0], lp[1], lp[2])))
    for k in range(int(duration_s * 250)):
        t = k / 250.0
        h = rng.normal(0, math.radians(0.2) / 2, 3)
        out.append(AttitudeSample(t, (1.0, h[0], h[1], h[2])))
        g = rng.normal(0, 0.01, 3)
        out.append(GyroSample(t, (g[0], g[1], g[2])))
        a = rng.normal(0, 0.05, 3) + np.array([0.0, 0.0, p.gravity_m_s2])
        out.append(AccelSample(t, (a[0], a[1], a[2])))
    return out


def bench(latency_s: float, duration_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-call times [s] of add(measurement) and of estimate() at 200 Hz."""
    p = VehicleParams()
    ekf = PayloadEKF(p)
    samples = sorted(stream(p, duration_s, np.random.default_rng(0)), key=lambda s: s.t_s)
    add_t: list[float] = []
    est_t: list[float] = []
    j = 0
    for k in range(int(duration_s * 200)):
        t = k / 200.0
        while j < len(samples) and samples[j].t_s + latency_s <= t:
            t0 = time.perf_counter()
            ekf.add(samples[j])
            add_t.append(time.perf_counter() - t0)
            j += 1
        ekf.add(InputSample(t, p.hover_thrust_n, (0.0, 0.0, 0.0)))
        t0 = time.perf_counter()
        ekf.estimate(t)
        est_t.append(time.perf_counter() - t0)
    return np.array(add_t[100:]), np.array(est_t[100:])


def main() -> None:
    duration_s = float(sys.argv[1]) if len(sys.argv) > 1 else 10.0
    for latency_s in (0.0, 0.020):
        add_t, est_t = bench(latency_s, duration_s)
        per_s = (add_t.sum() + est_t.sum()) / duration_s
        print(
            f"latency {latency_s * 1e3:4.0f} ms: add (predict+update) median "
            f"{np.median(add_t) * 1e6:6.1f} us, p99 {np.percentile(add_t, 99) * 1e6:6.1f} us; "
            f"estimate() median {np.median(est_t) * 1e6:6.1f} us, "
            f"p99 {np.percentile(est_t, 99) * 1e6:6.1f} us; CPU {per_s * 100:4.1f} % of a core"
        )


if __name__ == "__main__":
    main()
