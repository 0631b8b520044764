"""MAVLink 2 signing: ``--signing-key FILE`` on the plant and the companion.

In process: signed frames pass, unsigned / wrong-key / replayed / tampered frames are rejected
and counted, HEARTBEAT and RADIO_STATUS pass unsigned; the key file formats and their errors.
SITL: two signed flights with a forging third process (``tests/data/forger.py``), unsigned and
with a wrong key: one tries to disarm / LAND / cut the thrust of the vehicle, the other feeds the
companion false telemetry and lockstep markers. Every forged frame is refused and counted, and
the flight is the nominal one.
"""

from __future__ import annotations

import asyncio
import json
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from tests.sitl_helpers import DATA, HOST, Flight, FlightResult
from tpf_offboard.mavlink.transport import (
    MavLink,
    SigningKeyError,
    load_signing_key,
    mavlink2,
    open_link,
    parse_url,
)

M = mavlink2
KEY = bytes(range(32))
NOMINAL_RMS_M = 0.02


def _signed_frames(key: bytes, n: int) -> list[bytes]:
    out: list[bytes] = []
    link = MavLink(parse_url("udpout:127.0.0.1:9"), 1, 1, signing_key=key)
    link._write = out.append  # type: ignore[method-assign, assignment]
    for i in range(n):
        link.send(link.mav.command_long_encode(1, 1, 400, i, 0, 21196, 0, 0, 0, 0, 0))
    return out


def _rx(key: bytes | None) -> tuple[MavLink, list[Any]]:
    rx = MavLink(parse_url("udpin:127.0.0.1:0"), 1, 1, signing_key=key)
    got: list[Any] = []
    rx.add_callback(got.append)
    return rx, got


def _feed(rx: MavLink, frames: list[bytes]) -> None:
    for fr in frames:
        rx._datagram(fr, ("127.0.0.1", 5555))


def test_signed_frames_pass_and_forgeries_are_counted() -> None:
    rx, got = _rx(KEY)
    good = _signed_frames(KEY, 50)
    _feed(rx, good)
    assert len(got) == 50 and all(m.get_signed() for m in got)
    assert rx.counters.signed_ok == 50 and rx.counters.signing_rejected == 0
    # replay: the same 50 frames again, and the newest one once more
    _feed(rx, good + good[-1:])
    assert len(got) == 50 and rx.counters.signing_rejected == 51
    # a wrong key, unsigned, and a signed frame with a flipped signature byte
    _feed(rx, _signed_frames(os.urandom(32), 20))
    plain = M.MAVLink(None, 245, 191)
    _feed(rx, [bytes(plain.command_long_encode(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)
                     .pack(plain))] * 10)
    tampered = bytearray(_signed_frames(KEY, 1)[0])
    tampered[-1] ^= 0x01
    _feed(rx, [bytes(tampered)])
    assert len(got) == 50
    assert rx.counters.signing_rejected == 51 + 20 + 10 + 1
    assert rx.counters.bad_frames == 0  # signing rejections are counted apart
    # HEARTBEAT and RADIO_STATUS unsigned pass (as PX4); other unsigned do not
    plain = M.MAVLink(None, 7, 1)
    hb = bytes(plain.heartbeat_encode(2, 12, 0, 0, 4).pack(plain))
    rs = bytes(plain.radio_status_encode(200, 190, 50, 10, 5, 0, 0).pack(plain))
    att = bytes(plain.attitude_encode(1, 0, 0, 0, 0, 0, 0).pack(plain))
    _feed(rx, [hb, rs, att])
    assert [m.get_type() for m in got[50:]] == ["HEARTBEAT", "RADIO_STATUS"]
    assert rx.counters.unsigned_accepted == 2
    assert rx.counters.signing_rejected == 83


def test_unsigned_link_ignores_signatures() -> None:
    rx, got = _rx(None)
    _feed(rx, _signed_frames(os.urandom(32), 5))
    assert len(got) == 5 and rx.counters.signing_rejected == 0


