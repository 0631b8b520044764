"""The companion's loop timing figures: the status message's cheap period figures and the
summary's percentiles are the numbers of one ``np.percentile`` call per figure (the definition
they had before they were computed together)."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from tpf_offboard.companion.runner import LoopTiming

pytestmark = pytest.mark.unit


def _reference(t: LoopTiming) -> dict[str, float]:
    """The summary as it was defined: one ``np.percentile`` call for each figure."""
    def pct(a: list[float], q: float) -> float:
        return float(np.percentile(a, q) * 1000) if a else float("nan")

    return {
        "period_p50_ms": pct(t.periods, 50), "period_p99_ms": pct(t.periods, 99),
        "period_max_ms": float(max(t.periods) * 1000) if t.periods else float("nan"),
        "compute_p50_ms": pct(t.compute, 50), "compute_p99_ms": pct(t.compute, 99),
        "e2e_n": float(len(t.latency)),
        "e2e_p50_ms": pct(t.latency, 50), "e2e_p99_ms": pct(t.latency, 99),
        "e2e_max_ms": float(max(t.latency) * 1000) if t.latency else float("nan"),
        "e2e_follow_p99_ms": pct(t.latency_follow, 99),
    }


def _same(a: dict[str, float], b: dict[str, float]) -> bool:
    return a.keys() == b.keys() and all(
        (math.isnan(a[k]) and math.isnan(b[k])) or a[k] == b[k] for k in a)


@pytest.mark.parametrize("steps", [0, 1, 2, 3, 101, 25_000])
def test_summary_and_status_figures_are_the_percentiles_to_the_bit(steps: int) -> None:
    rng = random.Random(steps)
    t = LoopTiming()
    now = 0.0
    for i in range(steps):
        start = now + rng.uniform(0.004, 0.006)
        t.mark(start, start + rng.uniform(1e-4, 2e-3))
        if i % 3:
            t.latency.append(rng.uniform(1e-4, 4e-3))
        if i % 5 == 1:
            t.latency_follow.append(rng.uniform(1e-4, 4e-3))
        now = start
    s = t.summary()
    assert _same(s, _reference(t)), (s, _reference(t))
    p50, p99, pmax = t.period_figures()
    assert _same({"a": p50, "b": p99, "c": pmax},
                 {"a": s["period_p50_ms"], "b": s["period_p99_ms"], "c": s["period_max_ms"]})
