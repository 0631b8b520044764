"""A synthetic flight that publishes every telemetry key: for tests, benchmarks and trying the
dashboard without the companion (``python -m tpf_offboard.telemetry.synthetic``).

The payload converges onto a horizontal circle (radius 1 m, 0.3 m above ground: the paper's
experiment) from 0.5 m outside it and then goes round at 0.4 m/s; the vehicle hangs
``cable_length_m`` above the payload. Numbers are plausible, not dynamics.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import sys
import time
from collections.abc import Sequence
from typing import Final

from tpf_offboard.telemetry import keys
from tpf_offboard.telemetry.schemas import (
    EventMsg,
    MissionMsg,
    SetpointMsg,
    StateMsg,
    StatusMsg,
    TelemetryMsg,
    TransverseMsg,
    TruthMsg,
)
from tpf_offboard.telemetry.zenoh_io import (
    TelemetryPublisher,
    ZenohConfig,
    add_zenoh_arguments,
    zenoh_config_from_args,
)

RADIUS_M: Final = 1.0
HEIGHT_M: Final = 0.3
CABLE_M: Final = 1.0
SPEED_M_S: Final = 0.4
MAX_THRUST_N: Final = 16.0
MAX_TORQUE_NM: Final = 0.8
#: time constant of the synthetic convergence onto the path [s]
TAU_S: Final = 2.0


def mission(name: str = "synthetic-circle", n: int = 300) -> MissionMsg:
    """A circle mission message (radius :data:`RADIUS_M`, height :data:`HEIGHT_M`).

    Parameters
    ----------
    name : str
        The mission's name.
    n : int
        Segments of the path (n + 1 points, closed).

    Returns
    -------
    MissionMsg
        The message (path world ENU [m], limits, raw YAML).
    """
    pts = tuple(
        (RADIUS_M * math.cos(2 * math.pi * k / n), RADIUS_M * math.sin(2 * math.pi * k / n),
         HEIGHT_M)
        for k in range(n + 1)
    )
    raw = f"name: {name}\npath: {{type: circle, radius: {RADIUS_M}, z: {HEIGHT_M}}}\n"
    return MissionMsg(name, pts, MAX_THRUST_N, MAX_TORQUE_NM, CABLE_M, raw)


def phase_at(t_s: float) -> str:
    """The synthetic flight's phase at ``t_s`` [s] (``takeoff`` for 1 s, then ``follow``).

    Parameters
    ----------
    t_s : float
        Flight time [s].

    Returns
    -------
    str
        The phase's name.
    """
    return "takeoff" if t_s < 1.0 else "follow"


def sample(t_s: float, vehicle: str = "v1") -> dict[str, TelemetryMsg]:
    """The control-rate messages at time ``t_s`` [s]: state, transverse, setpoint, truth.

    Parameters
    ----------
    t_s : float
        Flight time [s].
    vehicle : str
        The vehicle's name.

    Returns
    -------
    dict of str to TelemetryMsg
        Key suffix -> message; the payload goes round the circle at :data:`SPEED_M_S` with an
        error that decays with :data:`TAU_S`.
    """
    w = SPEED_M_S / RADIUS_M
    th = w * t_s
    off = 0.5 * math.exp(-t_s / TAU_S)  # radial error [m], decays onto the path
    dz = 0.2 * math.exp(-t_s / TAU_S)
    r = RADIUS_M + off
    c, s = math.cos(th), math.sin(th)
    load = (r * c, r * s, HEIGHT_M + dz)
    vr = -off / TAU_S
    load_v = (vr * c - r * w * s, vr * s + r * w * c, -dz / TAU_S)
    swing = 0.05 * math.sin(3.0 * t_s)
    quad = (load[0] + swing * c, load[1] + swing * s, load[2] + CABLE_M)
    quad_v = load_v
    euler = (0.1 * math.sin(2 * t_s), 0.1 * math.cos(2 * t_s), th + math.pi / 2)
    rate = (0.2 * math.cos(2 * t_s), -0.2 * math.sin(2 * t_s), w)
    tension = 0.2 * 9.81 * (1 + 0.05 * math.sin(5 * t_s))
    state = StateMsg(t_s, load, load_v, quad, quad_v, euler, rate, tension, 0.002)
    truth = TruthMsg(t_s, load, load_v, quad, quad_v, euler, rate, tension, 0.0, True)
    along = r * w
    tr = TransverseMsg(
        t_s,
        xi=(off, vr, off / TAU_S**2, 0.0, 0.0, 0.0),
        zeta=(dz, -dz / TAU_S, dz / TAU_S**2, 0.0, 0.0, 0.0),
        eta=(RADIUS_M * th, along, 0.0, 0.0, 0.0, 0.01 * math.sin(40 * t_s)),
        mu=(euler[2], w),
        cross_track_m=math.hypot(off, dz),
        along_speed=along,
        condition=3.0 + off,
    )
    thrust = 1.2 * 9.81 * (1 + 0.3 * math.exp(-t_s / TAU_S)) + 0.3 * math.sin(4 * t_s)
    torque = (0.3 * math.sin(2 * t_s), 0.3 * math.cos(2 * t_s), 0.05 * math.sin(t_s))
    sp = SetpointMsg(t_s, "rates", thrust, thrust / MAX_THRUST_N, torque, rate,
                     thrust > MAX_THRUST_N, MAX_THRUST_N, MAX_TORQUE_NM)
    return {keys.STATE: state, keys.TRANSVERSE: tr, keys.SETPOINT: sp, keys.TRUTH: truth}


def status(t_s: float, vehicle: str, drops: int, ticks: int) -> StatusMsg:
    """A status message with fixed loop figures.

    Parameters
    ----------
    t_s : float
        Flight time [s].
    vehicle : str
        The vehicle's name.
    drops : int
        Samples the publisher has dropped.
    ticks : int
        Periods published so far.

    Returns
    -------
    StatusMsg
        The message.
    """
    return StatusMsg(
        t_s, vehicle, phase_at(t_s), None, {"ticks": ticks},
        {"period_p50_ms": 5.0, "period_p99_ms": 5.4, "period_max_ms": 6.0, "overruns": 0.0},
        drops,
    )


async def run(
    vehicle: str,
    config: ZenohConfig,
    rate_hz: float = 50.0,
    duration_s: float | None = None,
    status_hz: float = 5.0,
) -> None:
    """Publishes the synthetic flight of ``vehicle`` at ``rate_hz`` for ``duration_s`` [s].

    Parameters
    ----------
    vehicle : str
        The vehicle's name in the keys.
    config : ZenohConfig
        The Zenoh session's configuration.
    rate_hz : float
        Samples per second [Hz] (wall clock).
    duration_s : float, optional
        How long [s]; None: until cancelled.
    status_hz : float
        Status messages per second [Hz].
    """
    period = 1.0 / rate_hz
    every = max(1, round(rate_hz / status_hz))
    async with TelemetryPublisher(vehicle, config) as pub:
        pub.publish(keys.MISSION, mission())
        pub.publish(keys.EVENT, EventMsg(0.0, "phase", "takeoff"))
        t0 = time.monotonic()
        k = 0
        phase = phase_at(0.0)
        while duration_s is None or k * period < duration_s:
            t = k * period
            for suffix, msg in sample(t, vehicle).items():
                pub.publish(suffix, msg)
            if phase_at(t) != phase:
                phase = phase_at(t)
                pub.publish(keys.EVENT, EventMsg(t, "phase", phase))
            if k % every == 0:
                pub.publish(keys.STATUS, status(t, vehicle, pub.drops, k))
            k += 1
            await asyncio.sleep(max(0.0, t0 + k * period - time.monotonic()))


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m tpf_offboard.telemetry.synthetic``: publish a synthetic flight; returns 0."""
    p = argparse.ArgumentParser(description="publish a synthetic flight on every telemetry key")
    p.add_argument("--vehicle", default="v1")
    p.add_argument("--rate", type=float, default=50.0, help="Hz")
    p.add_argument("--duration", type=float, default=None, help="s (default: forever)")
    add_zenoh_arguments(p)
    args = p.parse_args(argv)
    with contextlib.suppress(KeyboardInterrupt):
        asyncio.run(run(args.vehicle, zenoh_config_from_args(args, "hub"), args.rate,
                        args.duration))
    return 0


if __name__ == "__main__":
    sys.exit(main())