def test_forged_datagram_does_not_move_the_reply_address() -> None:
    async def run() -> None:
        async with open_link("udpin:127.0.0.1:0", 1, 1, signing_key=KEY) as rx:
            good = MavLink(parse_url(f"udpout:127.0.0.1:{rx.local_port}"), 245, 191,
                           signing_key=KEY)
            await good.start()
            bad = MavLink(parse_url(f"udpout:127.0.0.1:{rx.local_port}"), 245, 191)
            await bad.start()
            try:
                good.send(good.mav.command_long_encode(1, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0))
                await rx.recv(timeout_s=2.0)
                assert rx.peer == good.local_address
                for _ in range(5):
                    bad.send(bad.mav.heartbeat_encode(6, 8, 0, 0, 4))  # accepted unsigned...
                    bad.send(bad.mav.command_long_encode(1, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0))
                for _ in range(5):
                    await rx.recv(timeout_s=2.0)  # the 5 unsigned heartbeats
                assert rx.peer == good.local_address  # ...but never take the replies
                assert rx.counters.signing_rejected == 5
            finally:
                await good.close()
                await bad.close()

    asyncio.run(run())


def test_key_files(tmp_path: Path) -> None:
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    hexf = tmp_path / "hex.key"
    hexf.write_text(KEY.hex().upper() + "\n")
    assert load_signing_key(raw) == KEY == load_signing_key(hexf)
    for content, why in ((b"abc", "got 3 bytes"), (b"zz" * 32, "64 hex digits")):
        bad = tmp_path / "bad.key"
        bad.write_bytes(content)
        with pytest.raises(SigningKeyError, match=why):
            load_signing_key(bad)
    with pytest.raises(SigningKeyError, match="No such file"):
        load_signing_key(tmp_path / "missing.key")
    for exe, extra in (("tpf-offboard", ["--connect", "udpin:127.0.0.1:0", "--mission",
                                         "missions/circle.yaml", "--no-zenoh", "--no-log"]),
                       ("tpf-sim", [])):
        p = subprocess.run([str(Path(sys.executable).parent / exe), *extra, "--signing-key",
                            str(tmp_path / "bad.key")], capture_output=True, text=True,
                           timeout=60, cwd=Path(__file__).resolve().parent.parent)
        assert p.returncode == 2, p.stderr
        err = [ln for ln in p.stderr.splitlines() if "error" in ln]
        assert len(err) == 1 and "signing key" in err[0] and "Traceback" not in p.stderr


# --- SITL: a forging third process -------------------------------------------------------------


#: the forger's attack [s, wall] and its pace [Hz] (3 or 4 frames each time)
FORGER_S = 0.75
FORGER_RATE_HZ = 400.0
#: path following [s, plant time] of the forged flights: the forger's start-up and attack fall
#: inside it however fast the lockstep flight runs (about 2 s of wall time at 12x real time,
#: faster than any machine here has run it; checked below: the attack must meet a flight)
FORGED_FOLLOW_S = 24.0


def _link_counters(sim_log: str) -> dict[str, int]:
    m = re.findall(r"^tpf-sim: link (\{.*\})$", sim_log, re.M)
    assert m, sim_log[-2000:]
    return dict(json.loads(m[-1]))


def _signed_flight(tmp_path: Path, target: str, forger_key: bytes | None) -> tuple[
        FlightResult, int]:
    key = tmp_path / "flight.key"
    key.write_text(KEY.hex())
    args = ["--signing-key", str(key)]
    fkey = []
    if forger_key is not None:
        (tmp_path / "forger.key").write_text(forger_key.hex())
        fkey = ["--key", str(tmp_path / "forger.key")]
    report = tmp_path / "forger.json"
    with Flight(tmp_path, "short_circle", sim_args=args,
                companion_args=[*args, "--duration", str(FORGED_FOLLOW_S)],
                sim_listens=target == "vehicle") as f:
        f.start()
        assert f.companion is not None
        f.companion.wait_for(r"-> follow", timeout=60)
        port = f.sim_port if target == "vehicle" else f.companion_port
        forger = subprocess.run(
            [sys.executable, str(DATA / "forger.py"), "--to", f"{HOST}:{port}", "--target",
             target, "--seconds", f"{FORGER_S:g}", "--rate-hz", f"{FORGER_RATE_HZ:g}",
             "--report", str(report), *fkey],
            capture_output=True, text=True, timeout=30)
        assert forger.returncode == 0, forger.stderr
        assert "follow -> " not in f.companion.text, "the flight left path following before " \
            "the forger was done: raise FORGED_FOLLOW_S"
        # a hang detector, not a speed bound: under load the following takes minutes
        r = f.finish(timeout=600)
    sent = int(json.loads(report.read_text())["sent"])
    assert sent > 250
    return r, sent


