"""Paper-style figures from a flight log: files, sizes, that their data is the log's, and what a
reader needs (read from the figure objects): units on every axis, the path error on a log
scale with the path-following window and the 2 cm band, zoomed panels in centimetres, truth
beside the estimate, equal scales in the path views, eta_1 unwrapped on a closed path."""

from __future__ import annotations

import dataclasses
import math
import re
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from matplotlib.patches import Rectangle
from PIL import Image

from tpf_offboard.analysis.plots import (
    build_figures,
    converged_after,
    follow_window,
    path_error,
    plot_log,
    unwrapped_eta1,
)
from tpf_offboard.companion.outputs import mission_message
from tpf_offboard.mission.schema import load_mission
from tpf_offboard.telemetry import keys, synthetic
from tpf_offboard.telemetry.flightlog import Compression, FlightLogWriter, read_log
from tpf_offboard.telemetry.schemas import EventMsg, TransverseMsg

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parent.parent
ARTIFACTS = ROOT / "out" / "test-artifacts" / "plots"
MISSION = ROOT / "tests" / "data" / "short_circle.yaml"  # the synthetic flight's 1 m circle
FOLLOW = (2.0, 10.0)  # the synthetic log's path-following window [s]


def _write_log(path: Path, duration_s: float = 12.0, rate_hz: float = 50.0,
               wrap_eta1: bool = False, compression: Compression = "zstd") -> None:
    m = load_mission(MISSION)
    period = m.path.along_period
    assert period is not None
    with FlightLogWriter(path, vehicle="v1", compression=compression) as log:
        log.write(keys.MISSION, mission_message(m, MISSION.read_text(encoding="utf-8")))
        log.write(keys.EVENT, EventMsg(FOLLOW[0], "phase", "damp -> follow: swing damped"))
        for k in range(int(duration_s * rate_hz)):
            t = k / rate_hz
            if abs(t - FOLLOW[1]) < 0.5 / rate_hz:
                log.write(keys.EVENT, EventMsg(t, "phase", "follow -> lower: time limit"))
            for topic, msg in synthetic.sample(t).items():
                if wrap_eta1 and isinstance(msg, TransverseMsg):
                    # the circle's along coordinate, as the companion sends it: in [-P/2, P/2)
                    e1 = (msg.eta[0] + period / 2) % period - period / 2
                    msg = dataclasses.replace(msg, eta=(e1, *msg.eta[1:]))
                log.write(topic, msg)


@pytest.mark.parametrize("compression", ["zstd", "none"])  # "none": the first logs' layout
def test_plot_log_writes_four_figures_from_the_log(tmp_path: Path,
                                                   compression: Compression) -> None:
    log_path = tmp_path / "flight.mcap"
    _write_log(log_path, compression=compression)
    paths = plot_log(log_path, tmp_path / "fig")
    assert [p.name for p in paths] == ["path3d.png", "eta_mu.png", "path_error.png",
                                       "inputs.png"]
    for p in paths:
        assert p.stat().st_size > 20_000, p
        with Image.open(p) as im:
            assert im.format == "PNG" and im.width >= 800 and im.height >= 600
            # written from this log: the sample counts are in the PNG's text chunk
            assert "telemetry/state=600" in im.info["Description"]
            assert im.info["Source"] == str(log_path)
            # not a blank canvas
            assert len(np.unique(np.asarray(im.convert("L")))) > 20
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    for p in paths:
        shutil.copy(p, ARTIFACTS / p.name)


