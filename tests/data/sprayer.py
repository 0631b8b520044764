"""A hostile third sender for tests/test_hardening_sitl.py (a process of its own on loopback).

    python tests/data/sprayer.py --to 127.0.0.1:PORT --rate-hz 500 --seconds S --report FILE.json
        [--until-file FILE]

Sprays, from its own UDP socket and in turn: random bytes, ATTITUDE_QUATERNION full of NaN
(system 1), LOCAL_POSITION_NED 1000 km away (system 2, the payload's mocap, and system 1),
HEARTBEATs claiming system 1 disarmed and in POSITION (not OFFBOARD), and the same frames
claiming system 7 (a stranger). One frame per datagram, ``--rate-hz`` datagrams per second
(paced on the wall clock), until ``--seconds`` have passed or ``--until-file`` exists. Writes how
many frames of each class it sent.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import random
import socket
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as M

#: PX4 custom_mode of POSITION (main mode 3 in byte 2)
POSITION_MODE = 3 << 16
FAR_M = 1.0e6  # 1000 km


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--to", required=True)
    ap.add_argument("--rate-hz", type=float, default=500.0)
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--until-file", type=Path)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--report", type=Path, required=True)
    a = ap.parse_args()
    host, port = a.to.rsplit(":", 1)
    dest = (host, int(port))
    rng = random.Random(a.seed)
    encs = {(s, c): M.MAVLink(None, srcSystem=s, srcComponent=c)
            for s, c in ((1, 1), (2, 197), (7, 1))}

    def frames(t_ms: int) -> list[tuple[str, bytes | None]]:
        out: list[tuple[str, bytes | None]] = [("random_bytes", None)]
        for sysid in (1, 7):
            e = encs[(sysid, 1)]
            out += [
                (f"attitude_nan_sys{sysid}", e.attitude_quaternion_encode(
                    t_ms, math.nan, math.nan, math.nan, math.nan, math.nan, math.nan,
                    math.nan).pack(e)),
                (f"far_position_sys{sysid}", e.local_position_ned_encode(
                    t_ms, FAR_M, FAR_M, -FAR_M, 0, 0, 0).pack(e)),
                (f"heartbeat_disarmed_sys{sysid}", e.heartbeat_encode(
                    M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4,
                    M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, POSITION_MODE,
                    M.MAV_STATE_STANDBY).pack(e)),
            ]
        e = encs[(2, 197)]
        out.append(("far_position_sys2", e.local_position_ned_encode(
            t_ms, FAR_M, -FAR_M, -FAR_M, 0, 0, 0).pack(e)))
        return out

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent: dict[str, int] = {}
    t0 = time.monotonic()
    n = 0
    period = 1.0 / a.rate_hz
    while time.monotonic() - t0 < a.seconds:
        if a.until_file is not None and n % 50 == 0 and a.until_file.exists():
            break
        batch = frames(int((time.monotonic() - t0) * 1e3) + 10_000)
        for name, data in batch:
            if data is None:
                data = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 280)))
            # the companion not (or no longer) listening: ICMP unreachable
            with contextlib.suppress(OSError):
                sock.sendto(bytes(data), dest)
            sent[name] = sent.get(name, 0) + 1
            n += 1
            # paced: a blocking sleep is what a sender on its own does (nothing to await)
            delay = t0 + n * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
    a.report.write_text(json.dumps({"sent": sent, "total": n,
                                    "wall_s": time.monotonic() - t0}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
