"""Delay compensation: the vehicle's clock and link delay from TIMESYNC round trips, and the
state predicted to the moment a setpoint acts.

Over a link with delay, the newest telemetry is ``d_up`` old when it arrives and a setpoint acts
``d_down`` after it is sent. The companion therefore (1) keeps the vehicle clock as the local
monotonic clock plus an offset measured by TIMESYNC exchanges (:class:`LinkClock`), (2) stamps
each setpoint, and the estimator's input sample, with the vehicle time at which it will act,
and (3) runs the control law on the state predicted to that moment (:class:`StatePredictor`):
the estimate at the vehicle's now, integrated through the inputs already sent with the rigid
model of :mod:`tpf_offboard.dynamics.models` (the one RK4,
:mod:`tpf_offboard.dynamics.integrate`, compiled once).

Jitter: the offset comes from the exchange with the smallest round trip in a sliding window
(its two legs are the least delayed, so the least asymmetric), the one-way delay is half the
round trip's lower quartile (a busy process reading an answer late puts spikes in the upper
tail, not in the link's delay); the clock never runs backwards (an offset that drops is slewed
in, not jumped).
"""

from __future__ import annotations

import bisect
import math
import statistics
from collections import deque
from dataclasses import dataclass

import casadi as ca
import numpy as np

from tpf_offboard.core import state as S
from tpf_offboard.core.compiled import fast_call
from tpf_offboard.core.params import VehicleParams
from tpf_offboard.dynamics.integrate import rk4_step
from tpf_offboard.dynamics.models import cable_rhs, rigid_tension

#: round trips kept for the offset and delay estimates
CLOCK_WINDOW = 16
#: the largest one-way delay the predictor bridges [s]; beyond it, a link this slow is reported
#: rather than predicted through
MAX_PREDICTION_S = 0.15
#: how fast a lower offset is slewed in [s of clock per s] (the clock never runs backwards)
SLEW_RATE = 0.05
#: the longest RK4 step of the prediction [s]
MAX_STEP_S = 0.005


@dataclass(frozen=True)
class ClockSample:
    """One TIMESYNC exchange: local send and receive times [s, monotonic] and the vehicle's
    time stamp in the reply [s, vehicle clock]."""

    sent_s: float
    vehicle_s: float
    received_s: float

    @property
    def rtt_s(self) -> float:
        """The round trip [s]."""
        return self.received_s - self.sent_s

    @property
    def offset_s(self) -> float:
        """vehicle - local, assuming equal legs [s]."""
        return self.vehicle_s - 0.5 * (self.sent_s + self.received_s)


