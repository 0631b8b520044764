"""The accelerometer path: the plant's HIGHRES_IMU (specific force, body FRD) as MAVLink bytes,
parsed and converted by the companion's adapter into the estimator's AccelSample (body FLU),
and the estimator's accelerometer update against the plant's truth."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tpf_sim.telemetry import NO_NOISE, TelemetryBuilder

from tpf_offboard.companion.adapter import TelemetryAdapter
from tpf_offboard.core import rotations as rot
from tpf_offboard.core import state as S
from tpf_offboard.core.params import VehicleParams
from tpf_offboard.dynamics.models import hover_state
from tpf_offboard.estimation.ekf import AccelSample, GyroSample
from tpf_offboard.mavlink import codec
from tpf_offboard.mavlink.transport import mavlink2 as M

pytestmark = pytest.mark.unit

#: float32 on the wire: a specific force of ~10 m/s^2 keeps about 1e-6 m/s^2
WIRE_TOL_M_S2 = 1e-5


def _imu_bytes(euler: tuple[float, float, float], accel_enu: np.ndarray, rate_flu: np.ndarray,
               fields_updated: int | None = None) -> bytes:
    """The bytes of the plant's HIGHRES_IMU for a vehicle at ``euler`` (ZYX, FLU -> ENU)
    accelerating at ``accel_enu`` [m/s^2] and turning at ``rate_flu`` [rad/s]."""
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    x = hover_state(VehicleParams(), (0.0, 0.0, 1.0))
    x[S.EULER] = euler
    x[S.RATE] = rate_flu
    msg = TelemetryBuilder(mav, NO_NOISE, seed=0).highres_imu(1_234_000, x, accel_enu, 9.81)
    if fields_updated is not None:
        msg.fields_updated = fields_updated
    return bytes(msg.pack(mav))


def test_highres_imu_bytes_to_flu_specific_force() -> None:
    """Tilted, yawed and accelerating: the adapter's AccelSample is R^T (a + g e3) in FLU, and
    the gyro sample the FLU rates (FRD -> FLU flips y and z)."""
    euler = (0.3, -0.2, 2.5)
    accel = np.array([1.5, -0.7, 2.0])
    rate = np.array([0.4, -0.3, 0.2])
    msgs = codec.parse_datagram(_imu_bytes(euler, accel, rate))
    assert msgs is not None and len(msgs) == 1
    assert msgs[0].get_type() == "HIGHRES_IMU"
    out = TelemetryAdapter().convert(msgs[0])
    acc = [s for s in out if isinstance(s, AccelSample)]
    gyro = [s for s in out if isinstance(s, GyroSample)]
    assert len(acc) == 1 and len(gyro) == 1
    R = np.asarray(rot.euler_zyx_to_rotation(*euler))
    want = R.T @ (accel + np.array([0.0, 0.0, 9.81]))
    np.testing.assert_allclose(acc[0].specific_force_flu_m_s2, want, atol=WIRE_TOL_M_S2)
    np.testing.assert_allclose(gyro[0].rate_flu_rad_s, rate, atol=1e-6)
    assert acc[0].t_s == pytest.approx(1.234, abs=1e-9)
    # hovering level: the accelerometer reads +g along body z up (FLU), -g in FRD on the wire
    level = codec.parse_datagram(_imu_bytes((0.0, 0.0, 0.0), np.zeros(3), np.zeros(3)))
    assert level is not None
    assert level[0].zacc == pytest.approx(-9.81, abs=WIRE_TOL_M_S2)
    (a,) = [s for s in TelemetryAdapter().convert(level[0]) if isinstance(s, AccelSample)]
    np.testing.assert_allclose(a.specific_force_flu_m_s2, (0.0, 0.0, 9.81), atol=WIRE_TOL_M_S2)


def test_highres_imu_fields_not_updated_are_not_used() -> None:
    """A HIGHRES_IMU whose accelerometer bits are clear holds no new accelerometer reading: only
    the gyro is converted. A mask of 0 is a sender that does not fill it: both are."""
    data = _imu_bytes((0.1, 0.0, 0.0), np.zeros(3), np.zeros(3), fields_updated=0b111000)
    msgs = codec.parse_datagram(data)
    assert msgs is not None
    out = TelemetryAdapter().convert(msgs[0])
    assert [type(s) for s in out] == [GyroSample]
    zero = codec.parse_datagram(_imu_bytes((0.1, 0.0, 0.0), np.zeros(3), np.zeros(3),
                                           fields_updated=0))
    assert zero is not None
    assert [type(s) for s in TelemetryAdapter().convert(zero[0])] == [GyroSample, AccelSample]


def test_highres_imu_non_finite_accel_rejected() -> None:
    """A NaN accelerometer field is rejected by the adapter (counted), never reaching the
    estimator."""
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    msg = mav.highres_imu_encode(1000, math.nan, 0.0, -9.81, 0.0, 0.0, 0.0,
                                 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 20.0, 0x3F)
    msgs = codec.parse_datagram(bytes(msg.pack(mav)))
    assert msgs is not None
    ad = TelemetryAdapter()
    assert ad.convert(msgs[0]) == []
    assert sum(ad.counters.rejected.values()) == 1
