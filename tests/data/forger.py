"""A forging MAVLink sender for tests/test_signing.py (a third process on loopback).

    python tests/data/forger.py --to 127.0.0.1:PORT --as-system 1 --target vehicle|companion
        [--key FILE] --seconds S --rate-hz R --report FILE.json

``--target vehicle``: tries to take the vehicle: COMMAND_LONG disarm (forced, 21196), DO_SET_MODE
LAND, zero-thrust SET_ATTITUDE_TARGET. ``--target companion``: tries to feed the companion false
telemetry as the vehicle (system 1) and the payload (system 2): ODOMETRY 5 m off, attitude
rolled 60 deg, a lockstep marker far in the future, a COMMAND_ACK. Without ``--key`` the frames
are unsigned; with it, signed with that (wrong) key. Writes how many frames it sent.
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as M

NAN_COV = [math.nan] + [0.0] * 20


def _encoder(sysid: int, compid: int, key: bytes | None) -> M.MAVLink:
    enc = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        enc.signing.secret_key = key
        enc.signing.sign_outgoing = True
        enc.signing.timestamp = int((time.time() - 1420070400) * 1e5)
    return enc


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--to", required=True)
    ap.add_argument("--target", choices=("vehicle", "companion"), required=True)
    ap.add_argument("--key", type=Path)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--rate-hz", type=float, default=200.0)
    ap.add_argument("--report", type=Path, required=True)
    a = ap.parse_args()
    host, port = a.to.rsplit(":", 1)
    key = None if a.key is None else bytes.fromhex(a.key.read_text().strip())
    gcs = _encoder(245, 191, key)
    veh = _encoder(1, 1, key)
    pay = _encoder(2, 197, key)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent = 0
    t0 = time.monotonic()
    i = 0
    while time.monotonic() - t0 < a.seconds:
        t = time.monotonic() - t0
        if a.target == "vehicle":
            msgs = [
                (gcs, gcs.command_long_encode(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)),
                (gcs, gcs.command_long_encode(1, 1, 176, 0, 1, 4, 6, 0, 0, 0, 0)),
                (gcs, gcs.set_attitude_target_encode(int(t * 1e3) + 10**6, 1, 1, 128,
                                                     [1, 0, 0, 0], 0, 0, 0, 0.0)),
            ]
        else:
            tus = int((100 + t) * 1e6)
            msgs = [
                (pay, pay.odometry_encode(tus, 1, 1, 5, 5, -5, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0,
                                          NAN_COV, NAN_COV, 0, 6, 100)),
                (veh, veh.attitude_quaternion_encode(int(tus / 1e3), 0.866, 0.5, 0, 0, 0, 0, 0)),
                (veh, veh.timesync_encode(0, int(1e12) + i)),
                (veh, veh.command_ack_encode(176, 0)),
            ]
        for enc, m in msgs:
            sock.sendto(bytes(m.pack(enc)), (host, int(port)))
            sent += 1
        i += 1
        time.sleep(1.0 / a.rate_hz)  # a paced sender: nothing to await
    a.report.write_text(json.dumps({"sent": sent}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
