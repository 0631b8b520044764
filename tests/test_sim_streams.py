"""Telemetry scheduling on the plant clock: what is due when, across interval changes."""

from __future__ import annotations

import numpy as np
from tpf_sim.streams import StreamScheduler


def _reference_due(streams: dict[int, list[int]], now_us: int) -> list[int]:
    """The schedule by definition: every enabled stream whose time has come ([interval,
    next_due] per stream), rescheduled one interval on (resynchronised if behind)."""
    out = []
    for mid, s in streams.items():
        if s[0] > 0 and now_us >= s[1]:
            out.append(mid)
            s[1] += s[0]
            if s[1] <= now_us:
                s[1] = now_us + s[0]
    return out


def test_due_matches_the_definition_across_interval_changes() -> None:
    rates = {1: 1.0, 30: 250.0, 31: 250.0, 105: 250.0, 331: 120.0, 242: 0.0}
    sched = StreamScheduler(rates)
    ref = {mid: [round(1e6 / hz) if hz > 0 else 0, 0] for mid, hz in rates.items()}
    rng = np.random.default_rng(8)
    for step in range(1, 20000):
        now = step * 1000
        if rng.random() < 0.002:
            mid = int(rng.choice(list(rates)))
            interval = int(rng.choice([-1, 0, 1000, 3000, 40000]))
            sched.set_interval_us(mid, interval, now)
            default = round(1e6 / rates[mid]) if rates[mid] > 0 else 0
            ref[mid][0] = 0 if interval < 0 else (default if interval == 0 else interval)
            ref[mid][1] = now
        assert sched.due(now) == _reference_due(ref, now), f"at {now} us"
    assert StreamScheduler({1: 0.0}).due(10**9) == []