class LinkClock:
    """The vehicle clock from TIMESYNC round trips (pure: no sockets, times passed in).

    Parameters
    ----------
    window : int
        Round trips kept for the offset and delay estimates.
    """

    def __init__(self, window: int = CLOCK_WINDOW) -> None:
        self._samples: deque[ClockSample] = deque(maxlen=window)
        self._offset_s: float | None = None
        self._last_now_s = -math.inf
        self._last_local_s = -math.inf
        #: the delays of the window (:meth:`one_way_delay_s`, :meth:`one_way_delay_high_s`),
        #: worked out where the window changes (:meth:`add`, 20 Hz), read every control period
        self._delay_s = 0.0
        self._delay_high_s: float | None = None

    @property
    def synced(self) -> bool:
        """Whether an exchange has set the offset."""
        return self._offset_s is not None

    @property
    def samples(self) -> int:
        """The number of round trips in the window."""
        return len(self._samples)

    def add(self, sample: ClockSample) -> bool:
        """One exchange; False (ignored) for a non-positive round trip.

        Parameters
        ----------
        sample : ClockSample
            The exchange's times [s].

        Returns
        -------
        bool
            True if it was kept (the offset is then that of the shortest round trip in the window).
        """
        if not (sample.rtt_s >= 0 and math.isfinite(sample.vehicle_s)):
            return False
        self._samples.append(sample)
        best = min(self._samples, key=lambda s: s.rtt_s)
        self._offset_s = best.offset_s
        r = [s.rtt_s for s in self._samples]
        low, high = (statistics.quantiles(r, n=4)[0], statistics.quantiles(r, n=10)[-1]) \
            if len(r) >= 2 else (r[0], r[0])
        self._delay_s = min(0.5 * max(low, 0.0), MAX_PREDICTION_S)
        self._delay_high_s = 0.5 * max(high, 0.0)
        return True

    def one_way_delay_s(self) -> float:
        """Half the round trip's lower quartile over the window [s] (0 before any exchange):
        the link's delay without the spikes that a busy process adds when it reads an answer
        late (which the median of a loaded machine's round trips is full of).

        Returns
        -------
        float
            The delay [s], at most :data:`MAX_PREDICTION_S`.
        """
        return self._delay_s

    def one_way_delay_high_s(self) -> float | None:
        """Half the round trip's 90th percentile over the window [s], None before any exchange:
        the delay that a choice of gains must allow for (a router's spikes count here, where
        :meth:`one_way_delay_s`, the delay to predict over, leaves them out).

        Returns
        -------
        float or None
            The delay [s].
        """
        return self._delay_high_s

    def rtt_stats_ms(self) -> dict[str, float]:
        """Round trip p50, max and min over the window [ms] (NaN before any exchange)."""
        if not self._samples:
            return {"rtt_p50_ms": math.nan, "rtt_min_ms": math.nan, "rtt_max_ms": math.nan}
        r = [s.rtt_s * 1e3 for s in self._samples]
        return {"rtt_p50_ms": statistics.median(r), "rtt_min_ms": min(r), "rtt_max_ms": max(r)}

    def now_s(self, local_s: float) -> float | None:
        """Vehicle time [s] at local monotonic time ``local_s``; None before any exchange.
        Non-decreasing in ``local_s``: an offset that dropped is slewed in at SLEW_RATE.

        Parameters
        ----------
        local_s : float
            Local monotonic time [s].

        Returns
        -------
        float or None
            Vehicle time [s].
        """
        if self._offset_s is None:
            return None
        t = local_s + self._offset_s
        if t < self._last_now_s and local_s >= self._last_local_s:
            # never backwards: advance at (1 - SLEW_RATE) of real time until caught up
            t = max(t, self._last_now_s + (1.0 - SLEW_RATE) * (local_s - self._last_local_s))
        if local_s >= self._last_local_s:
            self._last_now_s, self._last_local_s = t, local_s
        return t


def _rk4_function(p: VehicleParams) -> ca.Function:
    """``(x[18], u[4], f_load[3], f_quad[3], h, taut) -> x(t + h)``: one RK4 step of the rigid
    model (taut: the constraint tension; slack: no cable force) of
    :mod:`tpf_offboard.dynamics.models`, the step ``h`` [s] an input."""
    x = ca.SX.sym("x", S.N_PLANT)
    u = ca.SX.sym("u", S.N_INPUT)
    fl = ca.SX.sym("f_load", 3)
    fq = ca.SX.sym("f_quad", 3)
    h = ca.SX.sym("h")
    taut = ca.SX.sym("taut")

    def rhs(xx: ca.SX) -> ca.SX:
        tension = taut * ca.fmax(rigid_tension(xx, u, p, fl, fq), 0)
        return cable_rhs(xx, u, p, tension, fl, fq)

    xn, _ = rk4_step(rhs, x, h)
    return ca.Function("predict_rk4", [x, u, fl, fq, h, taut], [xn], {"cse": True})


