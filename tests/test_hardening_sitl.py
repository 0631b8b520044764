"""Hardening rows of the reliability table, as flights of real processes (plant ``tpf-sim``,
companion ``tpf-offboard``, and a third one where the row has one) on loopback, in lockstep
(none of these rows is about timing):

* a sprayer (tests/data/sprayer.py) at 500 frames/s from its own address for the whole sine
  flight: random bytes, NaN attitude, positions 1000 km away, HEARTBEATs claiming the vehicle
  disarmed and out of OFFBOARD;
* a serial link through a pseudo-terminal pair with a relay between the two ends (this file),
  with a burst of line noise during path following; TCP client and server, both ways;
* the companion started well before the plant; the plant restarted with another system id;
  a second companion joining a vehicle that the first one flies; a disk that fills up under
  the flight log.

Each test's docstring states the expected outcome, and the test asserts it.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import random
import re
import select
import socket
import sys
import threading
import time
import tty
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.hardening_helpers import small_disk
from tests.sitl_helpers import (
    DATA,
    HOST,
    STANDING_PLANT_GRACE_S,
    Flight,
    FlightResult,
    Proc,
    free_tcp_port,
)
from tpf_offboard.telemetry import keys
from tpf_offboard.telemetry.flightlog import CLOCK_TOPIC, read_log

MISSION = "short_circle"
#: the companion's link timeout [s, wall] in the flights that lose their plant: its lockstep
#: default (15 s) allows for a machine that stalls both processes; before the plant is lost
#: these flights are nominal lockstep flights, where 5 s still leaves room for the stalls of
#: more than 1 s seen under load (below)
LINK_TIMEOUT_S = 5.0
#: "link lost" comes this long [s, wall] after the link timeout at most (checked once a second,
#: with slack for a loaded machine)
LINK_CHECK_SLACK_S = 5.0
#: the nominal short_circle flight's truth RMS is 0.9 cm; rows that ride through keep it below
RIDE_THROUGH_RMS_M = 0.02
#: the issue's bound for the sine flight under the spray [m]
SPRAY_RMS_M = 0.03
#: path following of the sprayed sine flight [s, plant time]: the approach from 10 m converges
#: after about 10 s, so the RMS covers about 10 s of the path
SPRAY_FOLLOW_S = 20.0
#: frames of one class the sprayer may send after the companion has taken its summary (the
#: test polls for its exit line every 0.05 s, the sprayer its stop file every 50 frames; with
#: slack for a loaded machine)
MAX_SENT_AFTER_EXIT = 30
#: a lost lockstep marker or setpoint (line noise, a flood meeting a full socket buffer) costs
#: the plant this long a wait [s, wall]: shorter than the companion's link timeout in lockstep
#: (15 s, its default), longer than any scheduling stall of a loaded machine (a
#: late reply taken for a lost one lets the plant run free on the old setpoint; at 50 ms and
#: load 14 that tipped the approach over the 45 deg tilt limit, and so did a stall of more
#: than 1 s in the serial flight, with a hog and five flights on two cores)
LOSS_LOCKSTEP_TIMEOUT = ["--lockstep-timeout-s", "5.0"]


_EVENT_LINE = re.compile(r"^\[\s*-?[0-9.]+ s\] ", re.M)


def _log_complete(r: FlightResult) -> None:
    """The MCAP log holds one setpoint per control step and every event the companion printed
    (no data lost)."""
    assert r.log_path is not None
    log = read_log(r.log_path)
    steps = int(r.estimate["steps"])
    assert steps > 1000 and len(log.get(keys.SETPOINT, [])) >= steps - 1, steps
    assert len(log.get(keys.EVENT, [])) == len(_EVENT_LINE.findall(r.companion_log))


def _nominal(r: FlightResult, rms_m: float = RIDE_THROUGH_RMS_M, follow_s: float = 7.9,
             log: bool = True) -> None:
    t = r.truth
    assert r.companion_rc == 0, r.companion_log[-3000:]
    assert r.estimate["phase"] == "done" and r.estimate["failsafe"] is None, r.estimate
    assert t["failsafe"] is None and t["offboard_losses"] == 0, t
    assert t["duration_s"] > follow_s, t
    assert t["cross_track_rms_m"] < rms_m, t
    assert t["final_mode"] == "LAND" and t["armed_at_end"] is False, t
    if log:
        _log_complete(r)


# --- a third sender ----------------------------------------------------------------------------


def _udp_socket(port: int) -> int | None:
    """Datagrams the kernel dropped at the UDP socket bound to 127.0.0.1:``port`` (its receive
    buffer was full), from /proc/net/udp; None when no socket is bound there (any more)."""
    lines = Path("/proc/net/udp").read_text().splitlines()[1:]
    want = f"0100007F:{port:04X}"
    for ln in lines:
        cols = ln.split()
        if len(cols) > 12 and cols[1] == want:
            return int(cols[-1])
    return None


def _lockstep_timeouts(sim_log: str) -> int:
    m = re.findall(r'"lockstep_timeouts": (\d+)', sim_log)
    return int(m[-1]) if m else -1



@pytest.mark.sitl
def test_spray_with_forged_heartbeats_during_a_sine_flight(tmp_path: Path) -> None:
    """From the moment the companion has pinned the vehicle and the mocap until it exits, a
    third process sprays its UDP port at 500 frames/s from its own address: random bytes, NaN
    ATTITUDE_QUATERNION, LOCAL_POSITION_NED 1000 km away, HEARTBEATs claiming system 1 disarmed
    in POSITION; the same claiming system 7. The sine flight (20 s of path following, its
    approach from 10 m included) is nominal: exit 0, no failsafe, truth RMS <= 3 cm; every
    class of rejected frame is counted in the summary (random bytes as bad frames, system 1/2
    claims as conflicting_source by message, system 7 as other_system), with one warning line
    per pinned system."""
    report = tmp_path / "sprayer.json"
    stop = tmp_path / "sprayer.stop"
    kernel_drops = 0
    with Flight(tmp_path, "sine", sim_args=LOSS_LOCKSTEP_TIMEOUT,
                companion_args=["--duration", f"{SPRAY_FOLLOW_S:g}"]) as f:
        f.start()
        assert f.companion is not None
        f.companion.wait_for(r"system 2 \(the payload's mocap\) pinned to", timeout=120)
        spray = Proc("sprayer", [sys.executable, str(DATA / "sprayer.py"), "--to",
                                 f"{HOST}:{f.companion_port}", "--rate-hz", "500",
                                 "--until-file", str(stop), "--report", str(report)], tmp_path)
        try:
            f.companion.wait_for(r"-> follow", timeout=300)
            assert spray.poll() is None, spray.text
            # until the companion's last event (its summary's counts are taken right after)
            deadline = time.monotonic() + 600
            while time.monotonic() < deadline and not re.search(r"\] exit: status",
                                                                 f.companion.text):
                kernel_drops = max(kernel_drops, _udp_socket(f.companion_port) or 0)
                time.sleep(0.05)
        finally:
            stop.touch()  # the sprayer sees it within 50 frames (0.1 s)
            spray.wait(30)
        r = f.finish(timeout=600)
    assert spray.popen.returncode == 0, spray.text
    sent = json.loads(report.read_text())
    by = sent["sent"]
    wall = float(sent["wall_s"])
    print(f"\nspray: kernel drops at the companion's socket {kernel_drops}, plant lockstep "
          f"timeouts {_lockstep_timeouts(r.sim_log)}")
    assert sent["total"] / wall > 400, sent  # the rate held (a loaded machine: within 20 %)
    _nominal(r, rms_m=SPRAY_RMS_M, follow_s=SPRAY_FOLLOW_S - 0.1)
    est = r.estimate
    src = est["sources"]
    conf = src["conflicting_by_message"]
    # every frame that claimed a pinned system from the sprayer's address was dropped (but
    # those sent after the companion took its summary, before the sprayer saw the stop file:
    # 0.05 s of polling and at most 50 frames, about 9 of each class, and the test's delay in
    # reading the companion's output)
    for cls, sent_cls in (("1:HEARTBEAT", "heartbeat_disarmed_sys1"),
                          ("1:ATTITUDE_QUATERNION", "attitude_nan_sys1"),
                          ("1:LOCAL_POSITION_NED", "far_position_sys1"),
                          ("2:LOCAL_POSITION_NED", "far_position_sys2")):
        assert 0 <= by[sent_cls] - conf.get(cls, 0) <= MAX_SENT_AFTER_EXIT, (cls, conf, by)
    assert src["conflicting_source"] == sum(conf.values())
    assert est["link"]["conflicting_source"] == src["conflicting_source"]
    strangers = (by["heartbeat_disarmed_sys7"] + by["attitude_nan_sys7"]
                 + by["far_position_sys7"])
    # every stranger's frame was seen and set aside (as above for the last ones)
    assert 0 <= strangers - src["other_system"] <= 3 * MAX_SENT_AFTER_EXIT, (src, by)
    assert est["link"]["bad_frames"] >= 0.9 * by["random_bytes"], (est["link"], by)
    # none of it reached the estimator: it saw no NaN and no 1000 km jump
    assert sum(est["adapter_rejected"].values()) == 0, est["adapter_rejected"]
    warnings = re.findall(r"warning: .*claiming system (\d)", r.companion_log)
    assert sorted(warnings) == ["1", "2"], warnings
    assert "vehicle left OFFBOARD" not in r.companion_log
    print(f"\nspray: {sent['total']} frames in {wall:.1f} s ({sent['total'] / wall:.0f}/s); "
          f"conflicting_source {src['conflicting_source']}, other_system "
          f"{src['other_system']}, bad_frames {est['link']['bad_frames']}; datagrams the kernel "
          f"dropped at the companion's socket {kernel_drops}; plant lockstep timeouts "
          f"{_lockstep_timeouts(r.sim_log)}; truth RMS "
          f"{r.truth['cross_track_rms_m'] * 100:.2f} cm over {r.truth['duration_s']:.1f} s")


# --- serial and TCP links ----------------------------------------------------------------------


class PtyRelay:
    """Two pseudo-terminal pairs and a thread that copies bytes between their master ends, as
    a serial cable does; :meth:`noise` puts a burst of random bytes on both directions. The
    slave ends (``plant_port``, ``companion_port``) are what the two processes open as serial
    devices. What a pty cannot take at once waits in the relay (a USB serial adapter's buffer):
    no byte is lost but to the noise."""

    def __init__(self) -> None:
        self._m1, self._s1 = os.openpty()
        self._m2, self._s2 = os.openpty()
        for fd in (self._s1, self._s2):
            tty.setraw(fd)  # no echo, no line discipline before the processes configure them
        for fd in (self._m1, self._m2):
            os.set_blocking(fd, False)
        self.plant_port = os.ttyname(self._s1)
        self.companion_port = os.ttyname(self._s2)
        self.forwarded = 0
        self.noise_bytes = 0
        self._out: dict[int, bytearray] = {self._m1: bytearray(), self._m2: bytearray()}
        self._noise: list[bytes] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="pty-relay", daemon=True)

    def noise(self, n_bytes: int, seed: int = 5) -> None:
        rng = random.Random(seed)
        with self._lock:
            self._noise.append(bytes(rng.getrandbits(8) for _ in range(n_bytes)))

    def _run(self) -> None:
        pair = {self._m1: self._m2, self._m2: self._m1}
        while not self._stop.is_set():
            writable = [fd for fd, buf in self._out.items() if buf]
            ready, can_write, _ = select.select(list(pair), writable, [], 0.05)
            with self._lock:
                bursts, self._noise = self._noise, []
            for b in bursts:
                for fd in pair:
                    self._out[fd] += b  # between two reads: it may cut a frame in two
                    self.noise_bytes += len(b)
            for fd in ready:
                try:
                    data = os.read(fd, 65536)
                except (BlockingIOError, OSError):
                    continue
                self.forwarded += len(data)
                self._out[pair[fd]] += data
            for fd in can_write:
                buf = self._out[fd]
                try:
                    n = os.write(fd, bytes(buf[:65536]))
                except (BlockingIOError, OSError):
                    continue
                del buf[:n]

    def __enter__(self) -> PtyRelay:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5)
        for fd in (self._m1, self._s1, self._m2, self._s2):
            with contextlib.suppress(OSError):
                os.close(fd)


#: serial line noise during path following [bytes, each direction]
NOISE_BYTES = 4096


@pytest.mark.sitl
def test_serial_link_with_line_noise(tmp_path: Path) -> None:
    """The same flight over UDP and over a serial line at 921600 baud (a pseudo-terminal pair
    with a relay; ``serial:PORT:BAUD`` on the plant, ``PORT:BAUD`` on the companion), with
    4 kB of random bytes on both directions as path following starts: the serial flight is
    nominal (exit 0, no failsafe, no offboard loss) and its truth RMS is within 20 % of the
    UDP flight's; the noise is counted as bad frames."""
    udp = tmp_path / "udp"
    udp.mkdir()
    with Flight(udp, MISSION, sim_args=LOSS_LOCKSTEP_TIMEOUT) as f:
        f.start()
        ref = f.finish(timeout=300)
    _nominal(ref)
    ser = tmp_path / "serial"
    ser.mkdir()
    with PtyRelay() as relay, Flight(
            ser, MISSION,
            sim_args=[*LOSS_LOCKSTEP_TIMEOUT, "--mavlink", f"serial:{relay.plant_port}:921600"],
            companion_args=["--connect", f"{relay.companion_port}:921600"]) as f:
        f.start()
        assert f.companion is not None
        f.companion.wait_for(r"-> follow", timeout=300)
        relay.noise(NOISE_BYTES)
        r = f.finish(timeout=300)
    _nominal(r)
    assert relay.noise_bytes == 2 * NOISE_BYTES and relay.forwarded > 1_000_000
    assert "pinned to /dev/pts/" in r.companion_log
    link = r.estimate["link"]
    assert link["bad_frames"] > 0 and link["rx_datagrams"] == 0, link
    rms_udp, rms_ser = ref.truth["cross_track_rms_m"], r.truth["cross_track_rms_m"]
    assert abs(rms_ser - rms_udp) <= 0.2 * rms_udp, (rms_ser, rms_udp)
    print(f"\nserial 921600 baud with {NOISE_BYTES} B of noise each way: truth RMS "
          f"{rms_ser * 100:.3f} cm (UDP {rms_udp * 100:.3f} cm, {rms_ser / rms_udp - 1:+.1%}); "
          f"companion bad_frames {link['bad_frames']}; plant lockstep timeouts "
          f"{_lockstep_timeouts(r.sim_log)}; wall "
          f"{r.wall_s:.1f} s (UDP {ref.wall_s:.1f} s)")


def _wait_listening(port: int, proc: Proc, timeout_s: float = 120.0) -> None:
    """Until something accepts TCP connections on ``port`` (the probe connection is closed at
    once; both ends take a client that leaves as a normal event)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.tail()
        with contextlib.suppress(OSError), socket.create_connection((HOST, port), timeout=1):
            return
        time.sleep(0.2)
    raise AssertionError(f"nothing listening on {port}:\n{proc.tail()}")


@pytest.mark.sitl
@pytest.mark.parametrize("server", ["plant", "companion"])
def test_tcp_flight(tmp_path: Path, server: str) -> None:
    """The flight over TCP, the plant as the server (``tcpin:``) and the companion as the
    client (``tcp:``), and the other way round: nominal (exit 0, truth RMS < 2 cm)."""
    port = free_tcp_port()
    listen, connect = f"tcpin:{HOST}:{port}", f"tcp:{HOST}:{port}"
    sim_url, comp_url = (listen, connect) if server == "plant" else (connect, listen)
    with Flight(tmp_path, MISSION, sim_args=["--mavlink", sim_url],
                companion_args=["--connect", comp_url]) as f:
        if server == "plant":
            f.start_sim()
            assert f.sim is not None
            _wait_listening(port, f.sim)
            f.start_companion()
        else:
            f.start_companion()
            assert f.companion is not None
            _wait_listening(port, f.companion)
            f.start_sim()
        r = f.finish(timeout=300)
    _nominal(r)
    assert r.estimate["link"]["rx_datagrams"] == 0 and r.estimate["link"]["rx_messages"] > 10_000
    print(f"\nTCP, {server} listening: truth RMS {r.truth['cross_track_rms_m'] * 100:.3f} cm")


# --- start order, restarts, a second companion -------------------------------------------------


@pytest.mark.sitl
def test_companion_started_long_before_the_plant(tmp_path: Path) -> None:
    """The companion listens 10 s (wall) before the plant starts: it waits for the vehicle
    (its connect timeout is 30 s) and the flight is nominal."""
    with Flight(tmp_path, MISSION) as f:
        comp = f.start_companion()
        comp.wait_for(r"start: mission", timeout=120)
        time.sleep(10.0)
        assert comp.poll() is None and "vehicle 1 heard" not in comp.text
        f.start_sim()
        r = f.finish(timeout=300)
    _nominal(r)
    print(f"\ncompanion 10 s before the plant: truth RMS "
          f"{r.truth['cross_track_rms_m'] * 100:.3f} cm")


@pytest.mark.sitl
def test_forger_heard_before_the_vehicle(tmp_path: Path) -> None:
    """A third process on loopback sends one HEARTBEAT claiming system 1 (disarmed, POSITION)
    before the plant starts: it takes the vehicle's pin (trust on first use), so the plant's own
    telemetry is dropped as conflicting_source. The companion does not wait for ever: after its
    estimate timeout it exits 5 with one line naming what was missing, and the plant was never
    armed nor sent a setpoint."""
    from pymavlink.dialects.v20 import common as M

    with Flight(tmp_path, MISSION, companion_args=["--estimate-timeout", "5"]) as f:
        comp = f.start_companion()
        comp.wait_for(r"start: mission", timeout=120)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as forger:
            forger.bind((HOST, 0))
            enc = M.MAVLink(None, srcSystem=1, srcComponent=1)
            hb = enc.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4,
                                      M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 3 << 16,
                                      M.MAV_STATE_STANDBY)
            forger.sendto(hb.pack(enc), (HOST, f.companion_port))
            comp.wait_for(r"system 1 \(the vehicle\) pinned to", timeout=60)
            f.start_sim()
            # the plant, never armed, stands until stopped
            r = f.finish(timeout=180, sim_grace_s=STANDING_PLANT_GRACE_S)
    assert r.companion_rc == 5, r.companion_log[-3000:]
    e = r.estimate
    # whichever comes first: the estimate timeout, or the link watchdog while the stream
    # requests go unanswered (they go to the forger); both end with nothing armed
    assert (e["exit_status"], e["phase"]) == (5, "estimate"), e
    assert e["failsafe"] in ("no converged estimate", "link lost"), e
    assert e["sources"]["conflicting_source"] >= 1, e["sources"]
    assert "nothing was armed" in r.companion_log, r.companion_log[-3000:]
    assert "Traceback" not in r.companion_log
    t = r.truth
    assert t["setpoints_accepted"] == 0 and not t["armed_at_end"], t
    assert t["mode_changes"] == [], t


@pytest.mark.sitl
def test_plant_restarted_with_another_system_id(tmp_path: Path) -> None:
    """The plant is killed when path following starts and a fresh one comes up on the same
    port as system 3: the companion takes nothing of system 3 for its vehicle (counted as
    other_system), hears nothing of system 1 and ends with "link lost" (exit 5) after its
    link timeout (``--link-timeout`` 5 s wall, + 5 s) without commanding anything; the fresh
    plant is never armed."""
    with Flight(tmp_path, MISSION,
                companion_args=["--link-timeout", f"{LINK_TIMEOUT_S:g}"]) as f:
        f.start()
        assert f.companion is not None
        f.companion.wait_for(r"-> follow", timeout=300)
        t_kill = time.monotonic()
        f.restart_sim(["--sysid", "3", "--payload-sysid", "4"])
        f.companion.wait_for(r"link lost", timeout=LINK_TIMEOUT_S + 20)
        dt = time.monotonic() - t_kill
        r = f.finish(timeout=300, sim_grace_s=2)
    assert r.companion_rc == 5, r.companion_log[-3000:]
    assert r.estimate["failsafe"] == "link lost", r.estimate
    assert r.estimate["sources"]["other_system"] > 0, r.estimate["sources"]
    assert dt < LINK_TIMEOUT_S + LINK_CHECK_SLACK_S, dt
    assert not re.search(r"commanding (LAND|HOLD)", r.companion_log)
    assert r.truth["armed_at_end"] is False and r.truth["offboard_losses"] == 0, r.truth
    print(f"\nplant restarted as system 3: link lost after {dt:.1f} s (wall); other_system "
          f"{r.estimate['sources']['other_system']}")


@pytest.mark.sitl
def test_plant_restarted_from_another_address(tmp_path: Path) -> None:
    """The plant sends from an ephemeral port (``udpout:``); it is killed when path following
    starts and a fresh one (system 1 again, disarmed, POSITION) comes up from another port: to
    the companion that is a stranger claiming the vehicle. Its frames are dropped and counted
    (conflicting_source, one warning line naming both addresses); nothing is heard from the
    pinned address, and the companion ends with "link lost" (exit 5) after its link timeout
    (``--link-timeout`` 5 s wall, + 5 s) without commanding anything. (A vehicle that comes back
    on its own address, as PX4 does, is followed:
    tests/test_faults.py::test_plant_restarted_mid_flight.)
    """
    with Flight(tmp_path, MISSION,
                companion_args=["--link-timeout", f"{LINK_TIMEOUT_S:g}"]) as f:
        f.start()
        assert f.companion is not None
        f.companion.wait_for(r"-> follow", timeout=300)
        t_kill = time.monotonic()
        f.restart_sim()
        f.companion.wait_for(r"link lost", timeout=LINK_TIMEOUT_S + 20)
        dt = time.monotonic() - t_kill
        r = f.finish(timeout=300, sim_grace_s=2)
    assert r.companion_rc == 5, r.companion_log[-3000:]
    assert r.estimate["failsafe"] == "link lost", r.estimate
    src = r.estimate["sources"]
    assert src["conflicting_source"] > 0 and src["conflicting_by_message"].get("1:HEARTBEAT"), src
    warn = [ln for ln in r.companion_log.splitlines() if "claiming system 1" in ln]
    assert len(warn) == 1 and f"pinned to {src['pinned']['1']}" in warn[0], warn
    assert dt < LINK_TIMEOUT_S + LINK_CHECK_SLACK_S, dt
    assert not re.search(r"commanding (LAND|HOLD)", r.companion_log)
    assert "vehicle left OFFBOARD" not in r.companion_log
    assert r.truth["armed_at_end"] is False and r.truth["offboard_losses"] == 0, r.truth
    print(f"\nplant restarted from another port: link lost after {dt:.1f} s (wall); "
          f"conflicting_source {src['conflicting_source']}")


@pytest.mark.sitl
def test_second_companion_refuses_to_take_over(tmp_path: Path) -> None:
    """The vehicle is a TCP server (``tcpin:``, every client gets the telemetry, as behind a
    MAVLink router); a second companion connects while the first is following the path. It
    hears the vehicle armed in OFFBOARD and refuses (exit 6) without sending a setpoint or a
    command; the first companion's flight is nominal."""
    port = free_tcp_port()
    url = f"tcp:{HOST}:{port}"
    # 30 s of path following: the second companion's start-up fits in it on a loaded machine
    with Flight(tmp_path, MISSION, sim_args=["--mavlink", f"tcpin:{HOST}:{port}"],
                companion_args=["--connect", url, "--duration", "30"]) as f:
        f.start_sim()
        assert f.sim is not None
        _wait_listening(port, f.sim)
        first = f.start_companion()
        first.wait_for(r"-> follow", timeout=300)
        second = Proc("second-companion", [
            *f.companion_argv()[:1], "--connect", url, "--mission", str(f.mission),
            "--lockstep", "--no-zenoh", "--no-log", "--quiet",
            "--summary-json", str(tmp_path / "second.json")], tmp_path)
        rc2 = second.wait(120)
        assert "follow -> " not in first.text, "path following ended before the second " \
            "companion was done: its start-up took longer than 30 s"
        r = f.finish(timeout=300)
    assert rc2 == 6, second.text[-3000:]
    # the refusing companion never drove the plant's clock, so it does not release it: its
    # release once let the plant run free in real time beside the first companion's lockstep
    # (on a loaded machine its setpoints then came late and it failed safe); the one release
    # can only be the first companion's, at its exit (over TCP it may come after the plant,
    # done with the disarmed vehicle, has stopped reading: then none); the companions' own
    # part is tests/test_lockstep_release.py
    clock = [json.loads(m) for m in re.findall(r"^tpf-sim: clock (\{.*\})$", r.sim_log, re.M)]
    assert clock and clock[-1]["lockstep_releases"] <= 1, r.sim_log[-1500:]
    _nominal(r)
    s2 = json.loads((tmp_path / "second.json").read_text())
    assert s2["phase"] == "connect" and "already armed" in s2["failsafe"], s2
    # only heartbeats went out: no setpoint, no command (a COMMAND_LONG would show as tx)
    assert s2["link"]["tx_messages"] <= 3, s2["link"]
    assert re.search(r"refused: vehicle 1 is already armed \(mode OFFBOARD\)", second.text)
    print(f"\nsecond companion: refused ({s2['failsafe']}); sent {s2['link']['tx_messages']} "
          f"messages; the first flew on: truth RMS {r.truth['cross_track_rms_m'] * 100:.3f} cm")


# --- a full disk -------------------------------------------------------------------------------


@contextlib.contextmanager
def _companion_with_small_disk(f: Flight, disk: Any) -> Iterator[None]:
    orig = f.companion_argv

    def argv() -> list[str]:
        return disk.argv(orig())

    f.companion_argv = argv  # type: ignore[method-assign]
    yield


@pytest.mark.sitl
def test_disk_full_while_logging(tmp_path: Path) -> None:
    """The companion's flight log is on a 1 MB disk, full a few seconds into the flight: the
    flight is nominal (exit 0, truth RMS < 2 cm); one warning line says where the log stopped
    (messages kept, last t_s) and so does the summary (``log_stopped``); the file reads back up
    to there, every step before it whole."""
    with small_disk(tmp_path, 1024 * 1024) as disk:
        log_path = disk.path / "flight.mcap"
        with Flight(tmp_path, MISSION) as f, _companion_with_small_disk(f, disk):
            f.log_path = log_path
            f.start()
            r = f.finish(timeout=300)
        _nominal(r, log=False)  # the log is the point: below
        st = r.estimate["log_stopped"]
        assert st is not None and st["error"] in ("No space left on device", "File too large")
        assert st["messages_dropped"] > 1000 and st["messages_kept"] > 1000, st
        lines = [ln for ln in r.companion_log.splitlines() if "logging stopped after" in ln]
        assert len(lines) == 1 and f"after {st['messages_kept']} messages" in lines[0], lines
        log = read_log(log_path)
        n = sum(len(v) for topic, v in log.items() if topic != CLOCK_TOPIC)
        assert n == st["messages_kept"], (n, st)
        t_sp = [m["t_s"] for m in log[keys.SETPOINT]]
        assert max(t_sp) <= st["last_t_s"] + 1e-9 and st["last_t_s"] - max(t_sp) < 0.05, st
        gaps = [b - a for a, b in itertools.pairwise(t_sp)]
        assert max(gaps) < 0.011, max(gaps)  # every control step up to there (200 Hz)
    print(f"\ndisk full ({disk.how}): the log stopped at t = {st['last_t_s']:.2f} s after "
          f"{st['messages_kept']} messages ({st['messages_dropped']} dropped); flight nominal, "
          f"truth RMS {r.truth['cross_track_rms_m'] * 100:.3f} cm")
