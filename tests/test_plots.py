"""Paper-style figures from a flight log: files, sizes, and that their data is the log's."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
from PIL import Image

from tpf_offboard.analysis.plots import build_figures, path_error, plot_log
from tpf_offboard.telemetry import keys, synthetic
from tpf_offboard.telemetry.flightlog import FlightLogWriter, read_log

ARTIFACTS = Path(__file__).resolve().parent.parent / "out" / "test-artifacts" / "plots"


def _write_log(path: Path, duration_s: float = 12.0, rate_hz: float = 50.0) -> None:
    with FlightLogWriter(path, vehicle="v1") as log:
        log.write(keys.MISSION, synthetic.mission())
        for k in range(int(duration_s * rate_hz)):
            t = k / rate_hz
            for topic, msg in synthetic.sample(t).items():
                log.write(topic, msg)


def test_plot_log_writes_four_figures_from_the_log(tmp_path: Path) -> None:
    log_path = tmp_path / "flight.mcap"
    _write_log(log_path)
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

    # Fig. 7: the synthetic payload is 0.5 e^{-t/2} m outside the 1 m circle, 0.2 e^{-t/2} m up
    ax = figs["path_error"].axes
    e_xy = np.asarray(ax[0].lines[0].get_ydata())
    e_z = np.asarray(ax[1].lines[0].get_ydata())
    np.testing.assert_allclose(e_xy, 0.5 * np.exp(-t / 2.0), atol=2e-4)
    np.testing.assert_allclose(e_z, 0.2 * np.exp(-t / 2.0), atol=1e-9)

    # Fig. 3/6: payload line is the logged payload position
    line = figs["path3d"].axes[0].lines[1]
    xs, ys, zs = line.get_data_3d()  # type: ignore[attr-defined]
    load = np.array([m["load_pos_m"] for m in log[keys.STATE]])
    np.testing.assert_array_equal(np.c_[xs, ys, zs], load)


def test_path_error_geometry() -> None:
    path = np.array([[0.0, 0.0, 1.0], [10.0, 0.0, 1.0]])
    pts = np.array([[5.0, 3.0, 1.5], [-4.0, 3.0, 0.0], [12.0, 0.0, 1.0]])
    e_xy, e_z = path_error(pts, path)
    np.testing.assert_allclose(e_xy, [3.0, 5.0, 2.0])
    np.testing.assert_allclose(e_z, [0.5, -1.0, 0.0])
    assert math.isclose(float(path_error(pts[:1], path[:1])[0][0]), math.hypot(5, 3))
