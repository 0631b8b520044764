"""The integral poles scheduled on the link's delay (issue 11): faster integrators where the
link is fast (lockstep, a local link), the mission's poles where it is slow or unknown; the
choice is made only where the law (re)starts, with its integrators at zero."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tpf_offboard.control.config import law_gains
from tpf_offboard.control.factory import make_controller
from tpf_offboard.control.transverse import SLOW_LINK_RESTART_FACTOR, TransverseController
from tpf_offboard.estimation.predict import ClockSample, LinkClock
from tpf_offboard.mission.schema import MissionError, load_mission, parse_mission

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parent.parent
MINIMAL = "path:\n  type: line\nreference:\n  mode: stop\n  stop_at: 5.0\n"


def test_default_schedule_and_how_to_turn_it_off() -> None:
    m = parse_mission(MINIMAL)
    assert m.integral_poles == (-1.0, -1.0)
    assert m.integral_schedule is not None
    assert m.integral_schedule.poles == (-3.0, -3.0)
    assert m.integral_schedule.max_delay_s == pytest.approx(0.010, abs=1e-12)
    off = parse_mission(MINIMAL + "integral:\n  fast_link_poles: null\n")
    assert off.integral_schedule is None
    own = parse_mission(MINIMAL + "integral:\n  fast_link_poles: [-2, -2.5]\n"
                                  "  fast_link_max_delay_ms: 4\n")
    assert own.integral_schedule is not None
    assert own.integral_schedule.poles == (-2.0, -2.5)
    assert own.integral_schedule.max_delay_s == pytest.approx(0.004, abs=1e-12)


def test_a_bad_schedule_is_one_line_naming_the_key() -> None:
    with pytest.raises(MissionError, match=r"integral\.fast_link_max_delay_ms") as e:
        parse_mission(MINIMAL + "integral:\n  fast_link_max_delay_ms: -1\n")
    assert "\n" not in str(e.value)
    with pytest.raises(MissionError, match=r"integral\.fast_link_poles"):
        parse_mission(MINIMAL + "integral:\n  fast_link_poles: [-3]\n")


def _controller() -> tuple[TransverseController, np.ndarray]:
    m = load_mission(ROOT / "missions" / "circle.yaml")
    c = make_controller(m)
    assert isinstance(c, TransverseController)
    return c, m.initial_state()


def test_the_fast_link_gets_the_fast_poles_at_the_start_of_the_law() -> None:
    c, x = _controller()
    sched = c.integral_schedule
    assert sched is not None
    c.set_link_delay(0.0)  # lockstep
    c.step(x)
    assert c.integral_poles_in_use == sched.poles
    want = law_gains(c.reference.mode, c.poles, True, sched.poles)
    np.testing.assert_allclose(c.gains.ki, want.ki, rtol=1e-12)
    np.testing.assert_allclose(c.gains.k_xi, want.k_xi, rtol=1e-12)
    # a link a little slower than the limit does not change the law under way...
    c.set_link_delay(1.5 * sched.max_delay_s)
    c.step(x)
    assert c.integral_poles_in_use == sched.poles
    # ...nor does the next start (a reset: the mission's poles at a delay past the limit)
    c.reset()
    c.step(x)
    assert c.integral_poles_in_use == c.integral_poles == (-1.0, -1.0)
    slow = law_gains(c.reference.mode, c.poles, True, c.integral_poles)
    np.testing.assert_allclose(c.gains.ki, slow.ki, rtol=1e-12)


def test_a_link_that_slows_down_restarts_the_law_on_the_mission_poles() -> None:
    c, x = _controller()
    sched = c.integral_schedule
    assert sched is not None
    c.set_link_delay(0.0)
    for _ in range(3):
        c.step(x)
    assert c.integral_poles_in_use == sched.poles
    assert np.any(c.integrators != 0.0)
    c.set_link_delay(SLOW_LINK_RESTART_FACTOR * sched.max_delay_s + 1e-3)
    assert np.all(c.integrators == 0.0)  # restarted as at a return from the recovery law
    c.step(x)
    assert c.integral_poles_in_use == (-1.0, -1.0)
    # and a fast link again does not switch the law under way back
    c.set_link_delay(0.0)
    c.step(x)
    assert c.integral_poles_in_use == (-1.0, -1.0)


def test_an_unknown_or_slow_link_keeps_the_mission_poles() -> None:
    for delay_s in (None, 0.0101, 0.2):
        c, x = _controller()
        c.set_link_delay(delay_s)
        c.step(x)
        assert c.integral_poles_in_use == (-1.0, -1.0), delay_s


def test_the_fast_law_differs_from_the_slow_one_only_in_its_gains() -> None:
    # the same state and time: the two laws' coordinates agree, their inputs differ
    a, x = _controller()
    b, _ = _controller()
    a.set_link_delay(0.0)
    b.set_link_delay(None)
    x = x.copy()
    x[0] += 0.05  # off the path, so that the feedback acts
    ca, cb = a.step(x), b.step(x)
    np.testing.assert_allclose(ca.coords.xi, cb.coords.xi, rtol=1e-12, atol=1e-12)
    assert abs(ca.thrust_n - cb.thrust_n) > 1e-6 or \
        float(np.max(np.abs(ca.torque_nm - cb.torque_nm))) > 1e-9


def test_the_high_delay_counts_a_routers_spikes() -> None:
    clock = LinkClock()
    assert clock.one_way_delay_high_s() is None
    t = 0.0
    for k in range(50):
        rtt = 0.100 if k % 5 == 0 else 0.002  # one round trip in five through a spike
        clock.add(ClockSample(t, t + rtt / 2, t + rtt))
        t += 0.1
    assert clock.one_way_delay_s() == pytest.approx(0.001, abs=1e-9)
    high = clock.one_way_delay_high_s()
    assert high is not None and high == pytest.approx(0.050, abs=1e-9)