def test_figure_data_is_the_log(tmp_path: Path) -> None:
    log_path = tmp_path / "flight.mcap"
    _write_log(log_path, duration_s=6.0)
    log = read_log(log_path)
    figs = build_figures(log)
    t = np.array([m["t_s"] for m in log[keys.STATE]])

    # Fig. 8: thrust line is the logged thrust, limit lines at the logged limits
    ax = figs["inputs"].axes
    thrust = np.array([m["thrust_n"] for m in log[keys.SETPOINT]])
    np.testing.assert_array_equal(ax[0].lines[0].get_ydata(), thrust)
    assert np.asarray(ax[0].lines[1].get_ydata())[0] == 16.0
    tau_r = np.array([m["torque_nm"][2] for m in log[keys.SETPOINT]])
    np.testing.assert_array_equal(ax[3].lines[0].get_ydata(), tau_r)
    assert sorted(float(np.asarray(ln.get_ydata())[0]) for ln in ax[1].lines[1:]) == [-0.8, 0.8]

    # Fig. 4: eta_2 and mu_1 panels
    ax = figs["eta_mu"].axes
    eta2 = np.array([m["eta"][1] for m in log[keys.TRANSVERSE]])
    np.testing.assert_array_equal(ax[1].lines[0].get_ydata(), eta2)
    np.testing.assert_array_equal(ax[0].lines[0].get_xdata(), t - t[0])

    # Fig. 7: the synthetic payload is 0.5 e^{-t/2} m outside the 1 m circle, 0.2 e^{-t/2} m up;
    # the log panel has the distance, the zoomed ones e_xy and e_z in cm in the window
    ax = figs["path_error"].axes
    dist = np.asarray(ax[0].lines[0].get_ydata())
    # (measured to the mission's path sampled every 5 mm: chords within 3.2e-6 m of the circle)
    np.testing.assert_allclose(dist, np.maximum(np.hypot(0.5, 0.2) * np.exp(-t / 2), 1e-4),
                               rtol=0, atol=5e-6)
    sel = (t >= FOLLOW[0]) & (t <= FOLLOW[1])
    np.testing.assert_array_equal(ax[1].lines[0].get_xdata(), t[sel])
    np.testing.assert_allclose(ax[1].lines[0].get_ydata(), 50.0 * np.exp(-t[sel] / 2),
                               rtol=0, atol=5e-4)
    np.testing.assert_allclose(ax[2].lines[0].get_ydata(), 20.0 * np.exp(-t[sel] / 2),
                               atol=1e-6)

    # Fig. 3/6: payload line is the logged payload position
    line = figs["path3d"].axes[0].lines[1]
    xs, ys, zs = line.get_data_3d()  # type: ignore[attr-defined]
    load = np.array([m["load_pos_m"] for m in log[keys.STATE]])
    np.testing.assert_array_equal(np.c_[xs, ys, zs], load)


_UNIT = re.compile(r"\[[^\]]+\]")


def _spans(ax: Any) -> list[tuple[float, float, float, float]]:
    """(x0, x1, y0, y1) of the axis-spanning rectangles (axvspan / axhspan) in data units."""
    out = []
    for p in ax.patches:
        if isinstance(p, Rectangle):
            (x0, y0), (x1, y1) = p.get_bbox().get_points()
            out.append((float(x0), float(x1), float(y0), float(y1)))
    return out


def test_axes_say_what_they_show(tmp_path: Path) -> None:
    log_path = tmp_path / "flight.mcap"
    _write_log(log_path)
    figs = build_figures(read_log(log_path))

    # units on every axis of every figure (3D: x, y, z); a shared x axis is labelled once
    for name, fig in figs.items():
        for ax in fig.axes:
            labels = [ax.get_ylabel()]
            if hasattr(ax, "get_zlabel"):
                labels.append(ax.get_zlabel())
            x_labels = [a.get_xlabel() for a in ax.get_shared_x_axes().get_siblings(ax)]
            labels.append(next((x for x in x_labels if x), ""))
            for label in labels:
                assert _UNIT.search(label), (name, ax.get_title(), labels)

    # path error: whole flight on a log scale, 2 cm marked, the following window shaded
    ax_log, ax_xy, ax_z = figs["path_error"].axes
    assert ax_log.get_yscale() == "log" and ax_log.get_ylim()[0] == pytest.approx(1e-4)
    assert any(list(ln.get_ydata()) == [0.02, 0.02] for ln in ax_log.lines)
    assert any(x0 == pytest.approx(FOLLOW[0]) and x1 == pytest.approx(FOLLOW[1])
               for x0, x1, _, _ in _spans(ax_log))
    # zoomed panels: the window only, in cm, twice the 2 cm band, the band drawn
    for ax, (lo, hi), band in ((ax_xy, (0.0, 4.0), (0.0, 2.0)), (ax_z, (-4.0, 4.0), (-2.0, 2.0))):
        assert ax.get_yscale() == "linear" and "[cm]" in ax.get_ylabel()
        assert ax.get_xlim() == pytest.approx(FOLLOW)
        assert ax.get_ylim() == pytest.approx((lo, hi))
        assert any(y0 == pytest.approx(band[0]) and y1 == pytest.approx(band[1])
                   for _, _, y0, y1 in _spans(ax))
    # truth beside the estimate, and when each came within 2 cm for good
    labels = [ln.get_label() for ln in ax_log.lines]
    assert "payload (estimate)" in labels and "payload (truth)" in labels
    # 0.54 e^{-t/2} m = 2 cm at 6.59 s: the first 50 Hz sample after it
    conv = math.ceil(50.0 * 2.0 * math.log(np.hypot(0.5, 0.2) / 0.02)) / 50.0
    title = figs["path_error"].get_suptitle()
    assert f"estimate: within 2 cm for good from {conv - FOLLOW[0]:.2f} s" in title

    # path views: equal scales (3D box proportional to its limits; 2D aspect 1)
    ax3d, ax_top, ax_side = figs["path3d"].axes
    ext = np.array([np.ptp(ax3d.get_xlim()), np.ptp(ax3d.get_ylim()), np.ptp(ax3d.get_zlim())])
    box = np.asarray(ax3d.get_box_aspect())
    np.testing.assert_allclose(box / box[0], ext / ext[0], rtol=1e-9)
    for ax in (ax_top, ax_side):
        assert ax.get_aspect() == 1.0
    assert "estimate and truth" in ax3d.get_title()
    assert {"payload (estimate)", "payload (truth)", "vehicle (truth)"} <= {
        ln.get_label() for ln in ax_top.lines}
    # ticks of a short axis stay few (readable)
    for ax in (ax3d,):
        for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
            assert 2 <= len(axis.get_major_locator()()) <= 9