def _assert_nominal(r: FlightResult) -> None:
    t = r.truth
    assert r.companion_rc == 0, r.companion_log[-3000:]
    assert r.estimate["failsafe"] is None and t["failsafe"] is None, (r.estimate, t)
    assert t["offboard_losses"] == 0 and t["duration_s"] > 7.9, t
    assert t["cross_track_rms_m"] < NOMINAL_RMS_M, t
    assert t["final_mode"] == "LAND" and t["armed_at_end"] is False, t
    assert "LAND" not in " ".join(t["mode_changes"][:-1]), t  # the only LAND is the last one


@pytest.mark.parametrize("forger_key", [None, b"\x55" * 32], ids=["unsigned", "wrong-key"])
def test_forger_cannot_disarm_the_vehicle(tmp_path: Path, forger_key: bytes | None) -> None:
    """The forger sends disarm (forced), LAND and zero-thrust setpoints to the plant for
    :data:`FORGER_S` (wall) of path following: all refused by the plant's signature check and
    counted; the flight is nominal (exit 0, truth RMS < 2 cm, no mode change but the
    companion's final LAND)."""
    r, sent = _signed_flight(tmp_path, "vehicle", forger_key)
    lc = _link_counters(r.sim_log)
    assert lc["signing_rejected"] >= sent, (lc, sent)
    _assert_nominal(r)
    print(f"\nforger -> vehicle ({'unsigned' if forger_key is None else 'wrong key'}): "
          f"{sent} sent, {lc['signing_rejected']} rejected by the plant; truth RMS "
          f"{r.truth['cross_track_rms_m'] * 100:.2f} cm")


@pytest.mark.parametrize("forger_key", [None, b"\x55" * 32], ids=["unsigned", "wrong-key"])
def test_forger_cannot_inject_telemetry(tmp_path: Path, forger_key: bytes | None) -> None:
    """The forger feeds the companion (as the vehicle and the payload) a payload 5 m off, a
    60 deg roll, far-future lockstep markers and a COMMAND_ACK for :data:`FORGER_S` of path
    following: all refused by the companion's signature check and counted; the flight is
    nominal."""
    r, sent = _signed_flight(tmp_path, "companion", forger_key)
    link = r.estimate["link"]
    assert link["signing_rejected"] >= sent, (link, sent)
    assert link["signed_ok"] > 10_000
    _assert_nominal(r)
    print(f"\nforger -> companion ({'unsigned' if forger_key is None else 'wrong key'}): "
          f"{sent} sent, {link['signing_rejected']} rejected by the companion; truth RMS "
          f"{r.truth['cross_track_rms_m'] * 100:.2f} cm")


def test_wrong_key_frames_do_not_poison_the_replay_window() -> None:
    """A forger with the wrong key speaking as the genuine sender, with timestamps far ahead:
    genuine frames sent afterwards still pass (pymavlink alone records the forged timestamp
    before it checks the signature, and then refuses every genuine frame as a replay)."""
    rx, got = _rx(KEY)
    forger = MavLink(parse_url("udpout:127.0.0.1:9"), 1, 1, signing_key=b"\x55" * 32)
    forged: list[bytes] = []
    forger._write = forged.append  # type: ignore[method-assign, assignment]
    forger.mav.signing.timestamp += 10**9  # hours ahead
    for i in range(20):
        forger.send(forger.mav.command_long_encode(1, 1, 400, i, 0, 21196, 0, 0, 0, 0, 0))
    _feed(rx, forged)
    _feed(rx, _signed_frames(KEY, 10))
    assert len(got) == 10 and rx.counters.signing_rejected == 20
