"""MAVLink telemetry -> estimator samples in the internal frames (world ENU z-up, body FLU).

This is the only place where incoming NED/FRD data is converted (with
:mod:`tpf_offboard.mavlink.frames`). Timestamps are the vehicle's clock: ``time_usec`` or
``time_boot_ms``. A message with a non-finite field is rejected (counted) here, before it can
reach the estimator.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np

from tpf_offboard.estimation.samples import (
    AccelSample,
    AttitudeSample,
    GyroSample,
    Measurement,
    PayloadPositionSample,
    QuadPoseSample,
)
from tpf_offboard.mavlink import frames

#: HIGHRES_IMU ``fields_updated`` bits (HIGHRES_IMU_UPDATED_XACC..ZACC, ..XGYRO..ZGYRO): PX4
#: sets the bits of the sensors that updated; a field whose bit is clear (in a non-zero mask)
#: holds a repeated value
HIGHRES_ACCEL_BITS: Final = 0b000111
HIGHRES_GYRO_BITS: Final = 0b111000


def _finite(*vals: float) -> bool:
    return all(math.isfinite(v) for v in vals)


def _vec(v: np.ndarray) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


@dataclass
class AdapterCounters:
    """Messages converted and rejected, by MAVLink message name (rejected: ``name:reason``)."""

    converted: Counter[str] = field(default_factory=Counter)
    rejected: Counter[str] = field(default_factory=Counter)


@dataclass
class TelemetryAdapter:
    """Turns the vehicle's and the payload's MAVLink messages into samples.

    * vehicle (``vehicle_system``): ATTITUDE_QUATERNION (31) -> attitude + gyro; HIGHRES_IMU
      (105) -> gyro and accelerometer (specific force, FRD -> FLU), each only when its
      ``fields_updated`` bits are set (or the mask is 0); ODOMETRY (331) or
      VISION_POSITION_ESTIMATE (102) or ATT_POS_MOCAP (138) -> vehicle pose;
      LOCAL_POSITION_NED (32) is not used (mocap is better);
    * payload (``payload_system``): ODOMETRY (331), VISION_POSITION_ESTIMATE (102) or
      LOCAL_POSITION_NED (32) -> payload position.
    """

    vehicle_system: int = 1
    payload_system: int = 2
    counters: AdapterCounters = field(default_factory=AdapterCounters)
    #: newest vehicle timestamp seen [s]
    latest_t_s: float = -math.inf

    def convert(self, msg: Any) -> list[Measurement]:
        """Convert one MAVLink message into estimator samples.

        Parameters
        ----------
        msg : pymavlink message
            A decoded message from the vehicle or the payload system (others are ignored).

        Returns
        -------
        list of Measurement
            The samples in the internal frames (world ENU z-up positions [m], body FLU rates
            [rad/s] and specific force [m/s^2], attitude body -> world), stamped with the vehicle's
            clock [s]; empty for a message of another system, an unused type, or a rejected one
            (a non-finite field: counted in ``counters.rejected``).
        """
        src = msg.get_srcSystem()
        kind = msg.get_type()
        try:
            if src == self.payload_system:
                out = self._payload(kind, msg)
            elif src == self.vehicle_system:
                out = self._vehicle(kind, msg)
            else:
                return []
        except ValueError as exc:
            self.counters.rejected[f"{kind}:{exc}"] += 1
            return []
        for s in out:
            self.latest_t_s = max(self.latest_t_s, s.t_s)
        if out:
            self.counters.converted[kind] += 1
        return out

    def _vehicle(self, kind: str, m: Any) -> list[Measurement]:
        if kind == "ATTITUDE_QUATERNION":
            t = m.time_boot_ms * 1e-3
            q = [m.q1, m.q2, m.q3, m.q4]
            w = [m.rollspeed, m.pitchspeed, m.yawspeed]
            if not _finite(*q, *w) or abs(math.sqrt(sum(c * c for c in q)) - 1.0) > 0.01:
                raise ValueError("non-finite or non-unit")
            qe = frames.quat_ned_frd_to_enu_flu_floats(*q)
            return [AttitudeSample(t, qe), GyroSample(t, frames.frd_to_flu_floats(w))]
        if kind == "HIGHRES_IMU":
            w, a = [m.xgyro, m.ygyro, m.zgyro], [m.xacc, m.yacc, m.zacc]
            t = m.time_usec * 1e-6
            # a sender that leaves the bitmask at 0 does not use it: every field counts as new
            upd = int(m.fields_updated) or HIGHRES_GYRO_BITS | HIGHRES_ACCEL_BITS
            out: list[Measurement] = []
            if upd & HIGHRES_GYRO_BITS == HIGHRES_GYRO_BITS:
                if not _finite(*w):
                    raise ValueError("non-finite")
                out.append(GyroSample(t, frames.frd_to_flu_floats(w)))
            if upd & HIGHRES_ACCEL_BITS == HIGHRES_ACCEL_BITS:
                if not _finite(*a):
                    raise ValueError("non-finite")
                # specific force FRD -> FLU (a vector: no gravity is added or removed here)
                out.append(AccelSample(t, frames.frd_to_flu_floats(a)))
            return out
        if kind == "ODOMETRY":
            if m.frame_id not in (1, 20):  # MAV_FRAME_LOCAL_NED, LOCAL_FRD
                raise ValueError("frame")
            p, q = [m.x, m.y, m.z], list(m.q)
            if not _finite(*p, *q):
                raise ValueError("non-finite")
            qe = frames.quat_ned_frd_to_enu_flu_floats(*q)
            return [QuadPoseSample(m.time_usec * 1e-6, frames.ned_to_enu_floats(p), quat_wxyz=qe)]
        if kind == "VISION_POSITION_ESTIMATE":
            p, e = [m.x, m.y, m.z], [m.roll, m.pitch, m.yaw]
            if not _finite(*p, *e):
                raise ValueError("non-finite")
            eu = frames.euler_ned_frd_to_enu_flu(e)
            return [QuadPoseSample(m.usec * 1e-6, frames.ned_to_enu_floats(p),
                                   euler_zyx_rad=_vec(eu))]
        return []

    def _payload(self, kind: str, m: Any) -> list[Measurement]:
        if kind == "ODOMETRY":
            p, t = [m.x, m.y, m.z], m.time_usec * 1e-6
        elif kind == "VISION_POSITION_ESTIMATE":
            p, t = [m.x, m.y, m.z], m.usec * 1e-6
        elif kind == "LOCAL_POSITION_NED":
            p, t = [m.x, m.y, m.z], m.time_boot_ms * 1e-3
        else:
            return []
        if not _finite(*p):
            raise ValueError("non-finite")
        return [PayloadPositionSample(t, frames.ned_to_enu_floats(p))]