def test_eta1_is_unwrapped_on_a_closed_path(tmp_path: Path) -> None:
    log_path = tmp_path / "flight.mcap"
    _write_log(log_path, wrap_eta1=True)
    log = read_log(log_path)
    sent = np.array([m["eta"][0] for m in log[keys.TRANSVERSE]])
    assert np.max(np.abs(np.diff(sent))) > 5.0  # the log's eta_1 jumps by the period
    ax = build_figures(log)["eta_mu"].axes[0]
    drawn = np.asarray(ax.lines[0].get_ydata())
    t = np.array([m["t_s"] for m in log[keys.TRANSVERSE]])
    np.testing.assert_allclose(drawn - drawn[0], synthetic.SPEED_M_S * (t - t[0]), atol=1e-9)
    assert "unwrapped" in ax.get_ylabel() and "[m]" in ax.get_ylabel()


def test_follow_window_and_convergence() -> None:
    log: dict[str, list[dict[str, Any]]] = {
        keys.STATE: [{"t_s": 5.0}, {"t_s": 30.0}],
        keys.EVENT: [{"t_s": 6.0, "kind": "phase", "text": "connect -> estimate: x"},
                     {"t_s": 9.0, "kind": "phase", "text": "damp -> follow: calm"},
                     {"t_s": 19.0, "kind": "warning", "text": "follow -> nowhere"},
                     {"t_s": 25.0, "kind": "phase", "text": "follow -> lower: done"}]}
    assert follow_window(log) == (4.0, 20.0)
    del log[keys.EVENT][-1]
    assert follow_window(log) == (4.0, 25.0)  # never ended: to the last sample
    assert follow_window({keys.STATE: [{"t_s": 1.0}]}) is None
    t = np.arange(10.0)
    d = np.array([1, 1, 0.01, 0.03, 0.01, 0.01, 0.01, 0.01, 0.05, 0.05])
    assert converged_after(t, d, (0.0, 7.0)) == 4.0
    assert converged_after(t, d, (0.0, 9.0)) is None
    assert converged_after(t, d, (4.0, 6.0)) == 4.0
    assert unwrapped_eta1(np.array([1.0, 3.0, -2.9]), None).tolist() == [1.0, 3.0, -2.9]


def test_path_error_geometry() -> None:
    path = np.array([[0.0, 0.0, 1.0], [10.0, 0.0, 1.0]])
    pts = np.array([[5.0, 3.0, 1.5], [-4.0, 3.0, 0.0], [12.0, 0.0, 1.0]])
    e_xy, e_z = path_error(pts, path)
    np.testing.assert_allclose(e_xy, [3.0, 5.0, 2.0])
    np.testing.assert_allclose(e_z, [0.5, -1.0, 0.0])
    assert math.isclose(float(path_error(pts[:1], path[:1])[0][0]), math.hypot(5, 3))
    # a dense polyline (a circle of 5000 samples): the windowed search finds the nearest segment
    th = np.linspace(0, 2 * np.pi, 5001)
    circle = np.c_[np.cos(th), np.sin(th), np.zeros_like(th)]
    rng = np.random.default_rng(0)
    ang = rng.uniform(0, 2 * np.pi, 200)
    r = 1.0 + rng.uniform(-0.05, 0.05, 200)
    z = rng.uniform(-0.03, 0.03, 200)
    e_xy, e_z = path_error(np.c_[r * np.cos(ang), r * np.sin(ang), z], circle)
    np.testing.assert_allclose(e_xy, np.abs(r - 1.0), atol=2e-7)  # chord sag (2 pi/5000)^2/8
    np.testing.assert_allclose(e_z, z, atol=1e-12)


def test_time_axis_starts_at_the_first_sample(tmp_path: Path) -> None:
    """A vehicle clock far from 0 (a real autopilot's time since boot), and a flush before any
    sample (its log/clock record has t_s 0): the figures' time still starts at the first
    sample."""
    log_path = tmp_path / "flight.mcap"
    with FlightLogWriter(log_path, vehicle="v1") as log:
        log.write(keys.MISSION, synthetic.mission())
        log.flush()
        for k in range(100):
            for topic, msg in synthetic.sample(1000.0 + k / 50).items():
                log.write(topic, msg)
    figs = build_figures(read_log(log_path))
    x = np.asarray(figs["inputs"].axes[0].lines[0].get_xdata())
    assert x[0] == 0.0 and x[-1] == pytest.approx(99 / 50, abs=1e-9)
