"""The geometric baseline in the SITL loop: the issue's target, lockstep, from the ground, rate
mode, rigid plant (perturbed and noisy with ``--seed 1``, as the transverse controller's SITL
tests): converged and within 2 cm RMS of the path (plant truth), through the same phases, guards
and landing as the transverse controller."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.sitl_helpers import fly
from tests.test_sitl import assert_flown, report

TARGET_RMS_M = 0.02  # issue 12: the geometric controller's RMS on the circle and sine missions


@pytest.mark.sitl
@pytest.mark.parametrize("mission", ["circle", "sine"])
def test_geometric_flies_the_mission_from_the_ground(tmp_path: Path, mission: str) -> None:
    r = fly(tmp_path, mission, mode="rates", plant="rigid", sim_args=["--seed", "1"],
            companion_args=["--controller", "geometric"], timeout=600)
    report(r, f"{mission} rates rigid geometric")
    assert r.estimate["controller"] == "geometric"
    assert_flown(r, rms_limit_m=TARGET_RMS_M)
    assert "the transverse controller takes it over" not in r.companion_log
