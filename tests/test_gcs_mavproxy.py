"""A real ground station drives the plant: MAVProxy (from PyPI) against ``tpf-sim`` over UDP on
loopback, and what MAVProxy reports is checked.

MAVProxy listens (``--master udpin:127.0.0.1:PORT``), the plant sends to it (``udpout``);
commands go to MAVProxy's stdin as a user would type them. Checked: the parameters are
downloaded after the FTP attempt is refused at once (MAVProxy's ``ftp open failed``, never its
``request timed out``), no ``fence breach`` while SYS_STATUS flows, and the 72-character
offboard refusal printed whole (two STATUSTEXT chunks reassembled by MAVProxy).
"""

from __future__ import annotations

import json
import os
import queue
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from tpf_sim.parameters import SPECS

from tests.sitl_helpers import free_udp_port
from tpf_offboard.mavlink.transport import mavlink2 as M

pytestmark = pytest.mark.realtime  # the plant runs on the wall clock

HOST = "127.0.0.1"
ROOT = Path(__file__).resolve().parent.parent
MAVPROXY = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent)) or shutil.which(
    "mavproxy.py")
REFUSAL = "AP: Switching to Offboard is currently not available: no setpoints streaming"
#: generous: MAVProxy loads ~20 modules at start, the machine may be loaded
WAIT_S = 120.0




class Lines:
    """A process's output lines, read by a thread, searchable as they come."""

    def __init__(self, proc: subprocess.Popen[str]) -> None:
        self.proc = proc
        self.seen: list[str] = []
        self._q: queue.Queue[str | None] = queue.Queue()
        assert proc.stdout is not None
        self._thread = threading.Thread(target=self._read, args=(proc.stdout,), daemon=True)
        self._thread.start()

    def _read(self, stream: object) -> None:
        for line in stream:  # type: ignore[attr-defined]
            self._q.put(line.rstrip("\n"))
        self._q.put(None)

    def wait_for(self, pred: Callable[[str], bool], what: str,
                 timeout_s: float = WAIT_S) -> str:
        """The first line (from now on) satisfying ``pred``; fails, never skips, on timeout."""
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"MAVProxy printed no {what} within {timeout_s:g} s; "
                                     "its output:\n" + "\n".join(self.seen[-60:]))
            try:
                line = self._q.get(timeout=min(left, 1.0))
            except queue.Empty:
                continue
            if line is None:
                raise AssertionError(f"MAVProxy ended before printing {what}; its output:\n"
                                     + "\n".join(self.seen[-60:]))
            self.seen.append(line)
            if pred(line):
                return line

    def rest(self, timeout_s: float = 10.0) -> None:
        """Read to the end of the output (after the process was asked to stop)."""
        self._thread.join(timeout_s)
        while True:
            try:
                line = self._q.get_nowait()
            except queue.Empty:
                return
            if line is not None:
                self.seen.append(line)


