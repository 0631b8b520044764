"""Gains of the linear controllers of eqs. (20)-(22) by pole placement on chains of integrators."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def chain_gains(poles: Sequence[complex | float]) -> np.ndarray:
    """Feedback ``k`` (shape (n,)) for ``x_n^(n) = v``, ``v = -k . (x1, ..., xn)``, that places the
    closed-loop poles of the n-chain at ``poles`` (complex ones in conjugate pairs).

    Parameters
    ----------
    poles : sequence of complex or float
        The n closed-loop poles [1/s] (real parts < 0 for stability).

    Returns
    -------
    numpy.ndarray, shape (n,)
        The gains ``k``.

    Raises
    ------
    ValueError
        Complex poles without their conjugates.
    """
    coeffs = np.poly(np.asarray(poles, dtype=complex))
    if np.max(np.abs(coeffs.imag)) > 1e-9 * max(1.0, float(np.max(np.abs(coeffs)))):
        raise ValueError("complex poles must come in conjugate pairs")
    c = coeffs.real
    # s^n + c1 s^(n-1) + ... + cn: x1 takes cn, x2 takes c(n-1), ..., xn takes c1
    return np.asarray(c[1:][::-1], dtype=float)
