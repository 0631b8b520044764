"""Hardening, in process: source pinning (the pure state machine, then the transport and the
vehicle link fed real MAVLink bytes as datagrams from two addresses), serial connection strings
with their baud rate, and a flight log whose disk fills up (a real tmpfs, or a file-size limit).

The flights (a sprayer beside a lockstep flight, serial and TCP links, two companions, a
restarted plant, a full disk) are in tests/test_hardening_sitl.py.
"""

from __future__ import annotations

import asyncio
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from tests.hardening_helpers import small_disk
from tpf_offboard.companion.vehicle import CommandFailed, VehicleLink
from tpf_offboard.mavlink.transport import (
    MavLink,
    SourcePins,
    format_address,
    mavlink2,
    parse_url,
    signing_timestamp_now,
)
from tpf_offboard.telemetry.flightlog import read_log

M = mavlink2
VEHICLE = ("127.0.0.1", 40001)
MOCAP = ("127.0.0.1", 40002)
FORGER = ("127.0.0.1", 50000)
OFFBOARD = 6 << 16
POSITION = 3 << 16
KEY = bytes(range(32))


@pytest.mark.unit
def test_pins_are_a_state_machine() -> None:
    pins = SourcePins(frozenset({1, 2}))
    assert pins.check(9, FORGER) == "free"  # not pinned: anyone may speak as system 9
    assert pins.check(1, VEHICLE) == "pinned"
    assert pins.check(1, VEHICLE) == "same"
    assert pins.check(1, FORGER) == "conflict"
    assert pins.pins == {1: VEHICLE}
    assert pins.check(2, MOCAP) == "pinned"  # each system has its own pin
    assert pins.check(2, VEHICLE) == "conflict"
    assert pins.check(1, FORGER, signed=True) == "moved"  # a good signature moves it
    assert pins.pins == {1: FORGER, 2: MOCAP}
    assert pins.check(1, VEHICLE) == "conflict"
    assert format_address(VEHICLE) == "127.0.0.1:40001"
    assert format_address(("serial", "/dev/ttyACM0")) == "/dev/ttyACM0"


@pytest.mark.unit
def test_serial_connection_strings_carry_the_baud_rate() -> None:
    for url, path, baud in [("/dev/ttyACM0:921600", "/dev/ttyACM0", 921600),
                            ("serial:/dev/ttyACM0:921600", "/dev/ttyACM0", 921600),
                            ("serial:/dev/ttyUSB1", "/dev/ttyUSB1", 57600),
                            ("/dev/ttyS0", "/dev/ttyS0", 57600),
                            # a by-path name: its last ':' segment is not a baud rate
                            ("/dev/serial/by-path/pci-0000:00:14.0-usb-0:1.4:1.0",
                             "/dev/serial/by-path/pci-0000:00:14.0-usb-0:1.4:1.0", 57600)]:
        ep = parse_url(url)
        assert (ep.kind, ep.host, ep.baud) == ("serial", path, baud), url
    assert parse_url("/dev/ttyACM0", 115200).baud == 115200
    assert str(parse_url("serial:/dev/ttyACM0:921600")) == "/dev/ttyACM0 at 921600 baud"


class Frames:
    """Real MAVLink 2 frames of the vehicle (1), the payload's mocap (2) and a stranger (7)."""

    def __init__(self, key: bytes | None = None) -> None:
        self.enc: dict[tuple[int, int], Any] = {}
        self.key = key

    def _e(self, sysid: int, compid: int) -> Any:
        e = self.enc.get((sysid, compid))
        if e is None:
            e = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
            if self.key is not None:
                e.signing.secret_key = self.key
                e.signing.sign_outgoing = True
                e.signing.timestamp = signing_timestamp_now()
            self.enc[(sysid, compid)] = e
        return e

    def heartbeat(self, sysid: int, armed: bool, mode: int) -> bytes:
        e = self._e(sysid, 1)
        flags = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if armed
                                                       else 0)
        return bytes(e.heartbeat_encode(2, 12, flags, mode, 4).pack(e))

    def attitude(self, sysid: int, t_ms: int, nan: bool = False) -> bytes:
        e = self._e(sysid, 1)
        q = [math.nan] * 4 if nan else [1.0, 0.0, 0.0, 0.0]
        return bytes(e.attitude_quaternion_encode(t_ms, *q, 0.0, 0.0, 0.0).pack(e))

    def position(self, sysid: int, t_ms: int, x_m: float) -> bytes:
        e = self._e(sysid, 197)
        return bytes(e.local_position_ned_encode(t_ms, x_m, 0.0, -1.0, 0, 0, 0).pack(e))