class StatePredictor:
    """The state at a later vehicle time, through the inputs already sent.

    :meth:`sent` records each command at the vehicle time it acts (zero-order hold from then);
    :meth:`predict` integrates from an estimate's time to the target with those inputs and the
    estimate's force biases (world [N], payload then vehicle) held.

    Parameters
    ----------
    params : VehicleParams
        The nominal vehicle (the rigid model's parameters).
    horizon_s : float
        Inputs older than this before the newest [s] are forgotten.
    """

    def __init__(self, params: VehicleParams, horizon_s: float = 1.0) -> None:
        self._step = fast_call(_rk4_function(params), "delay-compensation prediction")
        self._times: list[float] = []
        self._inputs: list[np.ndarray] = []
        self._horizon_s = horizon_s

    def prepare(self) -> None:
        """Compile (or load) the step now. Blocking: call it off the event loop."""
        self._step.prepare()

    def sent(self, act_s: float, thrust_n: float, torque_flu_nm: np.ndarray) -> None:
        """A command that acts from vehicle time ``act_s`` [s] (thrust [N], torque body FLU
        [N m]); later ones replace any recorded at or after ``act_s``.

        Parameters
        ----------
        act_s : float
            Vehicle time [s] from which the command acts.
        thrust_n : float
            Collective thrust [N].
        torque_flu_nm : numpy.ndarray, shape (3,)
            Body torque, FLU [N m].
        """
        k = bisect.bisect_left(self._times, act_s)
        del self._times[k:], self._inputs[k:]
        u = np.empty(S.N_INPUT)
        u[S.TORQUE] = torque_flu_nm
        u[S.U_THRUST] = thrust_n
        self._times.append(act_s)
        self._inputs.append(u)
        cut = bisect.bisect_left(self._times, act_s - self._horizon_s)
        if cut > 1:
            del self._times[: cut - 1], self._inputs[: cut - 1]

    def predict(self, x18: np.ndarray, t_s: float, target_s: float, taut: bool,
                force_bias_n: np.ndarray | None = None,
                ground_z_m: float | None = None) -> np.ndarray:
        """The state (18) at ``target_s`` from ``x18`` at ``t_s`` [s, vehicle time];
        ``x18`` itself (a copy) when ``target_s <= t_s`` or no input was recorded. With
        ``ground_z_m`` (world z [m]) neither body falls through the floor (as the estimator's
        prediction).

        Parameters
        ----------
        x18 : numpy.ndarray, shape (18,)
            The state (:mod:`tpf_offboard.core.state` layout: world ENU z-up, body FLU).
        t_s : float
            Its vehicle time [s].
        target_s : float
            The vehicle time [s] to predict to.
        taut : bool
            The cable mode held over the prediction (taut: the rigid tension; slack: none).
        force_bias_n : numpy.ndarray, shape (6,), optional
            The estimated force biases [N, world ENU], payload then vehicle (default 0).
        ground_z_m : float, optional
            The floor's height [m, world z]; None: no floor.

        Returns
        -------
        numpy.ndarray, shape (18,)
            The predicted state (a new array).
        """
        x = np.array(x18, dtype=float)
        if target_s <= t_s or not self._times:
            return x
        fb = np.zeros(6) if force_bias_n is None else np.asarray(force_bias_n, dtype=float)
        fl, fq = fb[:3], fb[3:6]
        t = t_s
        k = bisect.bisect_right(self._times, t) - 1
        while t < target_s:
            nxt = self._times[k + 1] if k + 1 < len(self._times) else math.inf
            seg_end = min(nxt, target_s)
            u = self._inputs[max(k, 0)]
            dt = seg_end - t
            if dt > 0:
                n = max(1, math.ceil(dt / MAX_STEP_S - 1e-9))
                for _ in range(n):
                    x = np.asarray(self._step(x, u, fl, fq, dt / n, 1.0 if taut else 0.0),
                                   dtype=float).ravel()
                    if ground_z_m is not None:
                        for pos, vel in ((S.LOAD_POS, S.LOAD_VEL), (S.QUAD_POS, S.QUAD_VEL)):
                            if x[pos.start + 2] < ground_z_m:
                                x[pos.start + 2] = ground_z_m
                                x[vel.start + 2] = max(x[vel.start + 2], 0.0)
            t = seg_end
            k += 1
        return x
