"""Does the plant's clock run the way the companion was started? A pure check, no I/O.

A plant started with ``--lockstep`` closes every control period with a lockstep marker
(TIMESYNC ``tc1 = 0``, ``ts1`` = plant time) and advances only on setpoints; before the first
setpoint its clock stands still and it repeats the marker. A companion started without
``--lockstep`` would pace that plant by its wall-clock timer (about half real time, then a
failsafe), and one started with ``--lockstep`` against a real-time plant would wait for
markers that never come. :class:`ClockCheck` tells both cases from what arrives, so the
companion can stop at once with the reason.

A real PX4 also sends TIMESYNC requests with ``tc1 = 0`` (its TIMESYNC stream, at most 10 Hz,
``ts1`` = its boot time): those are at least 0.1 s of vehicle time apart, lockstep markers at
most one control period (or 0 s, repeated while the clock stands still), so markers count only
when several come closer together than :data:`MARKER_SPACING_MAX_S`. (A PX4 whose TIMESYNC
stream was set faster than 20 Hz would be taken for a lockstep plant: the companion then stops
before take-off and says why.)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

#: markers closer together than this [s of vehicle time] are lockstep markers (a control
#: period is 2-20 ms; PX4's own timesync requests are at least 0.1 s apart)
MARKER_SPACING_MAX_S: Final = 0.05
#: this many such markers in a row tell a lockstep plant
MARKERS_TO_TELL: Final = 3
#: started with --lockstep: vehicle time [s] that may pass with telemetry but no marker
NO_MARKER_AFTER_S: Final = 1.0

LOCKSTEP_PLANT = ("the plant runs in lockstep (a TIMESYNC marker every control period, its "
                  "clock waits for setpoints): start tpf-offboard with --lockstep")
REAL_TIME_PLANT = (f"no lockstep marker in {NO_MARKER_AFTER_S:g} s of vehicle time: the plant "
                   "runs in real time; start tpf-offboard without --lockstep")


@dataclass
class ClockCheck:
    """Feed it the vehicle's lockstep-style markers and its telemetry times; it returns the
    reason (once) when they contradict how the companion was started (``lockstep``)."""

    lockstep: bool
    _run: int = 0
    _last_marker_s: float | None = None
    _marker_seen: bool = False
    _first_sample_s: float | None = None
    _told: bool = False

    def on_marker(self, t_s: float) -> str | None:
        """A TIMESYNC with ``tc1 = 0`` from the vehicle, ``ts1`` as ``t_s`` [s].

        Parameters
        ----------
        t_s : float
            The marker's ``ts1`` as plant time [s].

        Returns
        -------
        str or None
            The reason to stop (once), when the markers show a lockstep plant but the companion
            runs in real time; else None.
        """
        self._marker_seen = True
        if self.lockstep:
            return None
        last, self._last_marker_s = self._last_marker_s, t_s
        close = last is not None and 0.0 <= t_s - last <= MARKER_SPACING_MAX_S
        self._run = self._run + 1 if close else 1
        return self._tell(LOCKSTEP_PLANT) if self._run >= MARKERS_TO_TELL else None

    def on_sample(self, t_s: float) -> str | None:
        """The vehicle time [s] of the newest telemetry sample.

        Parameters
        ----------
        t_s : float
            The sample's vehicle time [s].

        Returns
        -------
        str or None
            The reason to stop (once), when a companion started with ``--lockstep`` has seen
            :data:`NO_MARKER_AFTER_S` of telemetry without a marker; else None.
        """
        if not self.lockstep or self._marker_seen:
            return None
        if self._first_sample_s is None:
            self._first_sample_s = t_s
        return (self._tell(REAL_TIME_PLANT) if t_s - self._first_sample_s > NO_MARKER_AFTER_S
                else None)

    def _tell(self, reason: str) -> str | None:
        if self._told:
            return None
        self._told = True
        return reason
