"""Figures like the paper's, from an MCAP flight log (matplotlib, no display needed).

* ``path3d.png``: the path, the payload and the vehicle in 3D, with the cable drawn now and then
  (paper Fig. 3 and 6);
* ``eta_mu.png``: eta_1..eta_6 and mu_1, mu_2 over time (Fig. 4);
* ``path_error.png``: the payload's distance from the path in the xy plane and in z (Fig. 7);
* ``inputs.png``: thrust and torques with their limits (Fig. 8).

Positions come from ``telemetry/state`` (the estimate) or, in a log without it, ``truth/state``;
the path from ``mission``. Time is ``t_s`` minus the first sample's, in seconds. Figures are
built with matplotlib's object API (no pyplot, no global backend change) and saved with Agg.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any, Final

import numpy as np
from matplotlib.figure import Figure

from tpf_offboard.telemetry import keys
from tpf_offboard.telemetry.flightlog import read_log

FIGURES: Final = ("path3d", "eta_mu", "path_error", "inputs")
_DPI: Final = 120

Log = dict[str, list[dict[str, Any]]]


def _column(msgs: Sequence[dict[str, Any]], name: str) -> np.ndarray:
    """Field ``name`` of every message as a float array, shape (N,) or (N, k); null -> NaN."""
    return np.array([m[name] for m in msgs], dtype=float)


def _positions(log: Log) -> tuple[list[dict[str, Any]], str]:
    for topic in (keys.STATE, keys.TRUTH):
        if log.get(topic):
            return log[topic], topic
    return [], keys.STATE


def _t0(log: Log) -> float:
    starts = [msgs[0]["t_s"] for topic, msgs in log.items()
              if msgs and topic != keys.MISSION and msgs[0].get("t_s") is not None]
    return float(min(starts)) if starts else 0.0


def path_error(load_pos_m: np.ndarray, path_points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Error of each payload position from the path polyline.

    ``load_pos_m`` (N, 3) and ``path_points_m`` (M, 3), world ENU [m]. Returns ``(e_xy, e_z)``,
    each (N,): the horizontal distance [m] and the signed height difference payload minus path
    [m] to the closest point of the polyline (closest in 3D).
    """
    p = np.asarray(load_pos_m, dtype=float).reshape(-1, 3)
    q = np.asarray(path_points_m, dtype=float).reshape(-1, 3)
    if len(q) == 1:
        d = p - q[0]
        return np.hypot(d[:, 0], d[:, 1]), d[:, 2]
    a, b = q[:-1], q[1:]
    ab = b - a
    ab2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    e_xy = np.empty(len(p))
    e_z = np.empty(len(p))
    # in blocks: N x M x 3 floats would be large for long flights
    for i in range(0, len(p), 1024):
        blk = p[i : i + 1024]
        ap = blk[:, None, :] - a[None, :, :]
        s = np.clip(np.einsum("nmk,mk->nm", ap, ab) / ab2, 0.0, 1.0)
        closest = a[None] + s[..., None] * ab[None]
        d = blk[:, None, :] - closest
        j = np.argmin(np.einsum("nmk,nmk->nm", d, d), axis=1)
        dd = d[np.arange(len(blk)), j]
        e_xy[i : i + 1024] = np.hypot(dd[:, 0], dd[:, 1])
        e_z[i : i + 1024] = dd[:, 2]
    return e_xy, e_z


