"""The telemetry side can fail without touching control (SITL, real processes).

1. The companion publishes on Zenoh and also connects to a peer that is not there (a closed TCP
   port on loopback): the flight and the loop timing are the nominal ones.
2. Subscribers come and go: a ``tpf-echo`` whose stdout nobody reads (it stalls on its pipe)
   and a second one killed with ``kill -9`` mid-flight; the dashboard serves a WebSocket client
   that connects and then never reads. The flight and the loop timing are the nominal ones.

Asserted on behaviour: the truth summary (cross-track RMS < 2 cm over the whole window, no
failsafe, no offboard loss) and the plant's counts (every setpoint accepted, none rejected). The
flights are lockstep: a publisher that blocked on a dead peer or a stalled subscriber would stall
the plant for good, and the flight would not finish. The loop's wall-clock figures (step p99,
marker -> setpoint p99) are printed, not asserted: on a loaded machine they measure the
scheduler, not us (they are measured in ``scripts/bench_telemetry.py``).
"""

from __future__ import annotations

import base64
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from tests.sitl_helpers import HOST, Flight, FlightResult, free_tcp_port

NOMINAL_RMS_M = 0.02


def _assert_unaffected(r: FlightResult) -> dict[str, Any]:
    t, e = r.truth, r.estimate
    assert r.companion_rc == 0, r.companion_log[-3000:]
    assert e["failsafe"] is None and t["failsafe"] is None, (e, t)
    assert t["offboard_losses"] == 0 and t["duration_s"] > 7.9, t
    assert t["cross_track_rms_m"] < NOMINAL_RMS_M, t
    assert t["setpoints_accepted"] > 0 and not t["setpoints_rejected"], t
    return dict(e["loop"])


def _plant_zenoh(tmp_path: Path, endpoint: str) -> list[str]:
    zc = tmp_path / "plant-zenoh.json5"
    zc.write_text(f'{{ mode: "client", connect: {{ endpoints: ["{endpoint}"] }}, '
                  'scouting: { multicast: { enabled: false }, gossip: { enabled: false } } }')
    return ["--zenoh", "--zenoh-config", str(zc)]


@pytest.mark.sitl
def test_zenoh_peer_unreachable(tmp_path: Path) -> None:
    sock = Path("/tmp") / f"tpf-tf-a-{os.getpid()}.sock"
    dead = f"tcp/{HOST}:{free_tcp_port()}"  # nothing listens there
    with Flight(tmp_path, "short_circle", zenoh=True,
                companion_args=["--zenoh-listen", f"unixsock-stream/{sock}",
                                "--zenoh-connect", dead]) as f:
        f.start()
        r = f.finish(timeout=120)
    loop = _assert_unaffected(r)
    print(f"\nzenoh peer unreachable: truth RMS {r.truth['cross_track_rms_m'] * 100:.2f} cm; "
          f"loop {loop}")


def _stalled_websocket(port: int) -> socket.socket:
    """A WebSocket client that upgrades and then never reads (receive buffer 4 kB)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.connect((HOST, port))
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall((f"GET /ws HTTP/1.1\r\nHost: {HOST}:{port}\r\nUpgrade: websocket\r\n"
               f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
               "Sec-WebSocket-Version: 13\r\n\r\n").encode())
    return s


@pytest.mark.sitl
def test_subscribers_stall_and_vanish(tmp_path: Path) -> None:
    sock = Path("/tmp") / f"tpf-tf-b-{os.getpid()}.sock"
    endpoint = f"unixsock-stream/{sock}"
    procs: list[subprocess.Popen[bytes]] = []
    ws: socket.socket | None = None
    try:
        with Flight(tmp_path, "short_circle", zenoh=True,
                    companion_args=["--zenoh-listen", endpoint],
                    sim_args=_plant_zenoh(tmp_path, endpoint)) as f:
            # the plant is a Zenoh client of the companion's endpoint: the endpoint first
            f.start_companion()
            assert f.companion is not None
            f.companion.wait_for(r"telemetry on", timeout=120)
            f.start_sim()
            f.companion.wait_for(r"-> lift", timeout=60)
            echo = [sys.executable, "-m", "tpf_offboard.tools.echo", "tpf/**", "--connect",
                    endpoint]
            stalled = subprocess.Popen(echo, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
            killed = subprocess.Popen(echo, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            dash = subprocess.Popen(
                [sys.executable, "-m", "tpf_offboard.dashboard.server", "--port", "0",
                 "--connect", endpoint], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
            procs += [stalled, killed, dash]
            assert dash.stdout is not None
            url = dash.stdout.readline().decode().split()[1]
            ws = _stalled_websocket(int(url.rsplit(":", 1)[1].strip("/").split("/")[0]))
            f.companion.wait_for(r"-> follow", timeout=60)
            killed.send_signal(signal.SIGKILL)  # a subscriber vanishes mid-flight
            r = f.finish(timeout=120)
        assert killed.wait(10) == -signal.SIGKILL
        assert stalled.poll() is None, "the stalled subscriber should still be blocked"
        assert dash.poll() is None, "the dashboard should survive a client that never reads"
    finally:
        if ws is not None:
            ws.close()
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(10)
    loop = _assert_unaffected(r)
    print(f"\nsubscribers stall and vanish: truth RMS {r.truth['cross_track_rms_m'] * 100:.2f} "
          f"cm; loop {loop}")
