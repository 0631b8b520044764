"""Figures like the paper's, from an MCAP flight log (matplotlib, no display needed).

* ``path3d.png``: the path, the payload and the vehicle in 3D, with the cable drawn now and then
  (paper Fig. 3 and 6), and the top and side views; equal scales on every axis;
* ``eta_mu.png``: eta_1..eta_6 and mu_1, mu_2 over time, with units (Fig. 4); eta_1 unwrapped
  on closed paths;
* ``path_error.png``: the payload's distance from the path over the whole flight on a log scale,
  then its horizontal and vertical parts during path following in centimetres (Fig. 7), with
  the path-following window and the 2 cm band marked;
* ``inputs.png``: thrust and torques with their limits (Fig. 8).

Positions come from ``telemetry/state`` (the estimate) and, where the log has it, also from
``truth/state`` (the SITL plant's truth), drawn beside each other; the path from ``mission``.
The path-following window comes from the phase events. Time is ``t_s`` minus the first
sample's, in seconds. Figures are built with matplotlib's object API (no pyplot, no global
backend change) and saved with Agg.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from tpf_offboard.control.metrics import CONVERGED_TOL_M
from tpf_offboard.mission.schema import MissionError, parse_mission
from tpf_offboard.telemetry import keys
from tpf_offboard.telemetry.flightlog import CLOCK_TOPIC, read_log

FIGURES: Final = ("path3d", "eta_mu", "path_error", "inputs")
_DPI: Final = 120
#: the log scale's floor [m]: distances below it are drawn on it
_LOG_FLOOR_M: Final = 1e-4
#: the zoomed panels show this many times the 2 cm band either side
_ZOOM_BANDS: Final = 2.0
#: spacing [m] of the dense path sample the errors are measured to
_DENSE_SPACING_M: Final = 0.005
_DENSE_MAX: Final = 20_000
#: cable drawn this many times along the flight in the 3D view
_CABLES: Final = 12
_CM_PER_M: Final = 100.0
_FOLLOW: Final = "follow"
_FOLLOW_COLOR: Final = "#2ca02c"
_BAND_COLOR: Final = "#1f77b4"

Log = dict[str, list[dict[str, Any]]]


@dataclass(frozen=True)
class Source:
    """One set of positions: the estimate or the truth, and how to draw it."""

    label: str
    msgs: list[dict[str, Any]]
    ls: str
    alpha: float


def _column(msgs: Sequence[dict[str, Any]], name: str) -> np.ndarray:
    """Field ``name`` of every message as a float array, shape (N,) or (N, k); null -> NaN."""
    return np.array([m[name] for m in msgs], dtype=float)


def _sources(log: Log) -> list[Source]:
    """The estimate (solid) and the truth (dashed), those the log has."""
    out = []
    if log.get(keys.STATE):
        out.append(Source("estimate", log[keys.STATE], "-", 1.0))
    if log.get(keys.TRUTH):
        out.append(Source("truth", log[keys.TRUTH], "--", 0.8))
    return out


#: channels whose t_s is not a sample's time (the log's own clock records)
_NOT_SAMPLES: Final = (keys.MISSION, CLOCK_TOPIC)


def _t0(log: Log) -> float:
    starts = [msgs[0]["t_s"] for topic, msgs in log.items()
              if msgs and topic not in _NOT_SAMPLES and msgs[0].get("t_s") is not None]
    return float(min(starts)) if starts else 0.0


_PHASE_RE: Final = re.compile(r"^(\w+) -> (\w+)")


def follow_window(log: Log) -> tuple[float, float] | None:
    """``(start, end)`` of path following [s, log time from :func:`_t0`], from the phase events
    (``... -> follow``, ``follow -> ...``); the end is the last sample's time if following never
    ended; ``None`` when the log has no such event.

    Parameters
    ----------
    log : Log
        A flight log as :func:`~tpf_offboard.telemetry.flightlog.read_log` returns it.

    Returns
    -------
    tuple of (float, float) or None
        Start and end [s].
    """
    t0 = _t0(log)
    start = end = None
    for ev in log.get(keys.EVENT, []):
        m = _PHASE_RE.match(str(ev.get("text", ""))) if ev.get("kind") == "phase" else None
        if m is None or ev.get("t_s") is None:
            continue
        if m.group(2) == _FOLLOW and start is None:
            start = float(ev["t_s"]) - t0
        elif m.group(1) == _FOLLOW and start is not None and end is None:
            end = float(ev["t_s"]) - t0
    if start is None:
        return None
    if end is None:
        last = [float(msgs[-1]["t_s"]) for topic, msgs in log.items()
                if msgs and topic not in _NOT_SAMPLES and msgs[-1].get("t_s") is not None]
        end = max(last) - t0
    return start, end


def _mission(log: Log) -> Any:
    """The log's mission rebuilt from its YAML (``None`` if it has none or it does not parse)."""
    msgs = log.get(keys.MISSION)
    if not msgs or not msgs[-1].get("raw"):
        return None
    try:
        return parse_mission(msgs[-1]["raw"], source="the log's mission", check_path=False)
    except MissionError:
        return None