def _companion_link(key: bytes | None = None) -> tuple[MavLink, VehicleLink, list[Any],
                                                       list[tuple[str, str]]]:
    link = MavLink(parse_url("udpin:127.0.0.1:0"), 245, 191, signing_key=key)
    link.peer_system = 1
    link.queue_messages = False
    vl = VehicleLink(link, 1, 1, 2)
    vl.pin_sources()
    telemetry: list[Any] = []
    notices: list[tuple[str, str]] = []
    vl.on_telemetry.append(telemetry.append)
    vl.on_notice.append(lambda kind, text: notices.append((kind, text)))
    return link, vl, telemetry, notices


@pytest.mark.unit
def test_forged_frames_from_another_address_change_nothing() -> None:
    """The vehicle flies in OFFBOARD from one address, the mocap speaks for the payload from
    another; a forger's HEARTBEAT (disarmed, POSITION), NaN attitude and far-away position from
    a third address are dropped before the vehicle link sees them, counted by message, reported
    in one warning line per system; the vehicle's state and the reply address stay."""
    link, vl, telemetry, notices = _companion_link()
    f = Frames()
    link._datagram(f.heartbeat(1, True, OFFBOARD) + f.attitude(1, 10), VEHICLE)
    link._datagram(f.position(2, 10, 0.5), MOCAP)
    assert vl.status.armed and vl.status.custom_mode == OFFBOARD
    assert link.peer == VEHICLE and len(telemetry) == 2
    for i in range(100):
        link._datagram(f.heartbeat(1, False, POSITION), FORGER)
        link._datagram(f.attitude(1, 20 + i, nan=True) + f.position(1, 20 + i, 1e6), FORGER)
        link._datagram(f.position(2, 20 + i, 1e6), FORGER)
        link._datagram(f.heartbeat(7, False, POSITION), FORGER)  # a stranger: not pinned
    assert vl.status.armed and vl.status.custom_mode == OFFBOARD and vl.status.heartbeats == 1
    assert link.peer == VEHICLE
    assert len(telemetry) == 2
    c = link.counters
    assert c.conflicting_source == 400 and vl.stats.other_system == 100
    assert dict(link.conflicts) == {"1:HEARTBEAT": 100, "1:ATTITUDE_QUATERNION": 100,
                                    "1:LOCAL_POSITION_NED": 100, "2:LOCAL_POSITION_NED": 100}
    assert c.rx_messages == 3 + 100  # the vehicle's, the mocap's, the stranger's
    kinds = [k for k, _ in notices]
    assert kinds == ["link", "link", "warning", "warning"], notices
    assert "system 1 (the vehicle) pinned to 127.0.0.1:40001" in notices[0][1]
    assert "HEARTBEAT claiming system 1" in notices[2][1] and "127.0.0.1:50000" in notices[2][1]
    # the vehicle goes on as before
    link._datagram(f.heartbeat(1, True, OFFBOARD) + f.attitude(1, 200), VEHICLE)
    assert vl.status.heartbeats == 2 and len(telemetry) == 3 and link.peer == VEHICLE


@pytest.mark.unit
def test_the_slow_parser_pins_too() -> None:
    """Datagrams the fast decoder leaves to pymavlink (here: a bad frame in front) are pinned
    the same way."""
    link, vl, _telemetry, _ = _companion_link()
    f = Frames()
    link._datagram(f.heartbeat(1, True, OFFBOARD), VEHICLE)
    link._datagram(b"\x00garbage" + f.heartbeat(1, False, POSITION), FORGER)
    assert link.counters.conflicting_source == 1 and link.counters.bad_frames >= 1
    assert vl.status.armed and vl.status.heartbeats == 1


