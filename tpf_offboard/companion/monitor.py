"""The failsafe monitor: a pure check of one control period's facts against the mission's
limits. No sockets, no clock, no printing: :class:`~tpf_offboard.companion.runner.Companion`
feeds it and takes the verdict's action (HOLD or LAND, or nothing when the autopilot already has
the vehicle).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tpf_offboard.companion.phases import Phase
from tpf_offboard.core import state as S
from tpf_offboard.estimation.ekf import StateEstimate
from tpf_offboard.mission.schema import FlightSpec

#: the estimate's position std must exceed ``flight.max_position_std_m`` this long [s] to count
#: as a divergence (the first fixes after a telemetry gap shrink it within a few periods)
DIVERGED_AFTER_S = 0.1
#: phases with the vehicle in the air under the companion's setpoints
AIRBORNE = frozenset({Phase.TAKEOFF, Phase.LIFT, Phase.DAMP, Phase.FOLLOW, Phase.LOWER})
#: phases that need the payload's track (the cable is taut and the payload is being moved)
PAYLOAD_TRACKED = frozenset({Phase.LIFT, Phase.DAMP, Phase.FOLLOW})


@dataclass(frozen=True)
class VehicleFacts:
    """What the vehicle's HEARTBEAT last said."""

    heard: bool
    offboard: bool
    armed: bool
    mode_name: str  # for the message: the PX4 mode's name, or the raw custom mode in hex


@dataclass(frozen=True)
class Verdict:
    """A failsafe to take: ``reason`` for the log and summary; ``command`` False when the
    autopilot already owns the vehicle (nothing must fight it with another mode change)."""

    reason: str
    command: bool = True


class FailsafeMonitor:
    """Checks, in order, each period: the vehicle still in OFFBOARD and armed, telemetry
    fresh, the estimate finite and not diverged, tilt, geofence, payload track, distance from the
    path during following. Holds only the timer of the divergence check.

    Parameters
    ----------
    flight : FlightSpec
        The mission's flight limits (timeouts [s], tilt [rad], geofence [m], track limits [m]).
    """

    def __init__(self, flight: FlightSpec) -> None:
        self.flight = flight
        #: since when [s, vehicle time] the position std has exceeded its limit
        self._std_large_since_s: float | None = None

    def check(self, t_s: float, phase: Phase, vehicle: VehicleFacts, last_sample_t_s: float,
              est: StateEstimate | None, cross_track_m: float,
              planned_offset_m: float) -> Verdict | None:
        """The first limit broken at vehicle time ``t_s`` [s], or None.

        Parameters
        ----------
        t_s : float
            Vehicle time [s].
        phase : Phase
            The runner's phase.
        vehicle : VehicleFacts
            The vehicle's mode and arming state from its HEARTBEAT.
        last_sample_t_s : float
            Vehicle time [s] of the newest telemetry sample.
        est : StateEstimate or None
            This period's estimate (None before it has converged).
        cross_track_m : float
            The payload's distance from the path [m] (world frame) while following.
        planned_offset_m : float
            Where the shaped approach wants the payload now [m off the path]: a payload that
            starts far off is not "too far" while it is on its way in.

        Returns
        -------
        Verdict or None
            The failsafe to take (reason, whether to command it), or None when every check holds.
        """
        f = self.flight
        airborne = phase in AIRBORNE
        if airborne and vehicle.heard and (not vehicle.offboard or not vehicle.armed):
            # the autopilot's own failsafe (offboard loss), a pilot, or a restarted autopilot
            # owns the vehicle now: stop, and do not fight it with another mode change
            return Verdict(f"vehicle left OFFBOARD (now {vehicle.mode_name}, "
                           f"{'armed' if vehicle.armed else 'disarmed'})", command=False)
        if airborne and t_s - last_sample_t_s > f.telemetry_timeout_s:
            return Verdict(f"telemetry stale: nothing new for {t_s - last_sample_t_s:.2f} s "
                           f"(limit {f.telemetry_timeout_s} s)")
        if est is None:
            return None
        x = est.x
        if airborne:
            std = math.sqrt(max(float(np.max(np.diag(est.covariance)[S.QUAD_POS])), 0.0))
            # a large std right after a gap in the telemetry is the gap, not a divergence: the
            # first fixes after it shrink it again; diverged means large for DIVERGED_AFTER_S
            if std <= f.max_position_std_m:
                self._std_large_since_s = None
            elif self._std_large_since_s is None:
                self._std_large_since_s = t_s
            if not np.all(np.isfinite(x)) or (
                    self._std_large_since_s is not None
                    and t_s - self._std_large_since_s >= DIVERGED_AFTER_S):
                return Verdict(f"estimator diverged (position std {std:.3f} m > "
                               f"{f.max_position_std_m} m for {DIVERGED_AFTER_S} s)")
            tilt = math.degrees(max(abs(x[S.ROLL]), abs(x[S.PITCH])))
            if tilt > f.max_tilt_deg:
                return Verdict(f"roll/pitch {tilt:.1f} deg exceeds {f.max_tilt_deg} deg")
            if f.geofence is not None:
                lo, hi = np.asarray(f.geofence.min_m), np.asarray(f.geofence.max_m)
                for name, pos in (("vehicle", x[S.QUAD_POS]), ("payload", x[S.LOAD_POS])):
                    if np.any(pos < lo) or np.any(pos > hi):
                        return Verdict(f"{name} left the geofence at ({pos[0]:.2f}, "
                                       f"{pos[1]:.2f}, {pos[2]:.2f}) m")
        if phase in PAYLOAD_TRACKED and est.payload_lost:
            return Verdict(f"payload track lost for {est.payload_age_s:.2f} s (limit "
                           f"{f.max_payload_age_s} s)")
        if phase is Phase.FOLLOW:
            limit = f.max_cross_track_m + planned_offset_m
            if cross_track_m > limit:
                return Verdict(f"payload {cross_track_m:.2f} m from the path (limit "
                               f"{limit:.2f} m)")
        return None
