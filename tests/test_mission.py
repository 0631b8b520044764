"""Mission files: the bundled ones load; bad ones are refused naming file, line and key."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from tpf_offboard.control.config import RefMode
from tpf_offboard.mission.schema import MissionError, load_mission, parse_mission

GOOD = """\
name: t
path:
  type: circle
  radius_m: 1.0
  height_m: 0.3
reference:
  mode: speed
  speed: 0.5
poles:
  xi: [-3, -3.5, -4, -4.5, -5, -5.5]
"""


@pytest.mark.parametrize("name", ["sine", "circle", "helix"])
def test_bundled_missions_load(missions_dir: Path, name: str) -> None:
    m = load_mission(missions_dir / f"{name}.yaml")
    assert m.name == name
    assert m.path_check.ok
    assert m.control_rate_hz == 200


def test_sine_mission_is_the_paper_scenario(missions_dir: Path) -> None:
    m = load_mission(missions_dir / "sine.yaml")
    assert m.vehicle.cable_length_m == 1.0
    assert m.reference.mode is RefMode.SPEED and m.reference.speed == 1.0
    assert m.reference.heading_rad == pytest.approx(math.pi / 4)
    assert m.start_load_position_m == (0.0, -10.1, 10.0)
    assert m.vehicle.quad_mass_kg == 0.85 and m.vehicle.payload_mass_kg == 0.13


def test_circle_mission_is_the_experiment(missions_dir: Path) -> None:
    m = load_mission(missions_dir / "circle.yaml")
    assert m.vehicle.cable_length_m == 0.4
    assert m.vehicle.max_thrust_n == 16.0 and m.vehicle.max_torque_nm == 0.8
    assert m.spec.path.radius_m == 1.0 and m.spec.path.height_m == 0.3  # type: ignore[union-attr]


def test_good_inline_mission_parses() -> None:
    m = parse_mission(GOOD, "inline.yaml")
    assert m.path.name == "circle" and m.poles.xi[0] == -3


@pytest.mark.parametrize(
    "text, line, needle",
    [
        (GOOD + "colour: red\n", 11, "colour: unknown key"),
        (GOOD.replace("radius_m: 1.0", "radius_m: big"), 4, "path.radius_m"),
        (GOOD.replace("radius_m: 1.0", "radius_m: -1.0"), 4, "greater than 0"),
        (GOOD + "vehicle:\n  payload_mass_kg: -0.1\n", 12, "vehicle.payload_mass_kg"),
        (GOOD + "vehicle:\n  cable_length_m: 0\n", 12, "vehicle.cable_length_m"),
        (GOOD.replace("-5.5]", "2.0]"), 10, "poles.xi[5]: Input should be less than 0"),
        (GOOD.replace("type: circle", "type: spiral"), 3, "path"),
        (GOOD.replace("mode: speed", "mode: fast"), 7, "reference.mode"),
        (GOOD + "name: again\n", 11, "duplicate key"),
        ("path: [1, 2\n", 2, "YAML syntax error"),
        ("- a\n- b\n", 1, "must be a YAML mapping"),
        (GOOD + "poles2: 1\n", 11, "poles2"),
        (GOOD.replace("  speed: 0.5\n", "  speed: .nan\n"), 8, "reference.speed"),
        (GOOD + "vehicle:\n  max_thrust_n: 5.0\n", 11, "cannot lift"),
        (
            GOOD.replace("  mode: speed\n", "  mode: stop\n").replace(
                "poles:\n", "poles:\n  eta: [-1, -2]\n"
            ),
            10,
            "poles.eta: mode stop needs 6",
        ),
        (GOOD + "flight:\n  damp_give_up_s: 5\n", 12,
         "flight.damp_give_up_s: 5 s must not be below flight.damp_timeout_s (6 s)"),
    ],
)
def test_bad_missions_are_refused_with_file_line_and_key(text: str, line: int, needle: str) -> None:
    with pytest.raises(MissionError) as info:
        parse_mission(text, "bad.yaml")
    msg = str(info.value)
    assert msg.startswith(f"bad.yaml:{line}:"), msg
    assert needle in msg, msg
    assert "Traceback" not in msg


def test_bad_path_expression_is_refused() -> None:
    text = (
        "path:\n  type: graph\n  along: x\n  y: __import__('os')\n  z: '1'\n"
        "  range_m: [0, 5]\n"
    )
    want = r"bad.yaml:4: path.y: bad path expression: only these functions"
    with pytest.raises(MissionError, match=want):
        parse_mission(text, "bad.yaml")


def test_path_violating_assumption_2_is_refused_with_the_point() -> None:
    text = ("path:\n  type: implicit\n  s: ['y', '(z - 1)**2']\n  along: x\n"
            "  sigma: ['lam', '0', '1']\n  domain: [0, 5]\n")
    with pytest.raises(MissionError) as info:
        parse_mission(text, "bad.yaml")
    assert "Assumption 2" in str(info.value) and "point (0, 0, 1) m" in str(info.value)


def test_missing_file() -> None:
    with pytest.raises(MissionError, match="no such mission file"):
        load_mission("/nonexistent/m.yaml")
