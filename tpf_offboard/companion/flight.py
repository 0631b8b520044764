"""The flight state machine of the airborne phases: take-off with a slack cable, lift, damping
the swing at the hand-over point, path following, putting the payload down. Pure: it reads the
period's estimate and returns a :class:`Decision`; the runner holds the phase, applies the
position target and takes the actions a transition calls for (starting the transverse
controller, commanding the descent, LAND).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tpf_offboard.companion.phases import Phase
from tpf_offboard.core import state as S
from tpf_offboard.estimation.ekf import StateEstimate
from tpf_offboard.mission.schema import Mission

#: height of the ground [m, world z-up] (the estimator's floor too)
GROUND_Z_M = 0.0
#: the payload counts as lifted this far above the ground [m] (with a taut cable)
LIFTED_ABOVE_GROUND_M = 0.05
#: the vehicle counts as at the hand-over point within this distance [m]
AT_HANDOVER_M = 0.1
#: and as still below this speed [m/s] (with the payload's swing below
#: ``flight.damp_max_swing_m_s``)
STILL_BELOW_M_S = 0.1
#: the payload counts as put down this close to the ground [m] ...
ON_GROUND_WITHIN_M = 0.03
#: ... with a slack cable or a tension below this fraction of the hover tension
ON_GROUND_TENSION_FRACTION = 0.3
#: ... for this long [s] before LAND is commanded
ON_GROUND_FOR_S = 0.5
#: ``flight.end: stop`` ends once the payload is slower than this [m/s] ...
STOPPED_BELOW_M_S = 0.02
#: ... and path following has run at least this long [s]
STOP_CHECK_AFTER_S = 2.0
#: path following ends at the latest after this many mission durations, whatever ``end`` says
MAX_DURATIONS = 4.0


@dataclass(frozen=True)
class Decision:
    """What one period of the state machine asks for.

    ``hold_m`` / ``hold_yaw_rad``: the position target of the vehicle (world ENU [m], yaw
    [rad]) for the position controller this period, or None to leave it as it is.
    ``next_phase``: the phase to enter (None: stay; FAILSAFE: take the failsafe), ``why``
    the reason for the log.
    """

    hold_m: np.ndarray | None = None
    hold_yaw_rad: float = 0.0
    next_phase: Phase | None = None
    why: str = ""


class FlightStateMachine:
    """The airborne phases of one mission (TAKEOFF, LIFT, DAMP, FOLLOW, LOWER).

    Parameters
    ----------
    mission : Mission
        The validated mission: the flight spec (margins, speeds, timeouts), the vehicle's
        cable length and hover tension, the start position of the payload and the path.
    """

    def __init__(self, mission: Mission) -> None:
        self.mission = mission
        self.flight = mission.flight
        p = mission.vehicle
        self.cable_length_m = p.cable_length_m
        self.hover_tension_n = p.hover_tension_n
        start = np.asarray(mission.start_load_position_m, dtype=float)
        #: the vehicle's hand-over point: above the payload's start by the cable's length
        self.handover_m = start + np.array([0.0, 0.0, self.cable_length_m])
        self._damp_ok_since_s: float | None = None
        self._lowered_since_s: float | None = None
        self._follow_start_s: float | None = None
        self._along_last: float | None = None
        #: along-path distance travelled since path following started [along-units]
        self.along_travel = 0.0

    def follow_started(self, t_s: float, along: float) -> None:
        """Path following starts at vehicle time ``t_s`` [s] with the payload at ``along``.

        Parameters
        ----------
        t_s : float
            Vehicle time [s] at which the path following starts.
        along : float
            The payload's along-path coordinate there (the path's parameter, [m] for an
            arc-length parametrised path).
        """
        self._follow_start_s = t_s
        self._along_last = along
        self.along_travel = 0.0

    def advance(self, phase: Phase, phase_since_s: float, t_s: float, est: StateEstimate,
                along: float | None = None) -> Decision:
        """One period in an airborne phase.

        Parameters
        ----------
        phase : Phase
            The runner's phase; other phases than the airborne ones return an empty decision.
        phase_since_s : float
            Vehicle time [s] the phase was entered.
        t_s : float
            Vehicle time [s].
        est : StateEstimate
            This period's estimate (world z-up state, tension [N], taut flag).
        along : float, optional
            The payload's along-path coordinate (FOLLOW only).

        Returns
        -------
        Decision
            The vehicle's position target (world ENU [m], yaw [rad]) or None, the phase to enter
            (None: stay) and why.
        """
        f, x, yaw = self.flight, est.x, self.mission.start_yaw_rad
        if phase is Phase.TAKEOFF:
            # climb above the payload until the cable is taut and the payload lifts off
            load = x[S.LOAD_POS]
            target = np.array([load[0], load[1],
                               GROUND_Z_M + self.cable_length_m + f.lift_margin_m])
            if load[2] > GROUND_Z_M + LIFTED_ABOVE_GROUND_M and est.taut:
                return Decision(target, yaw, Phase.LIFT,
                                f"payload lifted (tension {est.tension_n:.2f} N)")
            if t_s - phase_since_s >= f.takeoff_timeout_s:
                return Decision(target, yaw, Phase.FAILSAFE,
                                f"payload not lifted {f.takeoff_timeout_s:g} s after take-off "
                                f"(payload {load[2]:.2f} m up, cable "
                                f"{'taut' if est.taut else 'slack'}: is the cable "
                                f"{self.cable_length_m:g} m long?)")
            return Decision(target, yaw)
        if phase is Phase.LIFT:
            off = float(np.linalg.norm(x[S.QUAD_POS] - self.handover_m))
            if off < AT_HANDOVER_M:
                self._damp_ok_since_s = None
                return Decision(self.handover_m, yaw, Phase.DAMP, "at the hand-over point")
            if t_s - phase_since_s >= f.lift_timeout_s:
                return Decision(self.handover_m, yaw, Phase.FAILSAFE,
                                f"not at the hand-over point {f.lift_timeout_s:g} s after the "
                                f"lift ({off:.2f} m from it)")
            return Decision(self.handover_m, yaw)
        if phase is Phase.DAMP:
            calm = (np.linalg.norm(x[S.LOAD_VEL]) < f.damp_max_swing_m_s
                    and np.linalg.norm(x[S.QUAD_VEL]) < STILL_BELOW_M_S
                    and np.linalg.norm(x[S.QUAD_POS] - self.handover_m) < AT_HANDOVER_M)
            if not calm:
                self._damp_ok_since_s = None
            elif self._damp_ok_since_s is None:
                self._damp_ok_since_s = t_s
            if self._damp_ok_since_s is not None and t_s - self._damp_ok_since_s >= f.damp_time_s:
                return Decision(self.handover_m, yaw, Phase.FOLLOW, "swing damped")
            damping_s = t_s - phase_since_s
            if damping_s >= f.damp_timeout_s:
                swing = float(np.linalg.norm(x[S.LOAD_VEL]))
                if swing <= f.handover_max_swing_m_s:
                    return Decision(self.handover_m, yaw, Phase.FOLLOW,
                                    f"swing still {swing:.2f} m/s after {damping_s:.1f} s; the "
                                    "path-following controller takes it over")
                if damping_s >= f.damp_give_up_s:
                    return Decision(self.handover_m, yaw, Phase.FAILSAFE,
                                    f"swing still {swing:.2f} m/s after {damping_s:.1f} s of "
                                    f"damping, above the hand-over limit "
                                    f"{f.handover_max_swing_m_s:g} m/s: path following not "
                                    "started")
            return Decision(self.handover_m, yaw)
        if phase is Phase.FOLLOW:
            assert along is not None, "FOLLOW needs the along-path coordinate"
            done = self._follow_done(t_s, est, along)
            if done is not None:
                self._lowered_since_s = None
                return Decision(next_phase=Phase.LOWER, why=f"{done}; putting the payload down")
            return Decision()
        if phase is Phase.LOWER:
            load = x[S.LOAD_POS]
            on_ground = load[2] < GROUND_Z_M + ON_GROUND_WITHIN_M and (
                not est.taut or est.tension_n < ON_GROUND_TENSION_FRACTION * self.hover_tension_n)
            if not on_ground:
                self._lowered_since_s = None
            elif self._lowered_since_s is None:
                self._lowered_since_s = t_s
            elif t_s - self._lowered_since_s > ON_GROUND_FOR_S:
                return Decision(next_phase=Phase.LAND, why="payload on the ground; commanding LAND")
        return Decision()

    def _follow_done(self, t_s: float, est: StateEstimate, along: float) -> str | None:
        f, path = self.flight, self.mission.path
        if self._along_last is not None:
            d = along - self._along_last
            if path.along_period is not None:
                d = (d + path.along_period / 2) % path.along_period - path.along_period / 2
            self.along_travel += d
        self._along_last = along
        assert self._follow_start_s is not None, "follow_started() first"
        elapsed = t_s - self._follow_start_s
        duration = self.mission.duration_s
        if f.end == "time" and elapsed >= duration:
            return f"time limit {duration:g} s reached"
        if f.end == "laps" and path.along_period is not None and \
                abs(self.along_travel) >= f.laps * path.along_period:
            return f"{f.laps:g} laps done"
        if f.end == "stop" and elapsed > STOP_CHECK_AFTER_S and \
                np.linalg.norm(est.x[S.LOAD_VEL]) < STOPPED_BELOW_M_S:
            return "stopped at the stop point"
        if elapsed >= MAX_DURATIONS * duration:
            return f"time limit ({MAX_DURATIONS:g}x duration) reached"
        return None
