"""The offline closed loop, run through the real ``tpf-offboard simulate`` command.

Acceptance (issue 2): sine on the paper plant with the paper's perturbations converges within
2 cm in 20 s and then stays within 1 cm RMS; on the rigid plant it converges too; circle and
helix converge on both plants.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import MISSIONS

REQUIRED_KEYS = {
    "cross_track_rms_m", "cross_track_max_m", "converged_after_s", "speed_error_rms_mps",
    "heading_error_rms_rad", "max_thrust_n", "max_torque_nm", "saturated_steps", "plant",
    "duration_s",
}


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "tpf_offboard.cli", *args],
        capture_output=True, text=True, timeout=300, check=False,
    )


def simulate(tmp_path: Path, mission: str, plant: str, *extra: str) -> dict[str, object]:
    out = tmp_path / f"{mission}-{plant}.json"
    proc = run_cli("simulate", str(MISSIONS / f"{mission}.yaml"), "--plant", plant,
                   "--summary-json", str(out), *extra)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary: dict[str, object] = json.loads(out.read_text())
    assert summary.keys() >= REQUIRED_KEYS
    assert summary["plant"] == plant
    return summary


def test_sine_paper_plant_converges_within_20_s_then_1_cm_rms(tmp_path: Path) -> None:
    s = simulate(tmp_path, "sine", "paper")
    assert s["ideal"] is False  # the paper's perturbations and noise are on by default
    assert s["converged_after_s"] is not None and s["converged_after_s"] <= 20.0
    assert s["cross_track_rms_m"] <= 0.01
    assert s["cross_track_max_m"] <= 0.02
    assert abs(s["speed_error_rms_mps"]) < 0.05
    assert s["max_thrust_n"] <= 16.0 and s["max_torque_nm"] <= 0.8


def test_sine_rigid_plant_converges_and_reports_its_offset(tmp_path: Path) -> None:
    s = simulate(tmp_path, "sine", "rigid")
    assert s["converged_after_s"] is not None and s["converged_after_s"] <= 20.0
    assert s["cross_track_settled_m"] <= 0.01
    assert s["cross_track_rms_m"] <= 0.01


@pytest.mark.parametrize("mission", ["circle", "helix"])
@pytest.mark.parametrize("plant", ["paper", "rigid"])
def test_circle_and_helix_converge_on_both_plants(tmp_path: Path, mission: str, plant: str) -> None:
    s = simulate(tmp_path, mission, plant)
    assert s["converged_after_s"] is not None and s["converged_after_s"] <= 20.0
    assert s["cross_track_rms_m"] <= 0.01
    assert s["refusal"] is None


def test_ideal_run_is_tighter_than_the_perturbed_one(tmp_path: Path) -> None:
    ideal = simulate(tmp_path, "circle", "paper", "--ideal", "--duration", "15")
    assert ideal["ideal"] is True
    assert ideal["cross_track_rms_m"] <= 0.005
    assert ideal["saturated_steps"] == 0


def test_seeds_change_the_perturbation(tmp_path: Path) -> None:
    a = simulate(tmp_path, "circle", "paper", "--duration", "5", "--seed", "1")
    b = simulate(tmp_path, "circle", "paper", "--duration", "5", "--seed", "2")
    assert a["cross_track_rms_m"] != b["cross_track_rms_m"]


def test_bad_input_gives_one_clear_line_and_exit_2(tmp_path: Path) -> None:
    proc = run_cli("simulate", str(tmp_path / "missing.yaml"))
    assert proc.returncode == 2
    assert "missing.yaml: no such mission file" in proc.stderr
    assert "Traceback" not in proc.stderr
    bad = tmp_path / "bad.yaml"
    bad.write_text("path:\n  type: circle\n  radius_m: -2\n")
    proc = run_cli("check", str(bad))
    assert proc.returncode == 2
    assert "bad.yaml:3: path.radius_m" in proc.stderr and "Traceback" not in proc.stderr
    proc = run_cli("simulate", str(MISSIONS / "circle.yaml"), "--duration", "-1")
    assert proc.returncode == 2 and "--duration" in proc.stderr


def test_inspect_prints_the_coordinates(tmp_path: Path) -> None:
    state = tmp_path / "x.json"
    x = [0.0, 0.2, 10.0, 0, 0, 0, 0.0, 0.2, 11.0, 0, 0, 0, 0.1, -0.05, 0.3, 0, 0, 0, 9.6, 0]
    state.write_text(json.dumps({"x": x}))
    proc = run_cli("inspect", str(MISSIONS / "sine.yaml"), "--state", str(state))
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert len(out["xi"]) == len(out["zeta"]) == len(out["eta"]) == 6
    assert len(out["mu"]) == 2 and len(out["lf_r"]) == 4
    assert len(out["decoupling_matrix"]) == 4 and all(len(r) == 4 for r in out["decoupling_matrix"])
    assert out["xi"][0] == pytest.approx(0.2 - 0.0)  # alpha1 = y - sin(x) at x = 0
    assert out["zeta"][0] == pytest.approx(0.0)  # alpha2 = z - 10
    assert out["mu"][0] == pytest.approx(0.3)  # alpha4 = psi
    assert out["condition_number"] > 1
    state.write_text('{"x": [1, 2]}')
    proc = run_cli("inspect", str(MISSIONS / "sine.yaml"), "--state", str(state))
    assert proc.returncode == 2 and "20 numbers" in proc.stderr


def test_check_reports_the_path_assumptions() -> None:
    proc = run_cli("check", str(MISSIONS / "helix.yaml"))
    assert proc.returncode == 0
    assert "samples ok" in proc.stdout


@pytest.mark.sitl
def test_a_push_offline_is_reported_with_its_window(tmp_path: Path) -> None:
    """The plant's own push model, offline: the payload is pushed off the path and the summary
    says how far and how long it took to come back."""
    base = simulate(tmp_path, "circle", "rigid", "--ideal", "--duration", "14")
    pushed = simulate(tmp_path, "circle", "rigid", "--ideal", "--duration", "14",
                      "--push", "load:8:1:0.05,0,0")
    assert base["disturbance_s"] is None and base["recovered_after_s"] is None
    assert pushed["disturbance_s"] == [8.0, 9.0]
    assert pushed["pushes"] == ["load:8:1:0.05,0,0"]
    assert pushed["cross_track_peak_m"] > base["cross_track_peak_m"] + 0.002
    assert pushed["recovered_after_s"] is not None and pushed["recovered_after_s"] < 5.0
    assert pushed["max_tilt_deg"] > base["max_tilt_deg"]


@pytest.mark.sitl
def test_wind_offline_leaves_an_offset(tmp_path: Path) -> None:
    calm = simulate(tmp_path, "circle", "rigid", "--ideal", "--duration", "12")
    windy = simulate(tmp_path, "circle", "rigid", "--ideal", "--duration", "12",
                     "--wind", "1,0,0", "--gust-std", "0.2")
    assert windy["wind_enu_m_s"] == [1.0, 0.0, 0.0] and windy["gust_std_m_s"] == 0.2
    assert windy["cross_track_settled_m"] > calm["cross_track_settled_m"]


@pytest.mark.sitl
def test_delay_offline_and_its_compensation(tmp_path: Path) -> None:
    """30 ms each way: the plain law diverges, the law on the predicted state converges as
    tight as without delay (within 1 mm RMS)."""
    out = tmp_path / "d.json"
    proc = run_cli("simulate", str(MISSIONS / "circle.yaml"), "--plant", "rigid",
                   "--duration", "15", "--delay-ms", "30", "--summary-json", str(out))
    assert proc.returncode == 1
    plain = json.loads(out.read_text())
    assert plain["converged"] is False and plain["delay_ms"] == 30.0
    nominal = simulate(tmp_path, "circle", "rigid", "--duration", "15")
    comp = simulate(tmp_path, "circle", "rigid", "--duration", "15", "--delay-ms", "30",
                    "--compensate")
    assert comp["compensated"] is True
    assert comp["cross_track_rms_m"] <= nominal["cross_track_rms_m"] + 0.001


@pytest.mark.sitl
def test_bad_disturbance_options_are_one_line(tmp_path: Path) -> None:
    m = str(MISSIONS / "circle.yaml")
    for args, what in ((["--push", "load:1:x:0,0,0"], "--push"), (["--wind", "1,2"], "--wind"),
                       (["--gust-std", "-1"], "--gust-std"), (["--delay-ms", "nan"],
                                                               "--delay-ms")):
        proc = run_cli("simulate", m, *args)
        assert proc.returncode == 2, args
        assert what in proc.stderr and "Traceback" not in proc.stderr