@pytest.mark.unit
def test_allow_any_source_is_todays_behaviour() -> None:
    link = MavLink(parse_url("udpin:127.0.0.1:0"), 245, 191)
    link.peer_system = 1
    vl = VehicleLink(link, 1, 1, 2)  # no pin_sources(): --allow-any-source
    f = Frames()
    link._datagram(f.heartbeat(1, True, OFFBOARD), VEHICLE)
    link._datagram(f.heartbeat(1, False, POSITION), FORGER)
    assert not vl.status.armed and link.peer == FORGER  # what a forger did before the pins
    assert link.counters.conflicting_source == 0


@pytest.mark.unit
def test_signed_link_a_signed_frame_moves_the_pin_an_unsigned_heartbeat_does_not() -> None:
    link, vl, _, notices = _companion_link(KEY)
    good = Frames(KEY)
    link._datagram(good.heartbeat(1, True, OFFBOARD), VEHICLE)
    assert link.pins is not None and link.pins.pins[1] == VEHICLE
    # unsigned HEARTBEATs pass the signature check (as PX4's), but not the pin
    link._datagram(Frames().heartbeat(1, False, POSITION), FORGER)
    assert vl.status.armed and link.counters.conflicting_source == 1
    assert link.counters.unsigned_accepted == 1
    # the vehicle re-routed: its signed frames from the new address move the pin and the reply
    new = ("127.0.0.1", 40009)
    link._datagram(good.heartbeat(1, True, OFFBOARD), new)
    assert link.pins.pins[1] == new and link.peer == new and vl.status.heartbeats == 2
    assert any("moved from 127.0.0.1:40001 to 127.0.0.1:40009" in t for _, t in notices)


# --- a full disk under the flight log ----------------------------------------------------------

_WRITER = """
import json, os, sys, time
from tpf_offboard.telemetry.flightlog import FlightLogWriter
from tpf_offboard.telemetry.schemas import EventMsg
stopped = []
with FlightLogWriter(sys.argv[1], flush_interval_s=0.05) as log:
    log.on_error = stopped.append
    for i in range(4000):
        # random text: the chunks are compressed, and repeated text would not fill the disk
        log.write("events", EventMsg(i * 0.01, "info", os.urandom(100).hex()))
        if i % 100 == 99:
            log.flush()
after = log.stopped
print(json.dumps({"reported": len(stopped), "kept": after.messages_kept if after else None,
                  "last_t_s": after.last_t_s if after else None,
                  "error": after.error if after else None, "dropped": log.dropped,
                  "described": after.describe() if after else None}))
"""


@pytest.mark.sitl
def test_disk_full_stops_the_log_not_the_writer(tmp_path: Path) -> None:
    """4000 events of ~0.3 kB into a log on a 256 kB disk: the writer stops logging at the
    first failed write, says once where (messages kept, last t_s, the OS's error), drops the
    rest (counted) and closes without raising; the file reads back up to exactly there."""
    with small_disk(tmp_path, 256 * 1024) as disk:
        log_path = disk.path / "flight.mcap"
        p = subprocess.run(disk.argv([sys.executable, "-c", _WRITER, str(log_path)]),
                           capture_output=True, text=True, timeout=120)
        assert p.returncode == 0, p.stderr
        r = json.loads(p.stdout.strip().splitlines()[-1])
        assert r["reported"] == 1 and r["kept"] is not None, (r, disk.how)
        assert r["error"] in ("No space left on device", "File too large"), r
        assert 100 <= r["kept"] < 4000 and r["kept"] + r["dropped"] == 4000, r
        events = read_log(log_path)["events"]
        assert len(events) == r["kept"], (len(events), r)
        assert math.isclose(events[-1]["t_s"], r["last_t_s"], abs_tol=1e-9), r
        assert f"logging stopped after {r['kept']} messages" in r["described"]
    print(f"\ndisk full ({disk.how}): log kept {r['kept']} of 4000 messages, up to t = "
          f"{r['last_t_s']:.2f} s; {r['dropped']} dropped; {r['error']}")