def stop(proc: subprocess.Popen[str], timeout_s: float = 20.0) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@pytest.fixture
def plant_and_mavproxy(tmp_path: Path) -> Iterator[tuple[subprocess.Popen[str], Lines]]:
    assert MAVPROXY is not None, "mavproxy.py not installed (pip install -e '.[dev]')"
    port = free_udp_port()
    # the plant first, so that MAVProxy's first FTP request finds a vehicle (requests sent
    # before any vehicle is heard go nowhere and are retried: MAVProxy's affair, not ours)
    plant = subprocess.Popen(
        [sys.executable, "-m", "tpf_sim.cli", "--mavlink", f"udpout:{HOST}:{port}",
         "--start", "hover", "--attitude-rate-hz", "50", "--mocap-rate-hz", "30"],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    env = dict(os.environ, HOME=str(tmp_path), PYTHONUNBUFFERED="1")
    mavproxy = subprocess.Popen(
        [MAVPROXY, "--master", f"udpin:{HOST}:{port}", "--no-state",
         "--cmd", "ftp set debug 1"],
        cwd=tmp_path, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True)
    lines = Lines(mavproxy)
    try:
        yield plant, lines
    finally:
        stop(mavproxy)
        stop(plant)


def type_in(lines: Lines, command: str) -> None:
    stdin = lines.proc.stdin
    assert stdin is not None
    stdin.write(command + "\n")
    stdin.flush()


def plant_counters(plant: subprocess.Popen[str]) -> dict[str, object]:
    stop(plant)
    assert plant.stderr is not None
    err = plant.stderr.read()
    for line in err.splitlines():
        if line.startswith("tpf-sim: vehicle "):
            data: dict[str, object] = json.loads(line.removeprefix("tpf-sim: vehicle "))
            return data
    raise AssertionError(f"no counters in the plant's stderr:\n{err}")


def test_mavproxy_params_fence_and_long_statustext(
        plant_and_mavproxy: tuple[subprocess.Popen[str], Lines]) -> None:
    plant, out = plant_and_mavproxy
    n = len(SPECS)
    out.wait_for(lambda s: "online system 1" in s, "'online system 1'")
    got = out.wait_for(lambda s: re.search(r"Received \d+ parameters", s) is not None,
                       "'Received N parameters'")
    # MAVProxy's input thread prints its prompt ("POSCTL> ") without a newline, so a prompt can
    # share any line with what MAVProxy prints: lines are searched, never matched whole (CI once
    # read "ftp open failed" as absent that way). By PARAM_REQUEST_LIST, not FTP:
    assert re.search(rf"Received {n} parameters(?!\d| \(ftp\))", got), got
    # the offboard refusal (72 characters: two STATUSTEXT chunks), reassembled whole
    type_in(out, "long DO_SET_MODE 1 6")
    line = out.wait_for(lambda s: "AP: Switching" in s, "the refusal's STATUSTEXT")
    assert REFUSAL in line, line
    out.wait_for(lambda s: "TEMPORARILY_REJECTED" in s, "the COMMAND_ACK")
    # a new stream rate: MAVProxy sends REQUEST_DATA_STREAM (MAV_DATA_STREAM_ALL) at once
    type_in(out, "set streamrate 10")
    # SYS_STATUS has been flowing all along: MAVProxy's last one, and how many it got
    type_in(out, "status SYS_STATUS")
    status = out.wait_for(lambda s: re.search(r"\d+: SYS_STATUS ", s) is not None,
                          "'status SYS_STATUS'")
    counted = re.search(r"(\d+): SYS_STATUS ", status)
    assert counted is not None
    count = int(counted.group(1))
    found = re.search(r"onboard_control_sensors_health : (\d+)", status)
    assert found is not None, status
    fence = M.MAV_SYS_STATUS_GEOFENCE
    assert count >= 1 and int(found.group(1)) & fence == fence, status
    stop(out.proc)
    out.rest()
    text = "\n".join(out.seen)
    assert "fence breach" not in text, text
    assert "request timed out" not in text, text
    assert "(ftp)" not in text  # no parameter file is served
    counters = plant_counters(plant)
    received = counters["received"]
    assert isinstance(received, dict)
    assert received.get("FILE_TRANSFER_PROTOCOL", 0) >= 1
    assert received.get("REQUEST_DATA_STREAM", 0) >= 1
    assert isinstance(counters["ftp_naks"], int) and counters["ftp_naks"] >= 1
    assert counters["unhandled"] == {}, counters
    # the FTP download was refused by the plant (NAK), not abandoned after retries: MAVProxy
    # says "ftp open failed" on the NAK of its first open; an open it had to retry (its first
    # request sent before the plant knew its address, as once on a loaded machine) takes its
    # retried-open path, which prints "retry request" instead; either way the plant's counters
    # (above: refused at least once, nothing unhandled) and no "request timed out"
    open_failed = any("ftp open failed" in s for s in out.seen)
    retries = sum("retry request" in s for s in out.seen)
    assert open_failed or retries >= 1, f"plant counters {counters}; MAVProxy printed:\n{text}"
    print(f"MAVProxy: {count} SYS_STATUS, {received['FILE_TRANSFER_PROTOCOL']} FTP requests "
          f"({counters['ftp_naks']} refused), {retries} FTP retries; plant counters {counters}")
