"""Micro-benchmark of MAVLink parsing and packing: tpf_offboard.mavlink.codec vs pymavlink.

Prints us per message for the telemetry the plant sends every control period (parsed by the
companion as one datagram) and for packing each message type.

    .venv/bin/python scripts/bench_codec.py [--repeat N]
"""

from __future__ import annotations

import argparse
import math
import timeit
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from tpf_offboard.mavlink import codec
from tpf_offboard.mavlink.transport import MavLink, parse_url


def _messages(mav: Any) -> list[Any]:
    """One period of plant telemetry (as sim/telemetry.py sends it) and a setpoint."""
    q = [0.99, 0.01, -0.02, 0.1]
    cov = [0.01] * 21
    return [
        mav.highres_imu_encode(123456789, 0.1, -0.2, -9.8, 0.01, 0.02, 0.03, 0.2, 0.0, 0.4,
                               1013.0, 0.0, 12.0, 25.0, 0x1FFF),
        mav.attitude_quaternion_encode(123456, *q, 0.01, 0.02, 0.03),
        mav.local_position_ned_encode(123456, 1.0, 2.0, -0.7, 0.1, 0.2, 0.0),
        mav.odometry_encode(123456789, 1, 12, 1.0, 2.0, -0.7, q, 0.1, 0.2, 0.0, 0.01, 0.02,
                            0.03, cov, cov, 0, 0, 100),
        mav.odometry_encode(123456789, 1, 12, 1.0, 2.0, -1.1, [1.0, 0, 0, 0], 0.1, 0.2, 0.0,
                            math.nan, math.nan, math.nan, [math.nan] + [0.0] * 20,
                            [math.nan] + [0.0] * 20, 0, 0, 100),
        mav.heartbeat_encode(2, 12, 129, 0x00060000, 4),
        mav.set_attitude_target_encode(123456, 1, 1, 0b00000111, q, 0.1, 0.2, 0.3, 0.55),
        mav.sys_status_encode(0, 0, 0, 100, 12000, -1, -1, 0, 0, 0, 0, 0, 0),
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=20000)
    args = ap.parse_args()
    n = args.repeat
    enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    msgs = _messages(enc)
    frames = [bytes(m.pack(enc)) for m in msgs]
    datagram = b"".join(frames[:6])  # one telemetry datagram (5 telemetry + heartbeat)
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    assert len(parser.parse_buffer(datagram) or []) == 6
    assert len(codec.parse_datagram(datagram) or []) == 6

    def per_msg(fn: Any, k: int) -> float:
        return min(timeit.repeat(fn, number=n, repeat=3)) / n / k * 1e6

    print(f"{'case':<34} {'pymavlink':>10} {'codec':>8} {'speed-up':>9}   [us/message]")
    rows = [("parse datagram of 6 telemetry msgs",
             per_msg(lambda: parser.parse_buffer(datagram), 6),
             per_msg(lambda: codec.parse_datagram(datagram), 6))]
    for m, fr in zip(msgs, frames, strict=True):
        rows.append((f"parse {m.get_type()}", per_msg(lambda fr=fr: parser.parse_buffer(fr), 1),
                     per_msg(lambda fr=fr: codec.parse_datagram(fr), 1)))
    for m in msgs:
        rows.append((f"pack {m.get_type()}", per_msg(lambda m=m: m.pack(enc), 1),
                     per_msg(lambda m=m: codec.pack_frame(m, enc), 1)))

    class _Sink:
        def write(self, buf: bytes) -> None:
            pass

    slow = mavlink2.MAVLink(_Sink(), 1, 1)
    fast = codec.FastEncoder(_Sink(), 1, 1)
    rows.append(("send (encoder.send) 8 msgs", per_msg(lambda: [slow.send(m) for m in msgs], 8),
                 per_msg(lambda: [fast.send(m) for m in msgs], 8)))
    # the whole link: MavLink._datagram (one callback, no queue) and MavLink.send in a batch
    links = []
    for fast_codec in (False, True):
        link = MavLink(parse_url("udpin:127.0.0.1:0"), 1, 1)
        link.fast_codec = fast_codec
        link.queue_messages = False
        link.add_callback(lambda m: None)
        if not fast_codec:
            link.mav = mavlink2.MAVLink(link._writer, 1, 1)
        links.append(link)

    def rx(link: MavLink) -> None:
        link._datagram(datagram, ("127.0.0.1", 14540))

    def tx(link: MavLink) -> None:
        link._batch = []  # as inside link.batch(), without a socket
        for m in msgs[:6]:
            link.send(m)

    rows.append(("link: receive datagram of 6 msgs", per_msg(lambda: rx(links[0]), 6),
                 per_msg(lambda: rx(links[1]), 6)))
    rows.append(("link: send 6 telemetry msgs", per_msg(lambda: tx(links[0]), 6),
                 per_msg(lambda: tx(links[1]), 6)))
    for name, a, b in rows:
        print(f"{name:<34} {a:>10.2f} {b:>8.2f} {a / b:>8.1f}x")


if __name__ == "__main__":
    main()