_SWEEP = """
import json, os, resource, signal, sys
from tpf_offboard.telemetry.flightlog import CLOCK_TOPIC, FlightLogWriter, read_log
from tpf_offboard.telemetry.schemas import EventMsg
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG
folder, first, last, step = sys.argv[1], *map(int, sys.argv[2:])
out = []
for limit in range(first, last, step):
    path = os.path.join(folder, f"{limit}.mcap")
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.RLIM_INFINITY))
    with FlightLogWriter(path, flush_interval_s=3600) as log:
        for i in range(200):
            # eight channels: each flush writes a chunk, then eight message indexes after it
            log.write(f"events/{i % 8}", EventMsg(i * 0.01, "info", os.urandom(40).hex()))
            if i % 20 == 19:
                log.flush()
    resource.setrlimit(resource.RLIMIT_FSIZE, (resource.RLIM_INFINITY, resource.RLIM_INFINITY))
    kept = log.stopped.messages_kept if log.stopped else None
    out.append([limit, kept, sum(len(v) for k, v in read_log(path).items() if k != CLOCK_TOPIC)])
print(json.dumps(out))
"""


@pytest.mark.sitl
def test_a_flush_that_fails_anywhere_leaves_exactly_the_kept_messages(tmp_path: Path) -> None:
    """The file-size limit swept byte by byte over a range of flushes (each a chunk and then
    its message indexes): wherever the write fails, in a chunk or in the indexes after a whole
    chunk, the file reads back exactly the ``messages_kept`` reported, whole flushes of 20."""
    p = subprocess.run([sys.executable, "-c", _SWEEP, str(tmp_path), "1500", "9000", "7"],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    rows = json.loads(p.stdout.strip().splitlines()[-1])
    assert len(rows) > 1000
    wrong = [r for r in rows if r[1] is None or r[1] != r[2] or r[1] % 20]
    assert not wrong, wrong[:10]
    assert len({r[1] for r in rows}) >= 3, rows  # the sweep crossed several flushes


@pytest.mark.unit
@pytest.mark.parametrize("option, value", [("--link-timeout", "-1"), ("--link-timeout", "0"),
                                           ("--estimate-timeout", "nan"),
                                           ("--duration", "inf")])
def test_companion_refuses_a_bad_number_of_seconds(option: str, value: str) -> None:
    """One line naming the option and the value, exit 2, before any socket is opened."""
    import argparse
    import contextlib
    import io

    from tpf_offboard.companion.app import add_fly_arguments, fly_main

    ap = argparse.ArgumentParser()
    add_fly_arguments(ap)
    mission = Path(__file__).resolve().parent.parent / "missions" / "circle.yaml"
    args = ap.parse_args(["--connect", "udpin:127.0.0.1:0", "--mission", str(mission),
                          "--no-log", "--no-zenoh", option, value])
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = fly_main(args)
    assert rc == 2
    assert err.getvalue().strip().splitlines() == [
        f"tpf-offboard: error: {option} must be a positive number of seconds, not "
        f"{float(value)}"]


@pytest.mark.unit
def test_an_unanswered_command_is_resent_and_the_log_says_so() -> None:
    """A COMMAND_LONG that no COMMAND_ACK answers is resent after each timeout, and each
    resend is announced (the companion logs it: a lost LAND command's retry came 10 s of wall
    time later in lockstep, with nothing in the log); after the last try it fails."""
    link = MavLink(parse_url("udpin:127.0.0.1:0"), 245, 191)
    vl = VehicleLink(link, 1, 1, 2)
    vl.command_timeout_s = 0.01  # nothing will answer
    resends: list[tuple[int, int, int]] = []
    vl.on_command_retry.append(lambda *a: resends.append(a))
    with pytest.raises(CommandFailed, match="no COMMAND_ACK after 3 tries"):
        asyncio.run(vl.command(M.MAV_CMD_DO_SET_MODE, 1.0, retries=2))
    assert resends == [(M.MAV_CMD_DO_SET_MODE, 2, 3), (M.MAV_CMD_DO_SET_MODE, 3, 3)]
