"""External forces on the two bodies: wind with drag, and scripted pushes.

All vectors are in the world frame z-up (ENU); forces in N, velocities in m/s. The forces are
evaluated at the start of a physics step and held over it (they enter the taut-cable tension
through :class:`tpf_offboard.dynamics.plant.CablePlant.step`).

The drag's arithmetic exists once, as the casadi expression :func:`drag_expression`
(:meth:`Disturbances.forces` evaluates its compiled Function, the SITL vehicle's fused step
composes it); the gusts advance in one place, :meth:`Disturbances._advance_gusts`.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Literal

import casadi as ca
import numpy as np

from tpf_offboard.core import state as S
from tpf_offboard.core.compiled import PackedCall

Body = Literal["load", "quad"]
Vec3 = tuple[float, float, float]
_ZERO: list[float] = [0.0, 0.0, 0.0]


def drag_expression(
    v_load: ca.SX, v_quad: ca.SX, wind: ca.SX, push_load: ca.SX, push_quad: ca.SX,
    drag_coefficients: ca.SX, drag: bool,
) -> tuple[ca.SX, ca.SX]:
    """The external forces on the two bodies over a step: quadratic drag plus the pushes.

    Parameters
    ----------
    v_load, v_quad : casadi.SX, shape (3,)
        Payload and vehicle velocity [m/s], world ENU.
    wind : casadi.SX, shape (3,)
        Wind velocity [m/s], world ENU (steady + gust).
    push_load, push_quad : casadi.SX, shape (3,)
        Sum of the pushes acting on each body [N], world ENU.
    drag_coefficients : casadi.SX, shape (2,)
        0.5 rho C_d A of the payload and of the vehicle [N s^2/m^2].
    drag : bool
        False: no drag (both coefficients zero), the forces are the pushes alone.

    Returns
    -------
    (casadi.SX, casadi.SX)
        Force on the payload and on the vehicle [N], world ENU (3 each):
        ``-c |v - wind| (v - wind) + push``.
    """
    out = []
    for v, c, push in ((v_load, drag_coefficients[0], push_load),
                       (v_quad, drag_coefficients[1], push_quad)):
        if drag:
            r = v - wind
            k = c * ca.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
            out.append(-(k * r) + push)
        else:
            out.append(push)
    return out[0], out[1]


@functools.cache
def drag_function(drag: bool) -> ca.Function:
    """:func:`drag_expression` as one Function (built once per process, cse=True).

    Parameters
    ----------
    drag : bool
        As in :func:`drag_expression`.

    Returns
    -------
    casadi.Function
        ``(v_load[3], v_quad[3], wind[3], push_load[3], push_quad[3], coefficients[2]) ->
        (f_load[3], f_quad[3])``.
    """
    vl, vq, wind, pl, pq = (ca.SX.sym(n, 3)
                            for n in ("v_load", "v_quad", "wind", "push_load", "push_quad"))
    coefficients = ca.SX.sym("drag_coefficients", 2)
    args = [vl, vq, wind, pl, pq, coefficients]
    fl, fq = drag_expression(vl, vq, wind, pl, pq, coefficients, drag)
    return ca.Function(f"drag_d{int(drag)}", args, [ca.densify(fl), ca.densify(fq)],
                       ["v_load", "v_quad", "wind", "push_load", "push_quad",
                        "drag_coefficients"], ["f_load", "f_quad"], {"cse": True})


@functools.cache
def _drag_call() -> PackedCall:
    return PackedCall(drag_function(True), "drag")


@dataclass(frozen=True)
class Push:
    """A constant force ``force_n`` (world, N) on one body from ``start_s`` for ``duration_s``."""

    body: Body
    start_s: float
    duration_s: float
    force_n: Vec3

    @classmethod
    def parse(cls, text: str) -> Push:
        """A push from its command-line form.

        Parameters
        ----------
        text : str
            ``BODY:START_S:DURATION_S:FX,FY,FZ`` (e.g. ``load:10:2:0.5,0,0``), forces [N] world ENU.

        Returns
        -------
        Push

        Raises
        ------
        ValueError
            One line naming what is wrong with ``text``.
        """
        parts = text.split(":")
        if len(parts) != 4 or parts[0] not in ("load", "quad"):
            raise ValueError(f"push {text!r}: expected load|quad:START_S:DURATION_S:FX,FY,FZ")
        try:
            start, dur = float(parts[1]), float(parts[2])
            f = tuple(float(v) for v in parts[3].split(","))
        except ValueError:
            raise ValueError(f"push {text!r}: START_S, DURATION_S and FX,FY,FZ must be numbers"
                             ) from None
        if len(f) != 3 or not all(math.isfinite(v) for v in (start, dur, *f)) or dur < 0:
            raise ValueError(f"push {text!r}: need three finite force components and a "
                             "non-negative duration")
        body: Body = "load" if parts[0] == "load" else "quad"
        return cls(body, start, dur, (f[0], f[1], f[2]))

    def active(self, t_s: float) -> bool:
        """The push acts at ``t_s`` [s] (start included, end excluded).

        Parameters
        ----------
        t_s : float
            Time [s].

        Returns
        -------
        bool
            True while it acts.
        """
        return self.start_s <= t_s < self.start_s + self.duration_s


@dataclass(frozen=True)
class WindConfig:
    """Steady wind plus gusts (a first-order Gauss-Markov process per axis) and quadratic drag
    ``F = -c |v_rel| v_rel`` with ``v_rel = v_body - v_wind``."""

    steady_m_s: Vec3 = (0.0, 0.0, 0.0)
    gust_std_m_s: float = 0.0
    gust_time_constant_s: float = 2.0
    #: 0.5 rho C_d A [N s^2/m^2]: a small quadrotor about 0.02, a 0.13 kg ball about 0.003
    quad_drag_n_s2_m2: float = 0.02
    load_drag_n_s2_m2: float = 0.003


@dataclass
class Disturbances:
    """Forces on (load, quad) at a time and state; gusts advance with :meth:`forces`."""

    wind: WindConfig = field(default_factory=WindConfig)
    pushes: tuple[Push, ...] = ()
    dt_s: float = 0.001
    seed: int = 0

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self._gust = np.zeros(3)
        self._steady = np.asarray(self.wind.steady_m_s, dtype=float)
        tau = self.wind.gust_time_constant_s
        self._a = math.exp(-self.dt_s / tau) if tau > 0 else 0.0
        self._b = self.wind.gust_std_m_s * math.sqrt(1.0 - self._a**2)
        self._f_load = np.zeros(3)
        self._f_quad = np.zeros(3)
        self._drag = self.wind.quad_drag_n_s2_m2 > 0 or self.wind.load_drag_n_s2_m2 > 0
        self._coefficients = [float(self.wind.load_drag_n_s2_m2),
                              float(self.wind.quad_drag_n_s2_m2)]
        self._drag_call = _drag_call()
        #: the wind as floats while there are no gusts (it never changes then)
        self._steady_wind: list[float] | None = (
            self._steady.tolist() if self._b <= 0 else None)

    @property
    def wind_m_s(self) -> np.ndarray:
        """The current wind vector (steady + gust) [m/s]."""
        return self._steady + self._gust

    @property
    def has_drag(self) -> bool:
        """Either body has a drag coefficient."""
        return self._drag

    def drag_coefficients(self) -> list[float]:
        """The ``drag_coefficients`` of :func:`drag_expression` (not to be modified).

        Returns
        -------
        list of float
            Payload's and vehicle's 0.5 rho C_d A [N s^2/m^2].
        """
        return self._coefficients

    def _advance_gusts(self) -> list[float]:
        """Advances the gusts by dt (first-order Gauss-Markov per axis); the wind [m/s] of
        this step, world ENU."""
        if self._steady_wind is not None:
            return self._steady_wind
        self._gust = self._a * self._gust + self._b * self._rng.standard_normal(3)
        return (self._steady + self._gust).tolist()

    def _pushes(self, t_s: float) -> tuple[list[float], list[float]]:
        """The sums of the pushes acting at ``t_s`` on the payload and on the vehicle [N] (not
        to be modified)."""
        if not self.pushes:
            return _ZERO, _ZERO
        sums: dict[Body, list[float] | None] = {"load": None, "quad": None}
        for p in self.pushes:
            if p.active(t_s):
                acc = sums[p.body]
                f = p.force_n
                sums[p.body] = (list(f) if acc is None
                                else [acc[0] + f[0], acc[1] + f[1], acc[2] + f[2]])
        return sums["load"] or _ZERO, sums["quad"] or _ZERO

    def wind_and_pushes(self, t_s: float) -> tuple[list[float], list[float], list[float]]:
        """The inputs of :func:`drag_expression` for this step; advances the gusts by dt as
        :meth:`forces` does.

        Parameters
        ----------
        t_s : float
            Time [s] (which pushes act).

        Returns
        -------
        (list of float, list of float, list of float)
            Wind [m/s], sum of the pushes on the payload [N], on the vehicle [N] (world ENU, 3 each;
            not to be modified).
        """
        wind = self._advance_gusts()
        pl, pq = self._pushes(t_s)
        return wind, pl, pq

    def forces(self, t_s: float, x18: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The forces of this step (:func:`drag_expression`); advances the gusts by dt.

        Parameters
        ----------
        t_s : float
            Time [s] (which pushes act).
        x18 : numpy.ndarray, shape (18,)
            Plant state (:mod:`tpf_offboard.core.state`), world ENU.

        Returns
        -------
        (numpy.ndarray, numpy.ndarray)
            Force on the payload and on the vehicle [N], world ENU, shape (3,) each: this
            object's arrays, overwritten by the next call.
        """
        fl = self._f_load
        fq = self._f_quad
        if self._b <= 0 and not self._drag and not self.pushes:
            # no gusts, no drag, no pushes: nothing ever acts
            fl[:] = 0.0
            fq[:] = 0.0
            return fl, fq
        wind, pl, pq = self.wind_and_pushes(t_s)
        if not self._drag:
            fl[:] = pl
            fq[:] = pq
            return fl, fq
        out = self._drag_call([*x18[S.LOAD_VEL].tolist(), *x18[S.QUAD_VEL].tolist(), *wind,
                               *pl, *pq, *self._coefficients])
        fl[:] = out[0:3]
        fq[:] = out[3:6]
        return fl, fq
