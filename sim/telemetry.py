"""MAVLink messages built from the plant's true state, as PX4 and a motion-capture system would
send them: NED/FRD frames (through :mod:`tpf_offboard.mavlink.frames`), plant-clock timestamps,
additive white noise."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Final

import numpy as np

from tpf_offboard.core import rotations as rot
from tpf_offboard.core import state as S
from tpf_offboard.mavlink import frames as F
from tpf_offboard.mavlink.transport import mavlink2 as M

from .gcs import SENSOR_HEALTH_ALL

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

#: SYS_STATUS constants: CPU load 20 %, battery 12.15 V at 100 %, current unknown (-1)
_LOAD_PERMILLE: Final = 200
_BATTERY_MV: Final = 12150
_CURRENT_UNKNOWN: Final = -1
_BATTERY_PERCENT: Final = 100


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


#: normal deviates drawn from the generator at a time (a multiple of 3: draws are 3-vectors)
_NOISE_BLOCK: Final = 3 * 256

Vec3 = tuple[float, float, float]
_ZERO3: Final = (0.0, 0.0, 0.0)


class TelemetryBuilder:
    """Encodes messages with the pymavlink encoder ``mav`` (any source; only the message object
    is built here, the link sets the header).

    The attitude streams run at 250 Hz, so the messages are built from python floats (cheaper
    than numpy for 3-vectors) with the same operations in the same order as the vector forms.

    Parameters
    ----------
    mav : pymavlink MAVLink
        The encoder whose ``*_encode`` methods build the messages.
    noise : SensorNoise
        The sensors' noise std (mocap [m], [m/s], attitude [rad], gyro [rad/s], accel [m/s^2]).
    seed : int or sequence of int
        The noise generator's seed (numpy's ``default_rng`` entropy).
    """

    def __init__(self, mav: Any, noise: SensorNoise, seed: int | Sequence[int]) -> None:
        self._mav = mav
        self.noise = noise  # also sets the vehicle's ODOMETRY covariances
        self._rng = np.random.default_rng(seed)
        # deviates drawn in blocks: numpy's Generator draws normals one after another without
        # any carried state, so a block yields the same sequence as one call per 3-vector
        self._normals: list[float] = []
        self._next_normal = 0
        self._nan_cov = [math.nan] + [0.0] * 20

    @property
    def noise(self) -> SensorNoise:
        """Standard deviations of the noise added to every message built from now on."""
        return self._noise

    @noise.setter
    def noise(self, noise: SensorNoise) -> None:
        self._noise = noise
        # the vehicle ODOMETRY's (pose, velocity) covariances, 21-float upper triangles
        self._pose_cov = _upper_triangle_diag([noise.mocap_position_m**2] * 3
                                              + [noise.attitude_rad**2] * 3)
        self._vel_cov = _upper_triangle_diag([noise.mocap_velocity_m_s**2] * 3
                                             + [noise.gyro_rad_s**2] * 3)

    def _n(self, sigma: float) -> Vec3:
        """White noise 3-vector of standard deviation ``sigma`` (zeros, drawing nothing, for
        ``sigma <= 0``)."""
        if sigma <= 0.0:
            return _ZERO3
        k = self._next_normal
        if k >= len(self._normals):
            self._normals = self._rng.standard_normal(_NOISE_BLOCK).tolist()
            k = 0
        z = self._normals
        self._next_normal = k + 3
        return (sigma * z[k], sigma * z[k + 1], sigma * z[k + 2])

    def _noisy_euler_enu(self, x: np.ndarray) -> Vec3:
        """Internal ZYX Euler angles (FLU->ENU) [rad] plus attitude noise."""
        e = x[S.EULER].tolist()
        n = self._n(self.noise.attitude_rad)
        return (e[0] + n[0], e[1] + n[1], e[2] + n[2])

    def _gyro_frd(self, x: np.ndarray) -> Vec3:
        """Body rates FRD [rad/s] plus gyro noise."""
        r = x[S.RATE].tolist()
        n = self._n(self.noise.gyro_rad_s)
        return (r[0] + n[0], -r[1] + n[1], -r[2] + n[2])

    def _noisy_ned(self, v_enu: np.ndarray, sigma: float) -> Vec3:
        """World vector ENU plus noise (drawn in ENU), as NED."""
        v = v_enu.tolist()
        n = self._n(sigma)
        return (v[1] + n[1], v[0] + n[0], -(v[2] + n[2]))

    # --- autopilot ----------------------------------------------------------------------

    def heartbeat(self, st: VehicleStatus) -> Any:
        """HEARTBEAT of the vehicle (a PX4 quadrotor).

        Parameters
        ----------
        st : VehicleStatus
            Base mode, custom mode and system status.

        Returns
        -------
        pymavlink message
            The message.
        """
        return self._mav.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4,
                                          st.base_mode, st.custom_mode, st.system_status)

    def sys_status(self) -> Any:
        """Sensors present and enabled: those of a mocap quadrotor; health: every subsystem
        healthy, present or not (:data:`tpf_sim.gcs.SENSOR_HEALTH_ALL`: a clear bit reads as a
        failure, e.g. MAVProxy's "fence breach"). Battery constant (12.15 V, 100 %).

        Returns
        -------
        pymavlink message
            The message.
        """
        return self._mav.sys_status_encode(_SENSORS, _SENSORS, SENSOR_HEALTH_ALL, _LOAD_PERMILLE,
                                           _BATTERY_MV, _CURRENT_UNKNOWN, _BATTERY_PERCENT,
                                           0, 0, 0, 0, 0, 0)

    def extended_sys_state(self, st: VehicleStatus) -> Any:
        """EXTENDED_SYS_STATE: the landed state.

        Parameters
        ----------
        st : VehicleStatus
            The vehicle's status.

        Returns
        -------
        pymavlink message
            The message.
        """
        return self._mav.extended_sys_state_encode(M.MAV_VTOL_STATE_UNDEFINED, st.landed_state)

    def attitude(self, t_us: int, x: np.ndarray) -> Any:
        """ATTITUDE: Euler angles of FRD->NED [rad], body rates FRD [rad/s].

        Parameters
        ----------
        t_us : int
            Plant time [us].
        x : numpy.ndarray, shape (18,)
            The true state (world ENU, body FLU); noise is added here.

        Returns
        -------
        pymavlink message
            The message.
        """
        e = F.euler_ned_frd_of_enu_flu(*self._noisy_euler_enu(x))
        w = self._gyro_frd(x)
        return self._mav.attitude_encode(t_us // 1000, e[0], e[1], e[2], w[0], w[1], w[2])

    def attitude_quaternion(self, t_us: int, x: np.ndarray) -> Any:
        """ATTITUDE_QUATERNION: w-first quaternion FRD->NED, body rates FRD [rad/s].

        Parameters
        ----------
        t_us : int
            Plant time [us].
        x : numpy.ndarray, shape (18,)
            The true state (world ENU, body FLU); noise is added here.

        Returns
        -------
        pymavlink message
            The message.
        """
        q = F.quat_ned_frd_of_euler_enu_flu(*self._noisy_euler_enu(x))
        w = self._gyro_frd(x)
        return self._mav.attitude_quaternion_encode(t_us // 1000, q[0], q[1], q[2], q[3],
                                                    w[0], w[1], w[2], [0.0, 0.0, 0.0, 0.0])

    def highres_imu(self, t_us: int, x: np.ndarray, accel_enu_m_s2: np.ndarray,
                    gravity_m_s2: float) -> Any:
        """Accelerometer: specific force (a + g e3) in body FRD [m/s^2]; gyro: body rates FRD
        [rad/s].

        Parameters
        ----------
        t_us : int
            Plant time [us].
        x : numpy.ndarray, shape (18,)
            The true state (world ENU, body FLU).
        accel_enu_m_s2 : numpy.ndarray, shape (3,)
            The vehicle's true acceleration [m/s^2], world ENU.
        gravity_m_s2 : float
            Gravity [m/s^2].

        Returns
        -------
        pymavlink message
            The message (noise added).
        """
        R = rot.rotation_zyx_rows(*x[S.EULER].tolist())
        acc = accel_enu_m_s2.tolist()
        f0, f1, f2 = acc[0] + 0.0, acc[1] + 0.0, acc[2] + gravity_m_s2
        # R^T f (world -> body FLU), then FLU -> FRD
        fx = R[0][0] * f0 + R[1][0] * f1 + R[2][0] * f2
        fy = R[0][1] * f0 + R[1][1] * f1 + R[2][1] * f2
        fz = R[0][2] * f0 + R[1][2] * f1 + R[2][2] * f2
        n = self._n(self.noise.accel_m_s2)
        a = (fx + n[0], -fy + n[1], -fz + n[2])
        w = self._gyro_frd(x)
        return self._mav.highres_imu_encode(t_us, a[0], a[1], a[2], w[0], w[1], w[2],
                                            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 20.0, 0x3F)

    def local_position_ned(self, t_us: int, x: np.ndarray) -> Any:
        """LOCAL_POSITION_NED: the vehicle's position [m] and velocity [m/s], NED, with mocap noise.

        Parameters
        ----------
        t_us : int
            Plant time [us].
        x : numpy.ndarray, shape (18,)
            The true state (world ENU).

        Returns
        -------
        pymavlink message
            The message.
        """
        p = self._noisy_ned(x[S.QUAD_POS], self.noise.mocap_position_m)
        v = self._noisy_ned(x[S.QUAD_VEL], self.noise.mocap_velocity_m_s)
        return self._mav.local_position_ned_encode(t_us // 1000, p[0], p[1], p[2],
                                                   v[0], v[1], v[2])

    def home_position(self, t_us: int, home_enu_m: np.ndarray) -> Any:
        """HOME_POSITION: a fixed geodetic home and the local one, NED [m].

        Parameters
        ----------
        t_us : int
            Plant time [us].
        home_enu_m : numpy.ndarray, shape (3,)
            The home position [m], world ENU.

        Returns
        -------
        pymavlink message
            The message.
        """
        h = F.enu_to_ned(home_enu_m)
        return self._mav.home_position_encode(
            int(HOME_LAT_DEG * 1e7), int(HOME_LON_DEG * 1e7), int(HOME_ALT_M * 1000),
            h[0], h[1], h[2], [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, t_us)

    def autopilot_version(self, capabilities: int, flight_sw_version: int) -> Any:
        """AUTOPILOT_VERSION, as PX4 answers MAV_CMD_REQUEST_MESSAGE.

        Parameters
        ----------
        capabilities : int
            MAV_PROTOCOL_CAPABILITY bits.
        flight_sw_version : int
            The version word (PX4's encoding).

        Returns
        -------
        pymavlink message
            The message.
        """
        z8 = [0] * 8
        return self._mav.autopilot_version_encode(capabilities, flight_sw_version, 0, 0, 0,
                                                  z8, z8, z8, 0, 0, 1)

    # --- motion capture -----------------------------------------------------------------

    def mocap_vehicle(self, t_us: int, x: np.ndarray) -> Any:
        """ODOMETRY of the vehicle: pose NED, velocity NED (child frame LOCAL_NED), rates FRD.

        Parameters
        ----------
        t_us : int
            Plant time [us].
        x : numpy.ndarray, shape (18,)
            The true state (world ENU, body FLU); mocap noise is added here.

        Returns
        -------
        pymavlink message
            The message.
        """
        nz = self.noise
        p = self._noisy_ned(x[S.QUAD_POS], nz.mocap_position_m)
        v = self._noisy_ned(x[S.QUAD_VEL], nz.mocap_velocity_m_s)
        q = list(F.quat_ned_frd_of_euler_enu_flu(*self._noisy_euler_enu(x)))
        w = self._gyro_frd(x)
        return self._mav.odometry_encode(
            t_us, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_NED, p[0], p[1], p[2], q,
            v[0], v[1], v[2], w[0], w[1], w[2], self._pose_cov, self._vel_cov,
            0, M.MAV_ESTIMATOR_TYPE_MOCAP, 100)

    def mocap_payload(self, t_us: int, x: np.ndarray) -> Any:
        """ODOMETRY of the payload (its own system): position and velocity NED; a point mass has
        no attitude, so q is identity and the pose covariance is marked unknown (NaN first).

        Parameters
        ----------
        t_us : int
            Plant time [us].
        x : numpy.ndarray, shape (18,)
            The true state (world ENU); mocap noise is added here.

        Returns
        -------
        pymavlink message
            The message.
        """
        nz = self.noise
        p = self._noisy_ned(x[S.LOAD_POS], nz.mocap_position_m)
        v = self._noisy_ned(x[S.LOAD_VEL], nz.mocap_velocity_m_s)
        nan_cov = self._nan_cov
        return self._mav.odometry_encode(
            t_us, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_NED, p[0], p[1], p[2],
            [1.0, 0.0, 0.0, 0.0], v[0], v[1], v[2], 0.0, 0.0, 0.0, nan_cov, nan_cov,
            0, M.MAV_ESTIMATOR_TYPE_MOCAP, 100)

    def payload_heartbeat(self) -> Any:
        """HEARTBEAT of the payload's system (a generic, active component).

        Returns
        -------
        pymavlink message
            The message.
        """
        return self._mav.heartbeat_encode(M.MAV_TYPE_GENERIC, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                          M.MAV_STATE_ACTIVE)
