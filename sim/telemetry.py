"""MAVLink messages built from the plant's true state, as PX4 and a motion-capture system would
send them: NED/FRD frames (through :mod:`tpf_offboard.mavlink.frames`), plant-clock timestamps,
additive white noise."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Final

import numpy as np

from tpf_offboard import state as S
from tpf_offboard.mavlink import frames as F
from tpf_offboard.mavlink.transport import mavlink2 as M

#: component id of the motion-capture sender (MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY)
MOCAP_COMPONENT: Final = 197
#: PX4 SITL's default home (Zurich), for HOME_POSITION
HOME_LAT_DEG: Final = 47.397742
HOME_LON_DEG: Final = 8.545594
HOME_ALT_M: Final = 488.0

_SENSORS: Final = (
    M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | M.MAV_SYS_STATUS_SENSOR_VISION_POSITION
)


@dataclass(frozen=True)
class SensorNoise:
    """Standard deviations of the additive white noise per quantity."""

    mocap_position_m: float = 0.001
    mocap_velocity_m_s: float = 0.005
    attitude_rad: float = math.radians(0.2)
    gyro_rad_s: float = 0.01
    accel_m_s2: float = 0.05


NO_NOISE: Final = SensorNoise(0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class VehicleStatus:
    """What the autopilot reports about itself."""

    base_mode: int
    custom_mode: int
    system_status: int
    landed_state: int


def _upper_triangle_diag(variances: list[float]) -> list[float]:
    """21-float row-major upper triangle of a diagonal 6x6 covariance."""
    out = [0.0] * 21
    idx = 0
    for r in range(6):
        for c in range(r, 6):
            if r == c:
                out[idx] = variances[r]
            idx += 1
    return out


class TelemetryBuilder:
    """Encodes messages with the pymavlink encoder ``mav`` (any source; only the message object
    is built here, the link sets the header)."""

    def __init__(self, mav: Any, noise: SensorNoise, seed: int) -> None:
        self._mav = mav
        self.noise = noise
        self._rng = np.random.default_rng(seed)

    def _n(self, sigma: float, n: int = 3) -> np.ndarray:
        if sigma <= 0.0:
            return np.zeros(n)
        return sigma * self._rng.standard_normal(n)

    def _noisy_euler_enu(self, x: np.ndarray) -> np.ndarray:
        return x[S.EULER] + self._n(self.noise.attitude_rad)

    # --- autopilot ----------------------------------------------------------------------

    def heartbeat(self, st: VehicleStatus) -> Any:
        return self._mav.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4,
                                          st.base_mode, st.custom_mode, st.system_status)

    def sys_status(self) -> Any:
        return self._mav.sys_status_encode(_SENSORS, _SENSORS, _SENSORS, 200, 12150, -1, 100,
                                           0, 0, 0, 0, 0, 0)

    def extended_sys_state(self, st: VehicleStatus) -> Any:
        return self._mav.extended_sys_state_encode(M.MAV_VTOL_STATE_UNDEFINED, st.landed_state)

    def attitude(self, t_us: int, x: np.ndarray) -> Any:
        e = F.euler_enu_flu_to_ned_frd(self._noisy_euler_enu(x))
        w = F.flu_to_frd(x[S.RATE]) + self._n(self.noise.gyro_rad_s)
        return self._mav.attitude_encode(t_us // 1000, e[0], e[1], e[2], w[0], w[1], w[2])

    def attitude_quaternion(self, t_us: int, x: np.ndarray) -> Any:
        q = F.quat_ned_frd_from_euler_enu_flu(self._noisy_euler_enu(x))
        w = F.flu_to_frd(x[S.RATE]) + self._n(self.noise.gyro_rad_s)
        return self._mav.attitude_quaternion_encode(t_us // 1000, q[0], q[1], q[2], q[3],
                                                    w[0], w[1], w[2], [0.0, 0.0, 0.0, 0.0])

    def highres_imu(self, t_us: int, x: np.ndarray, accel_enu_m_s2: np.ndarray,
                    gravity_m_s2: float) -> Any:
        """Accelerometer: specific force (a + g e3) in body FRD; gyro: body rates FRD."""
        R = F.euler_zyx_to_rotation(x[S.ROLL], x[S.PITCH], x[S.YAW])
        f_flu = R.T @ (accel_enu_m_s2 + np.array([0.0, 0.0, gravity_m_s2]))
        a = F.flu_to_frd(f_flu) + self._n(self.noise.accel_m_s2)
        w = F.flu_to_frd(x[S.RATE]) + self._n(self.noise.gyro_rad_s)
        return self._mav.highres_imu_encode(t_us, a[0], a[1], a[2], w[0], w[1], w[2],
                                            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 20.0, 0x3F)

    def local_position_ned(self, t_us: int, x: np.ndarray) -> Any:
        p = F.enu_to_ned(x[S.QUAD_POS] + self._n(self.noise.mocap_position_m))
        v = F.enu_to_ned(x[S.QUAD_VEL] + self._n(self.noise.mocap_velocity_m_s))
        return self._mav.local_position_ned_encode(t_us // 1000, p[0], p[1], p[2],
                                                   v[0], v[1], v[2])

    def home_position(self, t_us: int, home_enu_m: np.ndarray) -> Any:
        h = F.enu_to_ned(home_enu_m)
        return self._mav.home_position_encode(
            int(HOME_LAT_DEG * 1e7), int(HOME_LON_DEG * 1e7), int(HOME_ALT_M * 1000),
            h[0], h[1], h[2], [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, t_us)

    def autopilot_version(self, capabilities: int, flight_sw_version: int) -> Any:
        z8 = [0] * 8
        return self._mav.autopilot_version_encode(capabilities, flight_sw_version, 0, 0, 0,
                                                  z8, z8, z8, 0, 0, 1)

    # --- motion capture -----------------------------------------------------------------

    def mocap_vehicle(self, t_us: int, x: np.ndarray) -> Any:
        """ODOMETRY of the vehicle: pose NED, velocity NED (child frame LOCAL_NED), rates FRD."""
        nz = self.noise
        p = F.enu_to_ned(x[S.QUAD_POS] + self._n(nz.mocap_position_m))
        v = F.enu_to_ned(x[S.QUAD_VEL] + self._n(nz.mocap_velocity_m_s))
        q = F.quat_ned_frd_from_euler_enu_flu(self._noisy_euler_enu(x))
        w = F.flu_to_frd(x[S.RATE]) + self._n(nz.gyro_rad_s)
        pos_var = nz.mocap_position_m**2
        att_var = nz.attitude_rad**2
        vel_var = nz.mocap_velocity_m_s**2
        gyro_var = nz.gyro_rad_s**2
        return self._mav.odometry_encode(
            t_us, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_NED, p[0], p[1], p[2], q,
            v[0], v[1], v[2], w[0], w[1], w[2],
            _upper_triangle_diag([pos_var] * 3 + [att_var] * 3),
            _upper_triangle_diag([vel_var] * 3 + [gyro_var] * 3),
            0, M.MAV_ESTIMATOR_TYPE_MOCAP, 100)

    def mocap_payload(self, t_us: int, x: np.ndarray) -> Any:
        """ODOMETRY of the payload (its own system): position and velocity NED; a point mass has
        no attitude, so q is identity and the pose covariance is marked unknown (NaN first)."""
        nz = self.noise
        p = F.enu_to_ned(x[S.LOAD_POS] + self._n(nz.mocap_position_m))
        v = F.enu_to_ned(x[S.LOAD_VEL] + self._n(nz.mocap_velocity_m_s))
        nan_cov = [math.nan] + [0.0] * 20
        return self._mav.odometry_encode(
            t_us, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_NED, p[0], p[1], p[2],
            [1.0, 0.0, 0.0, 0.0], v[0], v[1], v[2], 0.0, 0.0, 0.0, nan_cov, nan_cov,
            0, M.MAV_ESTIMATOR_TYPE_MOCAP, 100)

    def payload_heartbeat(self) -> Any:
        return self._mav.heartbeat_encode(M.MAV_TYPE_GENERIC, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                          M.MAV_STATE_ACTIVE)
