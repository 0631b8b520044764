"""The path library: each path gives the zero-level map ``s: R^3 -> R^2`` (eq. 10), the
along-path coordinate ``alpha3`` (eqs. 11-12) and a parameterization ``sigma`` of the curve.

All maps are casadi Functions of the payload position ``y = (x, y, z)`` [m] in the world z-up
frame, so that the controller can differentiate them symbolically. ``along`` is in metres of arc
length where the curve allows it (line, circle, helix), otherwise it is documented per path.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from tpf_offboard.core.compiled import fast_call
from tpf_offboard.core.expr import ExpressionError, parse_expression


@dataclass(frozen=True)
class Path:
    """A curve gamma = s^-1(0) with an along-path coordinate and a parameterization.

    * ``s(y[3]) -> [2]``: zero exactly on the curve, rank ds = 2 on it (Assumption 2);
    * ``along(y[3]) -> [1]``: alpha3, the coordinate along the curve (its rate is the speed);
    * ``sigma(lam[1]) -> [3]``: points of the curve for ``lam`` in ``domain``;
    * ``along_period``: for closed curves, the period of ``along`` (it wraps), else None.
    """

    name: str
    s: ca.Function
    along: ca.Function
    sigma: ca.Function
    domain: tuple[float, float]
    along_period: float | None = None

    @property
    def closed(self) -> bool:
        """Whether the path is closed (its along coordinate has a period)."""
        return self.along_period is not None

    def sample(self, n: int = 400) -> np.ndarray:
        """Points of the curve.

        Parameters
        ----------
        n : int
            Number of points, evenly spaced in ``lam`` over the domain.

        Returns
        -------
        numpy.ndarray, shape (n, 3)
            sigma(lam) [m], world ENU.
        """
        lam = np.linspace(self.domain[0], self.domain[1], n)
        return np.asarray(self.sigma.map(n)(lam.reshape(1, -1))).T


def _functions(
    name: str,
    s_expr: ca.SX,
    along_expr: ca.SX,
    y: ca.SX,
    sigma_expr: ca.SX,
    lam: ca.SX,
    domain: tuple[float, float],
    along_period: float | None = None,
) -> Path:
    opts = {"cse": True}
    return Path(
        name=name,
        s=ca.Function(f"{name}_s", [y], [s_expr], ["y"], ["s"], opts),
        along=ca.Function(f"{name}_along", [y], [along_expr], ["y"], ["alpha3"], opts),
        sigma=ca.Function(f"{name}_sigma", [lam], [sigma_expr], ["lam"], ["point"], opts),
        domain=domain,
        along_period=along_period,
    )


def _sym() -> tuple[ca.SX, ca.SX, ca.SX, ca.SX, ca.SX]:
    y = ca.SX.sym("y", 3)
    return y, y[0], y[1], y[2], ca.SX.sym("lam")


def _orthonormal_pair(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    n1 = np.cross(d, helper)
    n1 /= np.linalg.norm(n1)
    return n1, np.cross(d, n1)


def line(
    start_m: tuple[float, float, float] = (0.0, 0.0, 1.0),
    direction: tuple[float, float, float] = (1.0, 0.0, 0.0),
    length_m: float = 10.0,
) -> Path:
    """Straight line through ``start_m`` along ``direction``; along = arc length from start.

    Parameters
    ----------
    start_m : (float, float, float)
        A point of the line [m], world ENU (along = 0 there).
    direction : (float, float, float)
        Its direction (any length, not zero), world ENU.
    length_m : float
        Length of the parameter domain [m].

    Returns
    -------
    Path
    """
    y, _, _, _, lam = _sym()
    p0 = np.asarray(start_m, dtype=float)
    d = np.asarray(direction, dtype=float)
    d /= np.linalg.norm(d)
    n1, n2 = _orthonormal_pair(d)
    r = y - ca.DM(p0)
    s = ca.vertcat(ca.dot(ca.DM(n1), r), ca.dot(ca.DM(n2), r))
    return _functions("line", s, ca.dot(ca.DM(d), r), y, ca.DM(p0) + lam * ca.DM(d), lam,
                      (0.0, length_m))


def sine(
    amplitude_m: float = 1.0,
    wavenumber_rad_m: float = 1.0,
    height_m: float = 10.0,
    x_range_m: tuple[float, float] = (0.0, 40.0),
) -> Path:
    """The paper's Sec. V curve ``lam -> (lam, A sin(k lam), h)`` with the outputs of eq. (23):
    s = (y - A sin(k x), z - h) and along = x (so the speed reference is dx/dt).

    Parameters
    ----------
    amplitude_m : float
        A [m].
    wavenumber_rad_m : float
        k [rad/m].
    height_m : float
        h [m], world z-up.
    x_range_m : (float, float)
        The domain of x [m].

    Returns
    -------
    Path
    """
    y, px, py, pz, lam = _sym()
    A, k, h = amplitude_m, wavenumber_rad_m, height_m
    s = ca.vertcat(py - A * ca.sin(k * px), pz - h)
    sigma = ca.vertcat(lam, A * ca.sin(k * lam), h)
    return _functions("sine", s, px, y, sigma, lam, x_range_m)


def circle(
    radius_m: float = 1.0,
    height_m: float = 0.3,
    center_m: tuple[float, float] = (0.0, 0.0),
) -> Path:
    """Horizontal circle (Sec. VI). s1 = (r^2 - R^2)/(2R) ~ radial error [m], s2 = z - h;
    along = R atan2(...) = arc length, counter-clockwise seen from above, period 2 pi R.

    Parameters
    ----------
    radius_m : float
        R [m].
    height_m : float
        h [m], world z-up.
    center_m : (float, float)
        Centre (x, y) [m], world ENU.

    Returns
    -------
    Path
    """
    y, px, py, pz, lam = _sym()
    R, h = radius_m, height_m
    dx, dy = px - center_m[0], py - center_m[1]
    s = ca.vertcat((dx**2 + dy**2 - R**2) / (2 * R), pz - h)
    along = R * ca.atan2(dy, dx)
    sigma = ca.vertcat(center_m[0] + R * ca.cos(lam / R), center_m[1] + R * ca.sin(lam / R), h)
    return _functions("circle", s, along, y, sigma, lam, (0.0, 2 * math.pi * R), 2 * math.pi * R)


def ellipse(
    semi_axis_x_m: float = 1.5,
    semi_axis_y_m: float = 1.0,
    height_m: float = 1.0,
    center_m: tuple[float, float] = (0.0, 0.0),
) -> Path:
    """Horizontal ellipse. along = r_mean * theta with theta the eccentric angle and
    r_mean = (a + b)/2 (approximately arc length), period 2 pi r_mean.

    Parameters
    ----------
    semi_axis_x_m, semi_axis_y_m : float
        a, b [m] along world x and y.
    height_m : float
        Height [m], world z-up.
    center_m : (float, float)
        Centre (x, y) [m], world ENU.

    Returns
    -------
    Path
    """
    y, px, py, pz, lam = _sym()
    a, b, h = semi_axis_x_m, semi_axis_y_m, height_m
    rm = 0.5 * (a + b)
    X, Y = (px - center_m[0]) / a, (py - center_m[1]) / b
    s = ca.vertcat(rm * (X**2 + Y**2 - 1) / 2, pz - h)
    th = lam / rm
    sigma = ca.vertcat(center_m[0] + a * ca.cos(th), center_m[1] + b * ca.sin(th), h)
    return _functions("ellipse", s, rm * ca.atan2(Y, X), y, sigma, lam, (0.0, 2 * math.pi * rm),
                      2 * math.pi * rm)


def helix(
    radius_m: float = 1.0,
    climb_per_turn_m: float = 0.5,
    start_height_m: float = 1.0,
    turns: float = 3.0,
    center_m: tuple[float, float] = (0.0, 0.0),
) -> Path:
    """Helix (x, y) = center + R (cos th, sin th), z = z0 + c th, c = climb/(2 pi). With th(z)
    from the height, s = (radial offset, scaled tangential offset) of (x, y) in the frame turned
    by th(z); along = arc length k th with k = sqrt(R^2 + c^2).

    Parameters
    ----------
    radius_m : float
        R [m].
    climb_per_turn_m : float
        Height gained per turn [m].
    start_height_m : float
        z0 [m], world z-up.
    turns : float
        Number of turns of the domain.
    center_m : (float, float)
        Axis (x, y) [m], world ENU.

    Returns
    -------
    Path
    """
    y, px, py, pz, lam = _sym()
    R, z0 = radius_m, start_height_m
    c = climb_per_turn_m / (2 * math.pi)
    th = (pz - z0) / c
    dx, dy = px - center_m[0], py - center_m[1]
    k = math.hypot(R, c)
    # the tangential offset is scaled by c/k so that its gradient on the curve is a unit normal
    # (the distance across the helix's line on the unrolled cylinder), not R/c times one
    radial = dx * ca.cos(th) + dy * ca.sin(th)
    tangential = -dx * ca.sin(th) + dy * ca.cos(th)
    s = ca.vertcat(radial - R, (c / k) * tangential)
    # arc length from the point's own angle (th(z) plus its angle in the turned frame): on the
    # curve this is k th, but its gradient is horizontal and of unit size, where k (z - z0)/c
    # would make the along coordinate k/c times more sensitive to height (and to its noise)
    along = k * (th + ca.atan2(tangential, radial))
    tl = lam / k
    sigma = ca.vertcat(center_m[0] + R * ca.cos(tl), center_m[1] + R * ca.sin(tl), z0 + c * tl)
    return _functions("helix", s, along, y, sigma, lam, (0.0, 2 * math.pi * turns * k))


def figure_eight(
    half_width_m: float = 1.5,
    height_m: float = 1.2,
    height_swing_m: float = 0.3,
    center_m: tuple[float, float] = (0.0, 0.0),
) -> Path:
    """Closed figure-eight that does not cross itself: sigma(th) = (a sin th, a sin th cos th,
    h + c cos th) (a lemniscate of Gerono in the top view; the two lobes meet at heights h +- c).
    s1 = (x/a)^2 + ((z - h)/c)^2 - 1, s2 = y - x (z - h)/c; along = a * th, period 2 pi a.

    Parameters
    ----------
    half_width_m : float
        a [m].
    height_m : float
        h [m], world z-up.
    height_swing_m : float
        c [m] (> 0).
    center_m : (float, float)
        Centre (x, y) [m], world ENU.

    Returns
    -------
    Path
    """
    y, px, py, pz, lam = _sym()
    a, h, c = half_width_m, height_m, height_swing_m
    X = px - center_m[0]
    Z = (pz - h) / c
    s = ca.vertcat(a * ((X / a) ** 2 + Z**2 - 1) / 2, (py - center_m[1]) - X * Z)
    along = a * ca.atan2(X / a, Z)
    th = lam / a
    sigma = ca.vertcat(center_m[0] + a * ca.sin(th), center_m[1] + a * ca.sin(th) * ca.cos(th),
                       h + c * ca.cos(th))
    return _functions("figure_eight", s, along, y, sigma, lam, (0.0, 2 * math.pi * a),
                      2 * math.pi * a)


def graph(
    along_axis: str,
    expressions: Mapping[str, object],
    along_range_m: tuple[float, float],
) -> Path:
    """A user curve given as a graph over one axis, e.g. ``y = f(x), z = g(x)``; along = that
    axis' coordinate.

    Parameters
    ----------
    along_axis : {"x", "y", "z"}
        The axis the curve is a graph over.
    expressions : mapping of str to str
        The two other axis names -> expression strings (:mod:`tpf_offboard.core.expr`) of the
        along axis name [m].
    along_range_m : (float, float)
        The domain of the along axis [m].

    Returns
    -------
    Path
    """
    if along_axis not in ("x", "y", "z"):
        raise ExpressionError(f"along axis must be x, y or z, not {along_axis!r}")
    y, *_, lam = _sym()
    idx = {"x": 0, "y": 1, "z": 2}
    others = [a for a in ("x", "y", "z") if a != along_axis]
    missing = [a for a in others if a not in expressions]
    if missing:
        raise ExpressionError(f"graph over {along_axis} needs expressions for {', '.join(others)}")
    ia = idx[along_axis]
    s_parts, sigma = [], [ca.SX(0), ca.SX(0), ca.SX(0)]
    sigma[ia] = lam
    for axis in others:
        f_y = parse_expression(expressions[axis], {along_axis: y[ia]})
        f_l = parse_expression(expressions[axis], {along_axis: lam})
        s_parts.append(y[idx[axis]] - f_y)
        sigma[idx[axis]] = f_l
    return _functions("graph", ca.vertcat(*s_parts), y[ia], y, ca.vertcat(*sigma), lam,
                      along_range_m)


def implicit(
    s_exprs: tuple[object, object],
    along_expr: object,
    sigma_exprs: tuple[object, object, object],
    domain: tuple[float, float],
    along_period: float | None = None,
) -> Path:
    """A user curve in full: s1, s2 and along as expressions of x, y, z; sigma as three
    expressions of ``lam``.

    Parameters
    ----------
    s_exprs : (str, str)
        s1, s2: expressions of x, y, z [m] that vanish on the curve.
    along_expr : str
        The along-path coordinate as an expression of x, y, z.
    sigma_exprs : (str, str, str)
        The curve's parameterization x, y, z [m] as expressions of ``lam``.
    domain : (float, float)
        The domain of ``lam``.
    along_period : float, optional
        Period of the along coordinate of a closed curve.

    Returns
    -------
    Path
    """
    y, px, py, pz, lam = _sym()
    v = {"x": px, "y": py, "z": pz}
    s = ca.vertcat(*(parse_expression(e, v) for e in s_exprs))
    along = parse_expression(along_expr, v)
    sigma = ca.vertcat(*(parse_expression(e, {"lam": lam}) for e in sigma_exprs))
    return _functions("implicit", s, along, y, sigma, lam, domain, along_period)


BUILTIN_PATHS: dict[str, Any] = {
    "line": line,
    "sine": sine,
    "circle": circle,
    "ellipse": ellipse,
    "helix": helix,
    "figure_eight": figure_eight,
}


# ---------------------------------------------------------------------------------------------
# Assumption 2 and Lemma IV.4, checked at sampled points


@dataclass(frozen=True)
class PathCheck:
    """The result of :func:`check_path`: passed, samples, the smallest margins, the worst
    residual [m], why not."""

    ok: bool
    samples: int
    min_rank_sv: float
    min_triple_sigma: float
    min_triple_along: float
    max_residual: float
    message: str


def check_path(path: Path, samples: int = 200, tol: float = 1e-6) -> PathCheck:
    """Check at ``samples`` points sigma(lam) of the domain that: s(sigma) = 0 (the map and the
    parameterization describe the same curve); rank ds = 2 (Assumption 2);
    span{d alpha1, d alpha2, sigma'} = R^3 (Lemma IV.4); and span{d alpha1, d alpha2, d alpha3}
    = R^3 (so that the decoupling matrix can be invertible).

    Parameters
    ----------
    path : Path
        The path to check.
    samples : int
        Number of points.
    tol : float
        Tolerance of the checks (|s| [m], singular values).

    Returns
    -------
    PathCheck
        Whether it passed and the first failing point.
    """
    y = ca.SX.sym("y", 3)
    lam = ca.SX.sym("lam")
    ds = ca.jacobian(path.s(y), y)
    da3 = ca.gradient(path.along(y), y)
    dsig = ca.jacobian(path.sigma(lam), lam)
    probe = ca.Function("probe", [y], [ds, da3])
    tangent = ca.Function("tangent", [lam], [dsig])
    lams = np.linspace(path.domain[0], path.domain[1], samples)
    min_sv = min_ts = min_ta = math.inf
    max_res = 0.0
    for lv in lams:
        pt = np.asarray(path.sigma(lv)).ravel()
        where = f"at lam = {lv:.4g}, point ({pt[0]:.4g}, {pt[1]:.4g}, {pt[2]:.4g}) m"
        res = float(np.max(np.abs(np.asarray(path.s(pt)))))
        jac, g3 = (np.asarray(m) for m in probe(pt))
        t = np.asarray(tangent(lv)).ravel()
        tn = float(np.linalg.norm(t))
        if not (np.all(np.isfinite(jac)) and np.all(np.isfinite(g3)) and math.isfinite(tn)):
            return PathCheck(False, samples, 0, 0, 0, res, f"path {path.name}: not finite {where}")
        sv = np.linalg.svd(jac, compute_uv=False)
        rank_sv = float(sv[-1] / max(sv[0], 1e-300))
        g1, g2 = jac[0], jac[1]
        n12 = np.cross(g1, g2)
        ts = abs(float(np.dot(n12, t))) / max(float(np.linalg.norm(n12)) * tn, 1e-300)
        ta = abs(float(np.dot(n12, g3.ravel()))) / max(
            float(np.linalg.norm(n12) * np.linalg.norm(g3)), 1e-300
        )
        max_res = max(max_res, res)
        min_sv, min_ts, min_ta = min(min_sv, rank_sv), min(min_ts, ts), min(min_ta, ta)
        if res > 1e-6 * max(1.0, float(np.linalg.norm(pt))):
            msg = f"path {path.name}: s(sigma(lam)) = {res:.3g} != 0 {where}: s and sigma disagree"
            return PathCheck(False, samples, min_sv, min_ts, min_ta, max_res, msg)
        if tn < tol:
            msg = f"path {path.name}: sigma' = 0 {where}: the curve is not regular"
            return PathCheck(False, samples, min_sv, min_ts, min_ta, max_res, msg)
        if rank_sv < tol:
            msg = f"path {path.name}: rank ds < 2 {where} (Assumption 2 fails)"
            return PathCheck(False, samples, min_sv, min_ts, min_ta, max_res, msg)
        if ts < tol:
            msg = (f"path {path.name}: d alpha1, d alpha2, sigma' do not span R^3 {where} "
                   "(Lemma IV.4 fails)")
            return PathCheck(False, samples, min_sv, min_ts, min_ta, max_res, msg)
        if ta < tol:
            msg = (f"path {path.name}: d alpha3 lies in span(d alpha1, d alpha2) {where}: the "
                   "along-path coordinate does not advance along the curve")
            return PathCheck(False, samples, min_sv, min_ts, min_ta, max_res, msg)
    msg = (f"path {path.name}: {samples} samples ok (min relative singular value of ds "
           f"{min_sv:.3g}, min |<d alpha1 x d alpha2, sigma'>| {min_ts:.3g})")
    return PathCheck(True, samples, min_sv, min_ts, min_ta, max_res, msg)


class PathDistance:
    """Distance [m] from a point to the curve: nearest of a dense sample of the domain, refined
    by golden-section minimisation between its neighbours.

    The nearest sample is searched in a window of ``window`` samples either side of the one
    nearest to an anchor point (a point of an earlier call), which is exact while no sample
    outside the window can be nearer: while the window's best distance is below ``d_out -
    |p - anchor|``, ``d_out`` the distance from the anchor to the nearest sample outside the
    window (triangle inequality, with a margin for rounding). Otherwise (the first call, a
    jump, the end of the window) the global search runs and the window moves there. Both score
    the samples with the same elementwise operations, so the window finds the global answer.

    Parameters
    ----------
    path : Path
        The curve.
    samples : int
        Samples of the domain for the search.
    window : int
        Samples either side of the anchor searched first.
    """

    def __init__(self, path: Path, samples: int = 4000, window: int = 50) -> None:
        self.path = path
        self._lams = np.linspace(path.domain[0], path.domain[1], samples)
        self._pts = path.sample(samples)
        self._pts_sq = np.sum(self._pts**2, axis=1)
        self._cols = [np.ascontiguousarray(self._pts[:, i]) for i in range(3)]
        self._step = (path.domain[1] - path.domain[0]) / (samples - 1)
        self._fast_refine = fast_call(self._refine_function(), "path distance")
        self._window = window
        # the window: its first sample, its columns, and the anchor and d_out (margin taken)
        self._lo = 0
        self._win: list[np.ndarray] | None = None
        self._anchor = (0.0, 0.0, 0.0)
        self._d_out = -math.inf
        # the rounding margin of a score (|x|^2 - 2 x.p, terms up to max |x|^2 + |p|^2)
        self._tol_scale = 1e-9 * (1.0 + float(np.max(self._pts_sq)))
        #: how many calls took the global search (the others the window)
        self.global_searches = 0

    @staticmethod
    def _scores(cols: list[np.ndarray], sq: np.ndarray, px: float, py: float,
                pz: float) -> np.ndarray:
        """|x|^2 - 2 x.p of the samples (argmin = nearest; elementwise, so the same value of a
        sample whatever the slice)."""
        return sq - 2.0 * ((cols[0] * px + cols[1] * py) + cols[2] * pz)

    def nearest_lam(self, point: np.ndarray) -> float:
        """The parameter of the sample nearest to ``point`` (the first of equally near ones).

        Parameters
        ----------
        point : numpy.ndarray, shape (3,)
            Position [m], world ENU.

        Returns
        -------
        float
            lam of the nearest sample.
        """
        px, py, pz = np.asarray(point, dtype=float).ravel().tolist()
        win = self._win
        if win is not None:
            ax, ay, az = self._anchor
            moved = math.sqrt((px - ax) ** 2 + (py - ay) ** 2 + (pz - az) ** 2)
            sc = self._scores(win, win[3], px, py, pz)
            i = int(sc.argmin())
            p2 = px * px + py * py + pz * pz
            bound = self._d_out - moved
            if bound > 0.0 and bound * bound > float(sc[i]) + p2 + self._tol_scale * (1.0 + p2):
                return float(self._lams[self._lo + i])
        return float(self._lams[self._global(px, py, pz)])

    def _global(self, px: float, py: float, pz: float) -> int:
        """The global search; the window moves to its answer."""
        self.global_searches += 1
        sc = self._scores(self._cols, self._pts_sq, px, py, pz)
        idx = int(sc.argmin())
        n = len(sc)
        lo, hi = max(idx - self._window, 0), min(idx + self._window + 1, n)
        outside = min(float(sc[:lo].min()) if lo > 0 else math.inf,
                      float(sc[hi:].min()) if hi < n else math.inf)
        p2 = px * px + py * py + pz * pz
        d2 = outside + p2 - self._tol_scale * (1.0 + p2)
        self._d_out = math.sqrt(d2) if d2 > 0.0 else -math.inf
        self._lo = lo
        self._win = [c[lo:hi].copy() for c in self._cols] + [self._pts_sq[lo:hi].copy()]
        self._anchor = (px, py, pz)
        return idx

    def global_nearest_lam(self, point: np.ndarray) -> float:
        """:meth:`nearest_lam` by the global search alone (no window; nothing remembered).

        Parameters
        ----------
        point : numpy.ndarray, shape (3,)
            Position [m], world ENU.

        Returns
        -------
        float
            lam of the nearest sample.
        """
        px, py, pz = np.asarray(point, dtype=float).ravel().tolist()
        sc = self._scores(self._cols, self._pts_sq, px, py, pz)
        return float(self._lams[int(sc.argmin())])

    def prepare(self) -> None:
        """Compile (or load) the refinement now rather than at the first call."""
        self._fast_refine.prepare()

    def __call__(self, point: np.ndarray) -> float:
        """The distance from ``point`` to the curve.

        Parameters
        ----------
        point : numpy.ndarray, shape (3,)
            A point [m], world z-up.

        Returns
        -------
        float
            The distance [m].
        """
        p = np.asarray(point, dtype=float)
        return float(self._fast_refine(p, self.nearest_lam(p)))

    def _refine_function(self) -> ca.Function:
        """:meth:`refine_expression` as one casadi Function ``(p[3], lam0) -> distance`` (the same
        golden-section steps, unrolled with ``if_else``), compiled by :func:`fast_call`."""
        p = ca.SX.sym("p", 3)
        lam0 = ca.SX.sym("lam0")
        return ca.Function("path_distance", [p, lam0], [self.refine_expression(p, lam0)],
                           {"cse": True})

    def refine_expression(self, p: ca.SX, lam0: ca.SX) -> ca.SX:
        """The refined distance from ``p`` given the nearest sample's parameter ``lam0``, as an
        expression (to be composed into a larger compiled Function).

        Parameters
        ----------
        p : casadi.SX, shape (3,)
            Position [m], world ENU.
        lam0 : casadi.SX
            Parameter of the nearest sample.

        Returns
        -------
        casadi.SX, scalar
            Distance [m] from ``p`` to the curve (golden-section search about ``lam0``).
        """
        gr = (math.sqrt(5) - 1) / 2

        def dist2(lv: ca.SX) -> ca.SX:
            return ca.sumsqr(self.path.sigma(lv) - p)

        a, b = lam0 - self._step, lam0 + self._step
        c, d = b - gr * (b - a), a + gr * (b - a)
        fc, fd = dist2(c), dist2(d)
        for _ in range(20):
            left = fc < fd
            a, b = ca.if_else(left, a, c), ca.if_else(left, d, b)
            x = ca.if_else(left, b - gr * (b - a), a + gr * (b - a))
            fx = dist2(x)
            c, d = ca.if_else(left, x, d), ca.if_else(left, c, x)
            fc, fd = ca.if_else(left, fx, fd), ca.if_else(left, fc, fx)
        return ca.sqrt(ca.fmin(fc, fd))
