"""No silent traps: a companion whose clock mode (lockstep or not) contradicts the plant's stops
at once with the reason, and ``tpf-sim --zenoh-config`` publishes without ``--zenoh``."""

from __future__ import annotations

import asyncio
import subprocess
import sys
import time
from pathlib import Path

import pytest
from tpf_sim.cli import main as sim_main

from tests.sitl_helpers import Flight, free_tcp_port
from tpf_offboard.companion.lockstep import (
    LOCKSTEP_PLANT,
    MARKERS_TO_TELL,
    NO_MARKER_AFTER_S,
    REAL_TIME_PLANT,
    ClockCheck,
)
from tpf_offboard.companion.phases import EXIT_USAGE
from tpf_offboard.telemetry import keys
from tpf_offboard.telemetry.schemas import TruthMsg
from tpf_offboard.telemetry.zenoh_io import Received, TelemetrySubscriber, ZenohConfig

ROOT = Path(__file__).resolve().parent.parent

# --- the check, pure ---------------------------------------------------------------------


@pytest.mark.unit
def test_lockstep_markers_are_told_from_px4_timesync() -> None:
    # PX4's own TIMESYNC requests (10 Hz, ts1 = boot time): never taken for lockstep
    px4 = ClockCheck(lockstep=False)
    assert all(px4.on_marker(12.0 + 0.1 * k) is None for k in range(100))
    # a lockstep plant before the first setpoint: the same marker, repeated
    still = ClockCheck(lockstep=False)
    told = [still.on_marker(0.0) for _ in range(MARKERS_TO_TELL + 2)]
    assert told == [None] * (MARKERS_TO_TELL - 1) + [LOCKSTEP_PLANT, None, None]  # said once
    # a stepping lockstep plant: one marker per 5 ms control period
    stepping = ClockCheck(lockstep=False)
    told = [stepping.on_marker(1.0 + 0.005 * k) for k in range(MARKERS_TO_TELL)]
    assert told[-1] == LOCKSTEP_PLANT
    # in lockstep, markers are expected
    ok = ClockCheck(lockstep=True)
    assert all(ok.on_marker(0.005 * k) is None for k in range(10))
    assert ok.on_sample(100.0) is None


@pytest.mark.unit
def test_lockstep_companion_against_a_real_time_plant() -> None:
    c = ClockCheck(lockstep=True)
    assert c.on_sample(3.0) is None
    assert c.on_sample(3.0 + NO_MARKER_AFTER_S) is None  # the bound itself still waits
    assert c.on_sample(3.0 + NO_MARKER_AFTER_S + 0.01) == REAL_TIME_PLANT
    assert c.on_sample(10.0) is None  # said once
    # a lockstep plant's clock stands still until the first setpoint: no verdict
    standing = ClockCheck(lockstep=True)
    assert all(standing.on_sample(0.0) is None for _ in range(100))
    # without --lockstep telemetry times say nothing
    assert ClockCheck(lockstep=False).on_sample(1e6) is None


# --- two processes -----------------------------------------------------------------------


def _fly_mismatched(tmp_path: Path, **kw: object) -> tuple[int | None, str, dict[str, object]]:
    with Flight(tmp_path, "short_circle", lockstep=False, **kw) as f:  # type: ignore[arg-type]
        f.start()
        # the plant has nothing to end on (it never arms): a short grace, then SIGTERM
        r = f.finish(timeout=180, sim_grace_s=1.0)
    return r.companion_rc, r.companion_log, r.truth


@pytest.mark.realtime
def test_real_time_companion_stops_on_a_lockstep_plant(tmp_path: Path) -> None:
    rc, log, truth = _fly_mismatched(tmp_path, sim_args=["--lockstep"])
    assert rc == EXIT_USAGE, log
    assert f"exit: status {EXIT_USAGE}: {LOCKSTEP_PLANT}" in log, log
    assert truth["armed_at_end"] is False and truth["mode_changes"] == [], truth


@pytest.mark.realtime
def test_lockstep_companion_stops_on_a_real_time_plant(tmp_path: Path) -> None:
    rc, log, truth = _fly_mismatched(tmp_path, companion_args=["--lockstep"])
    assert rc == EXIT_USAGE, log
    assert f"exit: status {EXIT_USAGE}: {REAL_TIME_PLANT}" in log, log
    assert truth["armed_at_end"] is False and truth["mode_changes"] == [], truth


# --- tpf-sim --zenoh-config --------------------------------------------------------------


@pytest.mark.unit
def test_zenoh_config_errors_are_one_line(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.json5"
    bad.write_text('{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:1"] }\n')
    assert sim_main(["--zenoh-config", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"tpf-sim: error: --zenoh-config {bad}: line 1, column ") and \
        "\n" not in err and ".rs:" not in err, err
    assert sim_main(["--zenoh-config", str(tmp_path / "missing.json5")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"tpf-sim: error: --zenoh-config {tmp_path / 'missing.json5'}: ")
    assert "No such file" in err and "\n" not in err


@pytest.mark.realtime
def test_zenoh_config_alone_publishes_the_truth(tmp_path: Path) -> None:
    """``--zenoh-config FILE`` without ``--zenoh``: the plant publishes (it used to publish
    nothing without a word)."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    cfg = tmp_path / "plant.json5"
    cfg.write_text("{ mode: 'client', connect: { endpoints: ['" + endpoint + "'] },\n"
                   "  scouting: { multicast: { enabled: false } } }\n")

    async def main() -> Received:
        async with TelemetrySubscriber(ZenohConfig.hub([endpoint]),
                                       key_exprs=(f"tpf/z1/{keys.TRUTH}",),
                                       liveliness=None) as sub:
            proc = await asyncio.create_subprocess_exec(
                sys.executable, "-m", "tpf_sim.cli", "--start", "hover", "--duration", "30",
                "--mavlink", "udpout:127.0.0.1:9", "--quiet", "--vehicle-name", "z1",
                "--zenoh-config", str(cfg), cwd=ROOT, stdout=asyncio.subprocess.DEVNULL,
                stderr=asyncio.subprocess.PIPE)
            try:
                deadline = time.monotonic() + 60.0
                while True:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        raise AssertionError("no truth sample within 60 s")
                    try:
                        r = await asyncio.wait_for(sub.recv(), left)
                    except TimeoutError:
                        continue
                    if r.kind == "put":
                        return r
            finally:
                if proc.returncode is None:
                    proc.terminate()
                await proc.wait()

    r = asyncio.run(main())
    assert r.key == f"tpf/z1/{keys.TRUTH}" and r.schema == "tpf.Truth"
    truth = TruthMsg.from_json(r.payload)
    assert truth.quad_pos_m[2] > 0.5  # hovering (start hover: 1 m up)


@pytest.mark.sitl
def test_zenoh_config_help_says_it_implies_zenoh() -> None:
    out = subprocess.run([sys.executable, "-m", "tpf_sim.cli", "--help"], capture_output=True,
                         text=True, timeout=60, check=True, cwd=ROOT).stdout
    assert "(implies --zenoh)" in " ".join(out.split())