def dense_path(log: Log) -> np.ndarray:
    """The path sampled every ~5 mm (from the log's mission YAML), or the mission message's
    samples when the YAML cannot be rebuilt; shape (M, 3), world ENU [m].

    Parameters
    ----------
    log : Log
        A flight log.

    Returns
    -------
    numpy.ndarray, shape (M, 3)
        The path's points.
    """
    coarse = np.array(log[keys.MISSION][-1]["path_points_m"], dtype=float).reshape(-1, 3)
    mission = _mission(log)
    if mission is None or len(coarse) < 2:
        return coarse
    length = float(np.sum(np.linalg.norm(np.diff(coarse, axis=0), axis=1)))
    n = int(min(max(math.ceil(length / _DENSE_SPACING_M), len(coarse)), _DENSE_MAX))
    return np.asarray(mission.path.sample(n), dtype=float)


def path_error(load_pos_m: np.ndarray, path_points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Error of each payload position from the path polyline.

    ``load_pos_m`` (N, 3) and ``path_points_m`` (M, 3), world ENU [m]. Returns ``(e_xy, e_z)``,
    each (N,): the horizontal distance [m] and the signed height difference payload minus path
    [m] to the closest point of the polyline (closest in 3D). The closest segment is searched
    near the closest of ~400 evenly spread vertices, which is exact for points nearer the path
    than the spread of those vertices (what matters here: the centimetre level).

    Parameters
    ----------
    load_pos_m : numpy.ndarray, shape (N, 3)
        Payload positions [m], world ENU.
    path_points_m : numpy.ndarray, shape (M, 3)
        The path's polyline [m], world ENU.

    Returns
    -------
    tuple of (numpy.ndarray, numpy.ndarray)
        ``e_xy`` and ``e_z`` [m], shape (N,) each.
    """
    p = np.asarray(load_pos_m, dtype=float).reshape(-1, 3)
    q = np.asarray(path_points_m, dtype=float).reshape(-1, 3)
    if len(q) == 1:
        d = p - q[0]
        return np.hypot(d[:, 0], d[:, 1]), d[:, 2]
    a, ab = q[:-1], q[1:] - q[:-1]
    ab2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    n_seg = len(a)
    stride = max(1, n_seg // 400)
    half = 2 * stride + 1  # segments searched either side of the nearest coarse vertex
    coarse = q[::stride]
    e_xy = np.empty(len(p))
    e_z = np.empty(len(p))
    block = 512
    offsets = np.arange(-half, half + 1)
    for i in range(0, len(p), block):
        blk = p[i : i + block]
        dc = blk[:, None, :] - coarse[None, :, :]
        near = np.argmin(np.einsum("nmk,nmk->nm", dc, dc), axis=1) * stride
        idx = np.clip(near[:, None] + offsets[None, :], 0, n_seg - 1)  # (n, W) segments
        ap = blk[:, None, :] - a[idx]
        s = np.clip(np.einsum("nwk,nwk->nw", ap, ab[idx]) / ab2[idx], 0.0, 1.0)
        d = ap - s[..., None] * ab[idx]
        j = np.argmin(np.einsum("nwk,nwk->nw", d, d), axis=1)
        dd = d[np.arange(len(blk)), j]
        e_xy[i : i + block] = np.hypot(dd[:, 0], dd[:, 1])
        e_z[i : i + block] = dd[:, 2]
    return e_xy, e_z


def _shade_follow(ax: Axes, window: tuple[float, float] | None) -> None:
    if window is not None:
        ax.axvspan(window[0], window[1], color=_FOLLOW_COLOR, alpha=0.08, lw=0,
                   label="path following")


def _equal(ax: Axes) -> None:
    """Equal scales; the box keeps its shape, the limits grow to fit."""
    ax.set_aspect("equal", adjustable="datalim")
    ax.xaxis.set_major_locator(MaxNLocator(nbins=8))
    ax.yaxis.set_major_locator(MaxNLocator(nbins=5))
    ax.margins(0.03)


def _equal_3d(ax: Any, pts: np.ndarray) -> None:
    """Equal scales in 3D: the box has the data's proportions (metres look like metres: the
    sag and the swing are to scale); a short axis gets fewer ticks so that they stay apart."""
    ok = pts[np.isfinite(pts).all(axis=1)] if len(pts) else pts
    if len(ok) == 0:
        return
    lo, hi = ok.min(axis=0), ok.max(axis=0)
    span = np.maximum(hi - lo, 0.2)  # a flat path still gets a visible box
    pad = 0.03 * float(span.max())
    lo, hi = lo - pad, lo + span + pad
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ext = hi - lo
    ax.set_box_aspect(tuple(float(e) for e in ext), zoom=1.15)
    for axis, e in zip((ax.xaxis, ax.yaxis, ax.zaxis), ext, strict=True):
        axis.set_major_locator(MaxNLocator(nbins=max(2, round(6 * float(e / ext.max())))))


def fig_path3d(log: Log) -> Figure:
    """The 3D view (equal scales) above the top view (x-y) and the side view (x-z).

    Parameters
    ----------
    log : Log
        A flight log.

    Returns
    -------
    matplotlib.figure.Figure
        The figure (payload estimate and truth where logged, and the path).
    """
    fig = Figure(figsize=(10.0, 12.0), dpi=_DPI, layout="constrained")
    gs = fig.add_gridspec(3, 1, height_ratios=(2.2, 1.0, 1.0))
    ax: Any = fig.add_subplot(gs[0], projection="3d")
    ax_top, ax_side = fig.add_subplot(gs[1]), fig.add_subplot(gs[2])
    mission = log.get(keys.MISSION)
    xs: list[np.ndarray] = []
    if mission:
        path = np.array(mission[-1]["path_points_m"], dtype=float).reshape(-1, 3)
        ax.plot(path[:, 0], path[:, 1], path[:, 2], "k", lw=1.0, alpha=0.7, label="path")
        ax_top.plot(path[:, 0], path[:, 1], "k", lw=1.0, alpha=0.7, label="path")
        ax_side.plot(path[:, 0], path[:, 2], "k", lw=1.0, alpha=0.7, label="path")
        xs.append(path)
    sources = _sources(log)
    for src in sources:
        load, quad = _column(src.msgs, "load_pos_m"), _column(src.msgs, "quad_pos_m")
        xs += [load, quad]
        kw: dict[str, Any] = {"ls": src.ls, "alpha": src.alpha}
        ax.plot(load[:, 0], load[:, 1], load[:, 2], "C0", lw=1.4, label=f"payload ({src.label})",
                **kw)
        ax.plot(quad[:, 0], quad[:, 1], quad[:, 2], "C3", lw=0.9, label=f"vehicle ({src.label})",
                **kw)
        ax_top.plot(load[:, 0], load[:, 1], "C0", lw=1.2, label=f"payload ({src.label})", **kw)
        ax_top.plot(quad[:, 0], quad[:, 1], "C3", lw=0.8, label=f"vehicle ({src.label})", **kw)
        ax_side.plot(load[:, 0], load[:, 2], "C0", lw=1.2, label=f"payload ({src.label})", **kw)
        ax_side.plot(quad[:, 0], quad[:, 2], "C3", lw=0.8, label=f"vehicle ({src.label})", **kw)
        if src is sources[0]:
            ax.scatter(*load[0], color="C0", marker="o", s=25)
            ax.scatter(*quad[0], color="C3", marker="o", s=25)
            for k in np.linspace(0, len(src.msgs) - 1, _CABLES).astype(int):
                ax.plot([load[k, 0], quad[k, 0]], [load[k, 1], quad[k, 1]],
                        [load[k, 2], quad[k, 2]], color="0.5", lw=0.6)
    names = " and ".join(s.label for s in sources) or "no positions"
    ax.set_title(f"Payload and vehicle: {names} (cable in grey)")
    ax.set_xlabel("x [m] (east)", labelpad=16)
    ax.set_ylabel("y [m] (north)", labelpad=12)
    ax.set_zlabel("z [m] (up)", labelpad=8)
    pts = np.concatenate(xs) if xs else np.zeros((0, 3))
    _equal_3d(ax, pts)
    ax.legend(loc="upper left", fontsize=8)
    for a, title, ylabel in ((ax_top, "Top view", "y [m] (north)"),
                             (ax_side, "Side view", "z [m] (up)")):
        a.set_title(title)
        a.set_xlabel("x [m] (east)")
        a.set_ylabel(ylabel)
        a.grid(True, alpha=0.3)
        _equal(a)
    ax_top.legend(loc="best", fontsize=8, ncol=3)
    return fig


_ETA_UNITS: Final = ("m", "m/s", "m/s²", "m/s³", "m/s⁴", "m/s⁵")


def unwrapped_eta1(eta1: np.ndarray, period: float | None) -> np.ndarray:
    """eta_1 without the jumps of a closed path's along coordinate (``period`` [m], ``None`` for
    open paths: returned as is).

    Parameters
    ----------
    eta1 : numpy.ndarray, shape (N,)
        The along coordinate's error [m] over time.
    period : float or None
        The along coordinate's period [m].

    Returns
    -------
    numpy.ndarray, shape (N,)
        The unwrapped series.
    """
    if period is None or len(eta1) == 0:
        return eta1
    ok = np.isfinite(eta1)
    out = eta1.copy()
    out[ok] = np.unwrap(eta1[ok], period=period)
    return out


def fig_eta_mu(log: Log) -> Figure:
    """The transverse coordinates eta (6) and mu (2) over time (the paper's Fig. 4 panels).

    Parameters
    ----------
    log : Log
        A flight log.

    Returns
    -------
    matplotlib.figure.Figure
        The figure.
    """
    fig = Figure(figsize=(10.0, 10.0), dpi=_DPI, layout="constrained")
    axes = fig.subplots(4, 2, sharex=True)
    msgs = log.get(keys.TRANSVERSE, [])
    t = _column(msgs, "t_s") - _t0(log) if msgs else np.zeros(0)
    eta = _column(msgs, "eta") if msgs else np.zeros((0, 6))
    mu = _column(msgs, "mu") if msgs else np.zeros((0, 2))
    mission = _mission(log)
    period = mission.path.along_period if mission is not None else None
    eta1 = unwrapped_eta1(eta[:, 0], period)
    panels = [(eta1, f"$\\eta_1$ [{_ETA_UNITS[0]}]" + (" (unwrapped)" if period else ""))]
    panels += [(eta[:, i], f"$\\eta_{i + 1}$ [{_ETA_UNITS[i]}]") for i in range(1, 6)]
    panels += [(mu[:, 0], "$\\mu_1$ (yaw) [rad]"), (mu[:, 1], "$\\mu_2$ (yaw rate) [rad/s]")]
    window = follow_window(log)
    for ax, (y, label) in zip(axes.flat, panels, strict=True):
        _shade_follow(ax, window)
        ax.plot(t, y, lw=1.0)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    if window is not None:
        axes[0, 0].legend(loc="best", fontsize=8)
    fig.suptitle("Transformed states $\\eta$ (along the path; $\\eta_1 = \\alpha_3$, in metres "
                 "for the bundled path types) and $\\mu$ (heading)")
    return fig


def converged_after(t: np.ndarray, dist_m: np.ndarray, window: tuple[float, float],
                    tol_m: float = CONVERGED_TOL_M) -> float | None:
    """Time [s, same axis as ``t``] after which ``dist_m`` stays within ``tol_m`` until the end
    of ``window``; ``None`` if it never does.

    Parameters
    ----------
    t : numpy.ndarray, shape (N,)
        Times [s].
    dist_m : numpy.ndarray, shape (N,)
        Distances from the path [m].
    window : tuple of (float, float)
        Start and end [s] of the stretch considered.
    tol_m : float
        The tolerance [m].

    Returns
    -------
    float or None
        The time [s].
    """
    inside = (t >= window[0]) & (t <= window[1])
    tw, dw = t[inside], dist_m[inside]
    if len(tw) == 0:
        return None
    out = np.nonzero(~(dw <= tol_m))[0]
    if len(out) == 0:
        return float(tw[0])
    k = int(out[-1]) + 1
    return float(tw[k]) if k < len(tw) else None


def fig_path_error(log: Log) -> Figure:
    """Distance from the path (log scale, whole flight), then e_xy and e_z in cm during
    following, zoomed to twice the 2 cm band; estimate and truth where the log has both.

    Parameters
    ----------
    log : Log
        A flight log.

    Returns
    -------
    matplotlib.figure.Figure
        The figure.
    """
    fig = Figure(figsize=(10.0, 9.0), dpi=_DPI, layout="constrained")
    ax_log, ax_xy, ax_z = fig.subplots(3, 1)
    window = follow_window(log)
    tol_cm = CONVERGED_TOL_M * _CM_PER_M
    _shade_follow(ax_log, window)
    mission = log.get(keys.MISSION)
    sources = _sources(log)
    notes = []
    if sources and mission:
        path = dense_path(log)
        t0 = _t0(log)
        for k, src in enumerate(sources):
            t = _column(src.msgs, "t_s") - t0
            e_xy, e_z = path_error(_column(src.msgs, "load_pos_m"), path)
            dist = np.hypot(e_xy, e_z)
            color = f"C{k}"
            ax_log.plot(t, np.maximum(dist, _LOG_FLOOR_M), color=color, ls=src.ls, lw=1.0,
                        label=f"payload ({src.label})")
            sel = np.ones(len(t), dtype=bool) if window is None else (
                (t >= window[0]) & (t <= window[1]))
            ax_xy.plot(t[sel], e_xy[sel] * _CM_PER_M, color=color, ls=src.ls, lw=1.0,
                       label=f"payload ({src.label})")
            ax_z.plot(t[sel], e_z[sel] * _CM_PER_M, color=color, ls=src.ls, lw=1.0,
                      label=f"payload ({src.label})")
            if window is not None:
                conv = converged_after(t, dist, window)
                if conv is not None:
                    for a in (ax_log, ax_xy, ax_z):
                        a.axvline(conv, color=color, ls=":", lw=1.0)
                    notes.append(f"{src.label}: within 2 cm for good from {conv - window[0]:.2f}"
                                 " s of following (dotted)")
                else:
                    notes.append(f"{src.label}: not within 2 cm for good")
    elif log.get(keys.TRANSVERSE):
        tr = log[keys.TRANSVERSE]
        ax_log.plot(_column(tr, "t_s") - _t0(log),
                    np.maximum(_column(tr, "cross_track_m"), _LOG_FLOOR_M), "C0", lw=1.0,
                    label="cross-track (no mission in the log)")
    ax_log.set_yscale("log")
    ax_log.axhline(CONVERGED_TOL_M, color=_BAND_COLOR, ls="--", lw=1.0, label="2 cm")
    ax_log.set_ylim(_LOG_FLOOR_M, None)
    ax_log.set_ylabel("distance from the path [m]")
    ax_log.set_xlabel("t [s]")
    ax_log.set_title("Whole flight (log scale)" + (", path following shaded" if window else ""))
    for a in (ax_xy, ax_z):
        a.axhspan(-tol_cm if a is ax_z else 0.0, tol_cm, color=_BAND_COLOR, alpha=0.1, lw=0,
                  label="2 cm band")
        lim = _ZOOM_BANDS * tol_cm
        a.set_ylim(-lim if a is ax_z else 0.0, lim)
        a.set_xlabel("t [s]")
        if window is not None:
            a.set_xlim(window)
    ax_xy.set_ylabel("horizontal error [cm]")
    ax_z.set_ylabel("vertical error [cm]")
    ax_xy.set_title("During path following (zoomed: off-scale values clipped)" if window
                    else "Whole flight (no path-following window in the log)")
    for a in (ax_log, ax_xy, ax_z):
        a.grid(True, alpha=0.3, which="both" if a is ax_log else "major")
        a.legend(loc="upper right", fontsize=8, ncol=2)
    fig.suptitle("Path following error" + "".join("\n" + n for n in notes))
    return fig


def fig_inputs(log: Log) -> Figure:
    """The commanded thrust [N] and torques [N m] over time, with their limits.

    Parameters
    ----------
    log : Log
        A flight log.

    Returns
    -------
    matplotlib.figure.Figure
        The figure.
    """
    fig = Figure(figsize=(9.0, 8.0), dpi=_DPI, layout="constrained")
    axes = fig.subplots(4, 1, sharex=True)
    msgs = log.get(keys.SETPOINT, [])
    window = follow_window(log)
    for ax in axes:
        _shade_follow(ax, window)
    if msgs:
        t = _column(msgs, "t_s") - _t0(log)
        thrust = _column(msgs, "thrust_n")
        torque = _column(msgs, "torque_nm")
        max_thrust = float(msgs[-1]["max_thrust_n"])
        max_torque = float(msgs[-1]["max_torque_nm"])
        axes[0].plot(t, thrust, "C0", lw=1.0, label="$u_t$")
        axes[0].axhline(max_thrust, color="C3", ls="--", lw=1.0, label="limit")
        axes[0].set_ylim(0.0, 1.1 * max(max_thrust, float(np.nanmax(thrust))))
        for i, name in enumerate(("p", "q", "r")):
            ax = axes[i + 1]
            ax.plot(t, torque[:, i], "C0", lw=1.0, label=f"$\\tau_{name}$")
            ax.axhline(max_torque, color="C3", ls="--", lw=1.0, label="limits")
            ax.axhline(-max_torque, color="C3", ls="--", lw=1.0)
            ax.set_ylim(-1.15 * max_torque, 1.15 * max_torque)
    axes[0].set_ylabel("thrust [N]")
    for i, name in enumerate(("p", "q", "r")):
        axes[i + 1].set_ylabel(f"$\\tau_{name}$ [N m]")
    axes[-1].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    fig.suptitle("Control inputs and their limits")
    return fig


def build_figures(log: Log) -> dict[str, Figure]:
    """The four figures of a log read with :func:`tpf_offboard.telemetry.flightlog.read_log`.

    Parameters
    ----------
    log : Log
        A flight log.

    Returns
    -------
    dict of str to matplotlib.figure.Figure
        ``path3d``, ``eta_mu``, ``path_error``, ``inputs``.
    """
    return {
        "path3d": fig_path3d(log),
        "eta_mu": fig_eta_mu(log),
        "path_error": fig_path_error(log),
        "inputs": fig_inputs(log),
    }


def plot_log(log_path: str | Path, out_dir: str | Path) -> list[Path]:
    """Writes ``path3d.png``, ``eta_mu.png``, ``path_error.png`` and ``inputs.png`` of the log
    at ``log_path`` into ``out_dir`` (created); returns their paths in that order.

    Parameters
    ----------
    log_path : str or pathlib.Path
        The MCAP flight log.
    out_dir : str or pathlib.Path
        The output folder.

    Returns
    -------
    list of pathlib.Path
        The PNG files written.
    """
    log = read_log(log_path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    counts = ", ".join(f"{k}={len(v)}" for k, v in sorted(log.items()))
    paths = []
    for name, fig in build_figures(log).items():
        p = out / f"{name}.png"
        fig.savefig(p, metadata={"Source": str(log_path), "Description": counts})
        paths.append(p)
    return paths
