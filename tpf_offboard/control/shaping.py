"""Smooth reference transitions for the integrator chains.

A chain of six integrators follows a reference r(t) exactly when the feedback is
``v = r^(6) - k . (x - (r, r', ..., r^(5)))``. A step in r (a payload 10 m off the path, a speed
that jumps from 0 to 1 m/s) would otherwise ask for a large, fast transient; a C6 smooth step of
a duration chosen from an acceleration bound keeps the transient gentle while the poles stay fast
(stiff against disturbances).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache

import numpy as np

ORDER = 6  # derivatives that must vanish at both ends (the chains have six states)


@cache
def _smoothstep_coeffs() -> tuple[np.ndarray, ...]:
    """Coefficients of S(tau), degree 13: S(0)=0, S(1)=1, S^(k)(0)=S^(k)(1)=0 for k=1..6;
    and of its first 7 derivatives (numpy.polynomial order, low degree first)."""
    n = 2 * ORDER + 2
    A = np.zeros((n, n))
    b = np.zeros(n)
    for row, (tau, k) in enumerate((t, k) for t in (0.0, 1.0) for k in range(ORDER + 1)):
        for j in range(n):
            if j >= k:
                A[row, j] = math.perm(j, k) * tau ** (j - k)
        b[row] = 1.0 if (tau == 1.0 and k == 0) else 0.0
    c = np.linalg.solve(A, b)
    out = [c]
    for _ in range(ORDER + 1):
        out.append(np.polynomial.polynomial.polyder(out[-1]))
    return tuple(out)


def smoothstep(tau: float) -> np.ndarray:
    """S and its derivatives 0..7 with respect to tau at tau (clamped to [0, 1]), shape (8,).

    Parameters
    ----------
    tau : float
        Normalised time, t / T.

    Returns
    -------
    numpy.ndarray, shape (8,)
        S(tau), S'(tau), ..., S^(7)(tau).
    """
    cs = _smoothstep_coeffs()
    if tau <= 0.0:
        return np.zeros(len(cs))
    if tau >= 1.0:
        out = np.zeros(len(cs))
        out[0] = 1.0
        return out
    return np.array([np.polynomial.polynomial.polyval(tau, c) for c in cs])


def _peak(k: int) -> float:
    taus = np.linspace(0.0, 1.0, 2001)
    return float(np.max(np.abs(np.polynomial.polynomial.polyval(taus, _smoothstep_coeffs()[k]))))


@cache
def _jet_matrix() -> np.ndarray:
    """Rows: the k-th derivative (k = 0..6) at tau = 0 and at tau = 1 of the degree-13
    monomials, for solving the boundary-value polynomial of :class:`Transition`."""
    n = 2 * ORDER + 2
    A = np.zeros((n, n))
    for row, (tau, k) in enumerate((t, k) for t in (0.0, 1.0) for k in range(ORDER + 1)):
        for j in range(k, n):
            A[row, j] = math.perm(j, k) * tau ** (j - k)
    return A


@dataclass(frozen=True)
class Transition:
    """A C6 move from ``start`` (with time derivatives ``start_derivs`` = r', ..., r^(6) at
    ``t0_s``) to rest at ``end`` after ``duration_s``; constant before and after.

    With zero ``start_derivs`` it is ``start + (end - start) S((t - t0)/T)``. Starting from the
    chain's own derivatives means the feedback sees no error at the hand-over: a payload that
    is still swinging is taken over smoothly instead of being snapped to rest.
    """

    start: float
    end: float
    t0_s: float
    duration_s: float
    start_derivs: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        T = self.duration_s
        if T <= 0.0:
            object.__setattr__(self, "_coeffs", None)
            object.__setattr__(self, "_derivs", ())
            return
        b = np.zeros(2 * ORDER + 2)
        b[0] = self.start
        for k, dk in enumerate(self.start_derivs[:ORDER], start=1):
            b[k] = dk * T**k  # d^k/dtau^k = T^k d^k/dt^k
        b[ORDER + 1] = self.end
        coeffs = np.linalg.solve(_jet_matrix(), b)
        object.__setattr__(self, "_coeffs", coeffs)
        # the k-th time derivative's coefficients in tau, once (at() runs every control step)
        derivs: list[tuple[float, ...]] = []
        c = coeffs
        for k in range(ORDER + 1):
            derivs.append(tuple(float(v) / T**k for v in c))
            c = np.polynomial.polynomial.polyder(c)
        object.__setattr__(self, "_derivs", tuple(derivs))

    @property
    def coeffs(self) -> np.ndarray | None:
        """Coefficients of r(tau) in tau = (t - t0)/T, lowest first (None: a constant)."""
        c: np.ndarray | None = self._coeffs  # type: ignore[attr-defined]
        return c

    def at(self, t_s: float) -> np.ndarray:
        """The reference and its derivatives at ``t_s``.

        Parameters
        ----------
        t_s : float
            Controller time [s].

        Returns
        -------
        numpy.ndarray, shape (7,)
            (r, r', ..., r^(6)), in the reference's unit per s^k.
        """
        out = np.zeros(ORDER + 1)
        derivs: tuple[tuple[float, ...], ...] = self._derivs  # type: ignore[attr-defined]
        if not derivs or t_s >= self.t0_s + self.duration_s:
            out[0] = self.end
            return out
        if t_s < self.t0_s:
            out[0] = self.start
            return out
        tau = (t_s - self.t0_s) / self.duration_s
        for k, c in enumerate(derivs):
            acc = 0.0
            for ck in reversed(c):  # Horner
                acc = acc * tau + ck
            out[k] = acc
        return out


def duration_for(distance: float, max_accel: float, min_duration_s: float) -> float:
    """Shortest T >= min_duration_s whose smooth step over ``distance`` keeps |r''| <= max_accel.

    Parameters
    ----------
    distance : float
        The step's size (reference units, about m).
    max_accel : float
        The largest |r''| (units/s^2).
    min_duration_s : float
        The shortest duration [s].

    Returns
    -------
    float
        The duration [s].
    """
    if distance == 0.0:
        return min_duration_s
    return max(min_duration_s, math.sqrt(_peak(2) * abs(distance) / max_accel))


def ramp_duration_for(change: float, max_accel: float, min_duration_s: float) -> float:
    """Shortest T >= min_duration_s whose smooth step of a rate by ``change`` keeps
    |r'| <= max_accel (for a speed ramp, r' is the acceleration).

    Parameters
    ----------
    change : float
        The rate's change (units/s, about m/s).
    max_accel : float
        The largest |r'| of the rate (units/s^2).
    min_duration_s : float
        The shortest duration [s].

    Returns
    -------
    float
        The duration [s].
    """
    if change == 0.0:
        return min_duration_s
    return max(min_duration_s, _peak(1) * abs(change) / max_accel)
