"""PX4-like body-rate PID (mc_rate_control): rate setpoint -> torque.

PX4's rate controller outputs a torque normalized to [-1, 1]; here that is scaled by the
vehicle's torque limit, so the gains keep PX4's meaning (normalized torque per rad/s):
``tau = max_torque * (P e + I int(e) - D d(rate)/dt + FF rate_sp)``, with the derivative on the
measurement (no setpoint kick) and the integral clamped to +-``int_limit`` and frozen while
landed. The loop is the same in FLU and FRD (both error and output flip sign on y and z), so it
runs directly on the internal FLU body rates.

The loop's arithmetic exists once, as the casadi expression :func:`rate_pid_expression`: the
vehicle's fused step composes it, :class:`RatePid` evaluates its compiled Function.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Final

import casadi as ca
import numpy as np

from tpf_offboard.core.compiled import PackedCall

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class RateGains:
    """Per-axis (roll, pitch, yaw) gains, PX4 units (normalized torque per rad/s etc.).

    Defaults are stiffer than PX4's generic airframe (MC_ROLLRATE_P 0.15): the QDrone's small
    inertia (0.01 kg m^2) and 0.8 N m limit give a roll-rate bandwidth of about 28 rad/s."""

    p: Vec3 = (0.5, 0.5, 0.6)
    i: Vec3 = (0.5, 0.5, 0.3)
    d: Vec3 = (0.005, 0.005, 0.0)
    ff: Vec3 = (0.0, 0.0, 0.0)
    int_limit: Vec3 = (0.3, 0.3, 0.3)


#: the gains p, i, d, ff, int_limit (3 each), the step dt [s] and the torque limit [N m]: the
#: parameters of :func:`rate_pid_function`
N_PARAMETERS: Final = 17
#: the loop's memory: integral (3), last rate (3), whether there is a last rate (0/1)
N_STATE: Final = 7


def rate_pid_expression(
    rate_sp: ca.SX, rate: ca.SX, freeze_integral: ca.SX, params: ca.SX, state: ca.SX
) -> tuple[ca.SX, ca.SX]:
    """One update of the rate loop: the one source of its arithmetic.

    Parameters
    ----------
    rate_sp, rate : casadi.SX, shape (3,)
        Rate setpoint and measured body rate [rad/s], body FLU.
    freeze_integral : casadi.SX, scalar
        1 to hold the integral (landed), 0 to integrate.
    params : casadi.SX, shape (N_PARAMETERS,)
        Gains p, i, d, ff, int_limit (3 each, PX4 units: normalized torque per rad/s, ...), the
        step dt [s] and the torque limit [N m] (:meth:`RatePid.parameters`).
    state : casadi.SX, shape (N_STATE,)
        Integral (3, normalized torque), last rate (3) [rad/s], 1 if there is a last rate else
        0 (:meth:`RatePid.state`).

    Returns
    -------
    (casadi.SX, casadi.SX)
        Torque [N m] body FLU (3) and the new integral (3).
    """
    kp, ki, kd, kff, lim = (params[3 * k:3 * k + 3] for k in range(5))
    dt, max_torque = params[15], params[16]
    integral, last, has_last = state[0:3], state[3:6], state[6]
    e = rate_sp - rate
    rate_dot = ca.if_else(has_last, (rate - last) / dt, ca.SX.zeros(3))
    out = kp * e + integral - kd * rate_dot + kff * rate_sp
    updated = ca.fmin(ca.fmax(integral + ki * e * dt, -lim), lim)
    new_integral = ca.if_else(freeze_integral, integral, updated)
    torque = ca.fmin(ca.fmax(out, -1.0), 1.0) * max_torque
    return torque, new_integral


@functools.cache
def rate_pid_function() -> ca.Function:
    """:func:`rate_pid_expression` as one Function (built once per process, cse=True):
    ``(rate_sp[3], rate[3], freeze[1], params[17], state[7]) -> (torque[3], integral[3])``;
    the gains are inputs, so one compiled library serves every tuning.

    Returns
    -------
    casadi.Function
        The rate PID step.
    """
    args = [ca.SX.sym("rate_sp", 3), ca.SX.sym("rate", 3), ca.SX.sym("freeze"),
            ca.SX.sym("params", N_PARAMETERS), ca.SX.sym("state", N_STATE)]
    torque, integral = rate_pid_expression(*args)
    return ca.Function("rate_pid", args, [torque, integral],
                       ["rate_sp", "rate", "freeze", "params", "state"], ["torque", "integral"],
                       {"cse": True})


@functools.cache
def _rate_pid_call() -> PackedCall:
    return PackedCall(rate_pid_function(), "rate loop")


class RatePid:
    """Discrete PID at the physics rate; :meth:`update` gives torque [N m], body FLU.

    The arithmetic is :func:`rate_pid_expression`'s (compiled C where a compiler exists, else
    casadi's virtual machine); this class holds the gains and the loop's memory.

    Parameters
    ----------
    gains : RateGains
        PX4's MC_*RATE_* gains (P, I, D, feed-forward, integral limit) per axis.
    max_torque_nm : float
        The torque limit [N m] per axis.
    dt_s : float
        The physics step [s].
    """

    #: length of :meth:`parameters` and :meth:`state`
    N_PARAMETERS = N_PARAMETERS
    N_STATE = N_STATE

    def __init__(self, gains: RateGains, max_torque_nm: float, dt_s: float) -> None:
        self.max_torque_nm = max_torque_nm
        self.dt_s = dt_s
        self.set_gains(gains)
        self._integral: Vec3 = (0.0, 0.0, 0.0)
        self._last_rate: Vec3 | None = None
        self._call = _rate_pid_call()

    def set_gains(self, gains: RateGains) -> None:
        """New gains from the next update on (the integral is kept).

        Parameters
        ----------
        gains : RateGains
            The new gains.
        """
        self.gains = gains
        self._parameters = [*_floats(gains.p), *_floats(gains.i), *_floats(gains.d),
                            *_floats(gains.ff), *_floats(gains.int_limit), float(self.dt_s),
                            float(self.max_torque_nm)]

    def reset(self) -> None:
        """Forget the integral and the last rate (disarmed, idle)."""
        self._integral = (0.0, 0.0, 0.0)
        self._last_rate = None

    def update(
        self, rate_sp_flu_rad_s: np.ndarray, rate_flu_rad_s: np.ndarray, freeze_integral: bool
    ) -> np.ndarray:
        """One step of the loop.

        Parameters
        ----------
        rate_sp_flu_rad_s, rate_flu_rad_s : numpy.ndarray, shape (3,)
            Rate setpoint and measured body rate [rad/s], body FLU.
        freeze_integral : bool
            Hold the integral (landed).

        Returns
        -------
        numpy.ndarray, shape (3,)
            Torque [N m], body FLU (a new array).
        """
        rate = _floats(rate_flu_rad_s)
        out = self._call([*_floats(rate_sp_flu_rad_s), *rate, float(freeze_integral),
                          *self._parameters, *self.state()])
        t0, t1, t2, i0, i1, i2 = out.tolist()  # torque, integral
        self._integral = (i0, i1, i2)
        self._last_rate = rate
        return np.array((t0, t1, t2))

    def parameters(self) -> list[float]:
        """The gains, dt and torque limit as the ``params`` of :func:`rate_pid_expression`
        (not to be modified).

        Returns
        -------
        list of float
            The parameters, length :data:`N_PARAMETERS`.
        """
        return self._parameters

    def state(self) -> list[float]:
        """The loop's memory as the ``state`` of :func:`rate_pid_expression`."""
        last = self._last_rate
        return [*self._integral, *(last or (0.0, 0.0, 0.0)), 0.0 if last is None else 1.0]

    def set_state(self, integral: Vec3, last_rate: Vec3) -> None:
        """Memory after an update evaluated elsewhere (in the vehicle's fused step).

        Parameters
        ----------
        integral : tuple of 3 float
            The integral term per axis [N m].
        last_rate : tuple of 3 float
            The body rate of the last update [rad/s], FLU (for the derivative).
        """
        self._integral = integral
        self._last_rate = last_rate


def _floats(v: np.ndarray | tuple[float, ...]) -> Vec3:
    """A 3-vector as a tuple of python floats."""
    a, b, c = np.asarray(v, dtype=float).tolist()
    return (a, b, c)