def fig_path3d(log: Log) -> Figure:
    fig = Figure(figsize=(7.0, 6.0), dpi=_DPI)
    ax: Any = fig.add_subplot(projection="3d")
    mission = log.get(keys.MISSION)
    if mission:
        path = np.array(mission[-1]["path_points_m"], dtype=float)
        ax.plot(path[:, 0], path[:, 1], path[:, 2], "k--", lw=1.2, label="path")
    msgs, topic = _positions(log)
    if msgs:
        load = _column(msgs, "load_pos_m")
        quad = _column(msgs, "quad_pos_m")
        ax.plot(load[:, 0], load[:, 1], load[:, 2], "C0", lw=1.5, label="payload")
        ax.plot(quad[:, 0], quad[:, 1], quad[:, 2], "C3", lw=1.0, label="vehicle")
        ax.scatter(*load[0], color="C0", marker="o", s=25)
        ax.scatter(*quad[0], color="C3", marker="o", s=25)
        for k in np.linspace(0, len(msgs) - 1, 12).astype(int):
            ax.plot([load[k, 0], quad[k, 0]], [load[k, 1], quad[k, 1]],
                    [load[k, 2], quad[k, 2]], color="0.5", lw=0.6)
        src = "estimate" if topic == keys.STATE else "truth"
        ax.set_title(f"Payload and vehicle ({src})")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_aspect("equal")  # metres look like metres: the sag and the swing are to scale
    ax.legend(loc="upper left")
    return fig


def fig_eta_mu(log: Log) -> Figure:
    fig = Figure(figsize=(9.0, 9.0), dpi=_DPI, layout="constrained")
    axes = fig.subplots(4, 2, sharex=True)
    msgs = log.get(keys.TRANSVERSE, [])
    t = _column(msgs, "t_s") - _t0(log) if msgs else np.zeros(0)
    eta = _column(msgs, "eta") if msgs else np.zeros((0, 6))
    mu = _column(msgs, "mu") if msgs else np.zeros((0, 2))
    panels = [(eta[:, i], f"$\\eta_{i + 1}$") for i in range(6)]
    panels += [(mu[:, 0], "$\\mu_1$ [rad]"), (mu[:, 1], "$\\mu_2$ [rad/s]")]
    for ax, (y, label) in zip(axes.flat, panels, strict=True):
        ax.plot(t, y, lw=1.0)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle("Transformed states $\\eta$ and $\\mu$")
    return fig


def fig_path_error(log: Log) -> Figure:
    fig = Figure(figsize=(8.0, 5.5), dpi=_DPI, layout="constrained")
    ax_xy, ax_z = fig.subplots(2, 1, sharex=True)
    msgs, _ = _positions(log)
    mission = log.get(keys.MISSION)
    if msgs and mission:
        t = _column(msgs, "t_s") - _t0(log)
        e_xy, e_z = path_error(_column(msgs, "load_pos_m"),
                               np.array(mission[-1]["path_points_m"], dtype=float))
        ax_xy.plot(t, e_xy, "C0", lw=1.0, label="payload")
        ax_z.plot(t, e_z, "C0", lw=1.0, label="payload")
    elif log.get(keys.TRANSVERSE):
        tr = log[keys.TRANSVERSE]
        ax_xy.plot(_column(tr, "t_s") - _t0(log), _column(tr, "cross_track_m"), "C0", lw=1.0,
                   label="cross-track (no mission in log)")
    ax_xy.set_ylabel("error in xy plane [m]")
    ax_z.set_ylabel("error in z [m]")
    ax_z.set_xlabel("t [s]")
    for ax in (ax_xy, ax_z):
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right")
    fig.suptitle("Path following error")
    return fig


def fig_inputs(log: Log) -> Figure:
    fig = Figure(figsize=(8.0, 8.0), dpi=_DPI, layout="constrained")
    axes = fig.subplots(4, 1, sharex=True)
    msgs = log.get(keys.SETPOINT, [])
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
        ax.legend(loc="upper right")
    fig.suptitle("Control inputs and their limits")
    return fig


def build_figures(log: Log) -> dict[str, Figure]:
    """The four figures of a log read with :func:`tpf_offboard.telemetry.flightlog.read_log`."""
    return {
        "path3d": fig_path3d(log),
        "eta_mu": fig_eta_mu(log),
        "path_error": fig_path_error(log),
        "inputs": fig_inputs(log),
    }


def plot_log(log_path: str | Path, out_dir: str | Path) -> list[Path]:
    """Writes ``path3d.png``, ``eta_mu.png``, ``path_error.png`` and ``inputs.png`` of the log
    at ``log_path`` into ``out_dir`` (created); returns their paths in that order."""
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
