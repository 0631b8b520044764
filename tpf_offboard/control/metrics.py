"""Flight figures from a state history: the summary keys shared by ``simulate``, the plant's
truth summary and the companion's estimate summary."""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from tpf_offboard.control.config import Reference, RefMode
from tpf_offboard.core import state as S
from tpf_offboard.core.compiled import CompiledFunction, try_compile
from tpf_offboard.paths.geometry import Path, PathDistance

CONVERGED_TOL_M = 0.02


@dataclass
class FlightMetrics:
    """Accumulates one sample per control period; :meth:`summary` gives the figures.

    Cross-track error is the payload's distance to the path [m]; "after convergence" means from
    the first time after which it stays within ``tol_m`` (2 cm) to the end.
    """

    path: Path
    reference: Reference
    tol_m: float = CONVERGED_TOL_M
    t: list[float] = field(default_factory=list)
    cross: list[float] = field(default_factory=list)
    speed_err: list[float] = field(default_factory=list)
    heading_err: list[float] = field(default_factory=list)
    thrust: list[float] = field(default_factory=list)
    torque: list[float] = field(default_factory=list)
    #: tilt of the vehicle's body z axis from the world's [rad]
    tilt: list[float] = field(default_factory=list)
    #: per sample: whether a limit acted
    saturated: list[bool] = field(default_factory=list, repr=False)
    #: (start, end) [s, same clock as ``t``] of a disturbance of limited duration (a push):
    #: the summary then reports the peak error from its start and the recovery after its end
    disturbance_s: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        #: distance [m] of a point to the path (shared with who needs it: one search window)
        self.distance = PathDistance(self.path)
        # one Function (x[18], lam0) -> (distance to the path, along-path rate): the payload's
        # refined distance from the nearest sample lam0 (PathDistance's) and d along/dt
        x = ca.SX.sym("x", S.N_PLANT)
        lam0 = ca.SX.sym("lam0")
        y, vel = x[S.LOAD_POS], x[S.LOAD_VEL]
        rate = ca.jtimes(self.path.along(y), y, vel)
        self._figures = ca.Function("flight_figures", [x, lam0],
                                    [ca.vertcat(self.distance.refine_expression(y, lam0), rate)],
                                    {"cse": True})
        self._compiled: CompiledFunction | None = None
        self._unavailable = False
        self._speed_mode = self.reference.mode is RefMode.SPEED

    def _series(self) -> tuple[list[float] | list[bool], ...]:
        """Every per-sample list, in step with ``t``."""
        return (self.t, self.cross, self.speed_err, self.heading_err, self.thrust, self.torque,
                self.tilt, self.saturated)

    def reset(self) -> None:
        """Forget every sample (a new evaluation window starts)."""
        for series in self._series():
            series.clear()

    @property
    def saturated_steps(self) -> int:
        """Samples in which a limit acted."""
        return sum(self.saturated)

    def truncate_after(self, t_s: float) -> int:
        """Forget the samples later than ``t_s`` [s] (an evaluation window that closed at
        ``t_s``, heard only later).

        Parameters
        ----------
        t_s : float
            The window's end [s], on the clock of ``t``.

        Returns
        -------
        int
            How many samples were dropped.
        """
        return self._drop(slice(bisect.bisect_right(self.t, t_s), None))

    def truncate_before(self, t_s: float) -> int:
        """Forget the samples earlier than ``t_s`` [s] (an evaluation window that opened at
        ``t_s``, heard only later).

        Parameters
        ----------
        t_s : float
            The window's start [s], on the clock of ``t``.

        Returns
        -------
        int
            How many samples were dropped.
        """
        return self._drop(slice(None, bisect.bisect_left(self.t, t_s)))

    def _drop(self, part: slice) -> int:
        """Delete the samples ``part`` from every series; how many there were."""
        n = len(self.t[part])
        for series in self._series():
            del series[part]
        return n

    def prepare(self) -> None:
        """Compile (or load) the figures' function now instead of at the first sample (that is
        the first step of path following). Blocking: call it off the event loop."""
        if self._compiled is None and not self._unavailable:
            self._compiled = try_compile(self._figures, "flight figures")
            self._unavailable = self._compiled is None
        self.distance.prepare()

    def _evaluate(self, x18: np.ndarray, lam0: float) -> tuple[float, float]:
        """(distance, along-path rate) by the compiled figures (compiled at the first call;
        casadi's virtual machine without a compiler)."""
        cf = self._compiled
        if cf is None and not self._unavailable:
            cf = self._compiled = try_compile(self._figures, "flight figures")
            self._unavailable = cf is None
        if cf is None:
            out = np.asarray(self._figures(np.asarray(x18, dtype=float), lam0)).ravel()
        else:
            cf.inputs[0][:] = x18
            cf.inputs[1][...] = lam0
            cf.call()
            out = cf.outputs[0]
        d, rate = out.tolist()
        return d, rate

    def add(self, t_s: float, x18: np.ndarray, thrust_n: float, torque_nm: np.ndarray,
            saturated: bool) -> None:
        """Record one control instant.

        Parameters
        ----------
        t_s : float
            Time [s].
        x18 : numpy.ndarray, shape (18,)
            The (true or estimated) state, world z-up.
        thrust_n : float
            The commanded thrust [N].
        torque_nm : numpy.ndarray, shape (3,)
            The commanded torque [N m], body FLU.
        saturated : bool
            Whether a limit acted.
        """
        self.t.append(t_s)
        dist, speed = self._evaluate(x18, self.distance.nearest_lam(x18[S.LOAD_POS]))
        self.cross.append(dist)
        if self._speed_mode:
            self.speed_err.append(speed - self.reference.speed)
        err = (float(x18[S.YAW]) - self.reference.heading_rad + math.pi) % (2 * math.pi) - math.pi
        self.heading_err.append(err)
        self.thrust.append(thrust_n)
        # max |torque| (a NaN wins, as numpy's max)
        t0, t1, t2 = np.asarray(torque_nm, dtype=float).ravel().tolist()
        a0, a1, a2 = abs(t0), abs(t1), abs(t2)
        peak = max(a0, a1, a2)
        self.torque.append(peak if not math.isnan(a0 + a1 + a2) else math.nan)
        self.saturated.append(bool(saturated))
        self.tilt.append(math.acos(max(-1.0, min(1.0, math.cos(float(x18[S.ROLL]))
                                                 * math.cos(float(x18[S.PITCH]))))))

    def recovered_after_s(self, end_s: float) -> float | None:
        """Time [s] from ``end_s`` until the payload is within ``tol_m`` of the path for good
        (0 when it never left after ``end_s``); None when it is not back by the last sample.

        Parameters
        ----------
        end_s : float
            When the disturbance ended [s].

        Returns
        -------
        float or None
            The time [s].
        """
        t = np.asarray(self.t)
        cross = np.asarray(self.cross)
        after = t >= end_s
        if not np.any(after):
            return None
        outside = np.nonzero(after & (cross > self.tol_m))[0]
        if len(outside) == 0:
            return 0.0
        i = int(outside[-1]) + 1
        return float(t[i] - end_s) if i < len(t) else None

    def converged_index(self) -> int | None:
        """The first sample from which the payload stays within ``tol_m`` of the path.

        Returns
        -------
        int or None
            The index, or None when it is not within the tolerance at the end.
        """
        cross = np.asarray(self.cross)
        outside = np.nonzero(cross > self.tol_m)[0]
        if len(outside) == 0:
            return 0
        i = int(outside[-1]) + 1
        return i if i < len(cross) else None

    def summary(self) -> dict[str, object]:
        """The flight's figures (the summary of ``simulate``, ``fly`` and the SITL truth).

        Returns
        -------
        dict
            Convergence and its time [s], cross-track RMS, max, final and settled [m], speed
            and heading error RMS ([m/s], [rad]), largest thrust [N], torque [N m] and tilt
            [deg], saturated steps, duration [s].
        """
        i = self.converged_index()
        cross = np.asarray(self.cross)
        after = cross[i:] if i is not None else cross[-1:]
        t = np.asarray(self.t)

        def rms(a: list[float] | np.ndarray, start: int) -> float:
            arr = np.asarray(a)[start:]
            return float(np.sqrt(np.mean(arr**2))) if len(arr) else float("nan")

        start = i if i is not None else len(cross)
        return {
            "converged": i is not None,
            "converged_after_s": float(t[i] - t[0]) if i is not None else None,
            "cross_track_rms_m": rms(after, 0) if i is not None else None,
            "cross_track_max_m": float(np.max(after)) if i is not None else None,
            "cross_track_final_m": float(cross[-1]) if len(cross) else None,
            # how far off it settles: the mean over the last 10 s
            "cross_track_settled_m": float(np.mean(cross[t >= t[-1] - 10.0])) if len(t) else None,
            "speed_error_rms_mps": rms(self.speed_err, start) if self.speed_err else None,
            "heading_error_rms_rad": rms(self.heading_err, start),
            "max_thrust_n": float(np.max(self.thrust)) if self.thrust else None,
            "max_torque_nm": float(np.max(self.torque)) if self.torque else None,
            "saturated_steps": self.saturated_steps,
            "duration_s": float(t[-1] - t[0]) if len(t) else 0.0,
            "max_tilt_deg": math.degrees(max(self.tilt)) if self.tilt else None,
            **self._disturbance_figures(t, cross),
        }

    def _disturbance_figures(self, t: np.ndarray, cross: np.ndarray) -> dict[str, object]:
        """Peak error from the disturbance's start and the recovery after its end [m, s];
        without a disturbance the peak after convergence (over the last 10 s if it never
        converged)."""
        d = self.disturbance_s
        if d is not None:
            during = cross[t >= d[0]]
        else:
            i = self.converged_index()
            during = cross[i:] if i is not None else cross[t >= t[-1] - 10.0] if len(t) else cross
        return {
            "disturbance_s": None if d is None else [d[0], d[1]],
            "cross_track_peak_m": float(np.max(during)) if len(during) else None,
            "recovered_after_s": None if d is None else self.recovered_after_s(d[1]),
        }
