"""Hostile MAVLink input, in process: >= 100,000 datagrams through the companion's whole receive
path (``MavLink._feed`` -> pymavlink parse -> ``VehicleLink._on_message`` -> ``Companion`` ->
``TelemetryAdapter`` -> ``PayloadEKF``), with control steps in between whose setpoints are
captured from the wire and decoded.

Kinds: random bytes, bit-flipped valid frames, valid frames with NaN / infinite / huge fields,
valid frames from wrong system ids, replayed (old and duplicate) timestamps, and a few good
frames so that the estimator is initialised and the control steps have something to chew on.
Asserted: no exception escapes; the estimate and every float on the wire are finite; every
rejection is counted where the path says it is (link, adapter, estimator, vehicle link).
"""

from __future__ import annotations

import asyncio
import math
from typing import Any

import numpy as np

from tests.sitl_helpers import MISSIONS
from tpf_offboard.companion.phases import Phase
from tpf_offboard.companion.runner import Companion, CompanionOptions
from tpf_offboard.companion.vehicle import VehicleLink
from tpf_offboard.mavlink.transport import MavLink, mavlink2, parse_url
from tpf_offboard.mission.schema import load_mission

M = mavlink2
N_FRAMES = 100_000
OFFBOARD = 0x00060000
BAD_VALUES = (math.nan, math.inf, -math.inf, 1e38, -1e38)


class Feeder:
    """Encoders for the vehicle (1), the payload (2) and strangers, packing frames to bytes."""

    def __init__(self) -> None:
        self._enc: dict[int, Any] = {}

    def enc(self, sysid: int, compid: int = 1) -> Any:
        key = sysid * 256 + compid
        if key not in self._enc:
            self._enc[key] = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        return self._enc[key]

    def frame(self, msg: Any, sysid: int, compid: int = 1) -> bytes:
        return bytes(msg.pack(self.enc(sysid, compid)))


def _q(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def _good(f: Feeder, t_s: float, rng: np.random.Generator) -> list[bytes]:
    """One period of plausible telemetry: vehicle hovering at 0.7 m, payload 0.4 m below."""
    t_us, t_ms = int(t_s * 1e6), int(t_s * 1e3)
    n = rng.normal(0, 1e-3, 3)
    nan_cov = [math.nan] + [0.0] * 20
    e = f.enc(1)
    return [
        f.frame(e.attitude_quaternion_encode(t_ms, *_q(0.0), 0.0, 0.0, 0.0), 1),
        f.frame(e.highres_imu_encode(t_us, 0, 0, -9.81, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0), 1),
        f.frame(f.enc(1, 197).odometry_encode(
            t_us, 1, 1, n[0], n[1], -0.7 + n[2], _q(0.0), 0, 0, 0, 0, 0, 0, nan_cov, nan_cov,
            0, 6, 100), 1, 197),
        f.frame(f.enc(2, 197).odometry_encode(
            t_us, 1, 1, n[1], n[0], -0.3 + n[2], _q(0.0), 0, 0, 0, 0, 0, 0, nan_cov, nan_cov,
            0, 6, 100), 2, 197),
    ]


def _hostile(f: Feeder, kind: int, t_s: float, rng: np.random.Generator) -> tuple[bytes, str]:
    """One hostile valid frame of kind ``kind`` (0..7) and the name of its expected rejection."""
    bad = float(BAD_VALUES[int(rng.integers(len(BAD_VALUES)))])
    t_us, t_ms = int(t_s * 1e6), int(t_s * 1e3)
    nan_cov = [math.nan] + [0.0] * 20
    e1, e2 = f.enc(1), f.enc(2, 197)
    if kind == 0:  # attitude with a bad component (NaN/inf, or huge = non-unit)
        q = _q(0.0)
        q[int(rng.integers(4))] = bad
        return f.frame(e1.attitude_quaternion_encode(t_ms, *q, 0.0, 0.0, 0.0), 1), "adapter"
    if kind == 1:  # gyro
        w = [0.0, 0.0, 0.0]
        w[int(rng.integers(3))] = bad if not math.isfinite(bad) else math.nan
        return f.frame(e1.highres_imu_encode(t_us, 0, 0, 0, *w, 0, 0, 0, 0, 0, 0, 0, 0), 1), \
            "adapter"
    if kind == 2:  # payload position
        p = [0.0, 0.0, -0.3]
        p[int(rng.integers(3))] = bad if not math.isfinite(bad) else math.inf
        return f.frame(e2.odometry_encode(t_us, 1, 1, *p, _q(0.0), 0, 0, 0, 0, 0, 0, nan_cov,
                                          nan_cov, 0, 6, 100), 2, 197), "adapter"
    if kind == 3:  # vision pose of the vehicle
        v = [0.0, 0.0, -0.7, 0.0, 0.0, 0.0]
        v[int(rng.integers(6))] = math.nan
        return f.frame(e1.vision_position_estimate_encode(t_us, *v), 1), "adapter"
    if kind == 4:  # a wrong system id, otherwise good
        sysid = int(rng.choice([0, 3, 42, 200, 255]))
        e = f.enc(sysid)
        return f.frame(e.odometry_encode(t_us, 1, 1, 5, 5, -5, _q(1.0), 0, 0, 0, 0, 0, 0,
                                         nan_cov, nan_cov, 0, 6, 100), sysid), "other_system"
    if kind == 5:  # replayed: a timestamp far older than the history
        old = max(0.0, t_s - 5.0 - rng.uniform(0, 5))
        return f.frame(e2.odometry_encode(int(old * 1e6), 1, 1, 3, 3, -3, _q(0.0), 0, 0, 0, 0,
                                          0, 0, nan_cov, nan_cov, 0, 6, 100), 2, 197), "too_old"
    if kind == 6:  # out-of-range / unknown frame of the vehicle's odometry
        return f.frame(e1.odometry_encode(t_us, int(rng.integers(2, 19)), 1, 0, 0, 0, _q(0.0),
                                          0, 0, 0, 0, 0, 0, nan_cov, nan_cov, 0, 6, 100), 1), \
            "adapter"
    # kind 7: a HEARTBEAT and a COMMAND_ACK with arbitrary field values (state, not samples)
    if rng.random() < 0.5:
        return f.frame(e1.heartbeat_encode(int(rng.integers(256)), int(rng.integers(256)),
                                           int(rng.integers(256)),
                                           int(rng.integers(2**32)), int(rng.integers(256))),
                       1), "state"
    return f.frame(e1.command_ack_encode(int(rng.integers(65536)), int(rng.integers(256))), 1), \
        "state"


def _finite_fields(msg: Any) -> bool:
    for name in msg.get_fieldnames():
        v = getattr(msg, name)
        vals = v if isinstance(v, list | tuple) else [v]
        for x in vals:
            if isinstance(x, float) and not math.isfinite(x):
                return False
    return True


async def _fuzz() -> dict[str, Any]:
    rng = np.random.default_rng(20261214)
    mission = load_mission(MISSIONS / "circle.yaml")
    link = MavLink(parse_url("udpin:127.0.0.1:0"), 245, 191)
    wire: list[bytes] = []
    link._write = wire.append  # type: ignore[method-assign, assignment]  # capture, not send
    vehicle = VehicleLink(link, 1, 1, 2)
    c = Companion(mission, vehicle, CompanionOptions(lockstep=True, status_line=False))
    c._streams_requested = True  # as after the start-up's requests: the samples are fused
    f = Feeder()
    parser = link._parser
    expected: dict[str, int] = {"adapter": 0, "other_system": 0, "too_old": 0, "state": 0,
                                "random": 0, "bitflip": 0, "good": 0}
    t_s = 1.0
    fed = 0
    steps = 0
    nonfinite_estimates = 0
    templates = [fr for _ in range(5) for fr in _good(f, 0.5, rng)]
    while fed < N_FRAMES:
        r = rng.random()
        if r < 0.03:  # a good period (keeps the estimator initialised and moving)
            t_s += 0.005
            frames = _good(f, t_s, rng)
            expected["good"] += len(frames)
        elif r < 0.38:
            n = int(rng.integers(1, 300))
            frames = [rng.integers(0, 256, n, dtype=np.uint8).tobytes()]
            if rng.random() < 0.3:  # a MAVLink 2 start byte and a plausible header first
                frames = [bytes([0xFD, n & 0xFF, 0, 0]) + frames[0]]
            expected["random"] += 1
        elif r < 0.68:
            flipped = bytearray(templates[int(rng.integers(len(templates)))])
            for _ in range(int(rng.integers(1, 4))):
                i = int(rng.integers(len(flipped)))
                flipped[i] ^= 1 << int(rng.integers(8))
            frames = [bytes(flipped)]
            expected["bitflip"] += 1
        else:
            one, why = _hostile(f, int(rng.integers(8)), t_s, rng)
            frames = [one]
            expected[why] += 1
        for fr in frames:
            link._datagram(fr, ("127.0.0.1", 14550))
            fed += 1
        if fed // 1000 > steps:  # a control step every 1000 datagrams
            steps += 1
            c.phase = Phase.DAMP  # fly: position control on the estimate, setpoints out
            c.vehicle.status.custom_mode = OFFBOARD
            c.vehicle.status.armed = True
            c.position.hold(np.array([0.0, 0.0, 0.7]), 0.0)
            c.step(t_s)
            est = c.last_estimate
            if est is not None and not (np.all(np.isfinite(est.x))
                                        and np.all(np.isfinite(est.covariance))):
                nonfinite_estimates += 1
    for t in list(c._tasks):
        t.cancel()
    await asyncio.gather(*c._tasks, return_exceptions=True)
    # decode what went on the wire
    decoder = M.MAVLink(None)
    sent = [m for fr in wire for m in (decoder.parse_buffer(fr) or [])]
    return {"link": link, "vehicle": vehicle, "c": c, "expected": expected, "fed": fed,
            "steps": steps, "sent": sent, "nonfinite_estimates": nonfinite_estimates,
            "parser": parser}


def test_fuzz_receive_path() -> None:
    out = asyncio.run(_fuzz())
    link, vehicle, c, exp = out["link"], out["vehicle"], out["c"], out["expected"]
    assert out["fed"] >= N_FRAMES
    lc = link.counters
    # the link: every datagram counted; garbage counted as bad frames / unknown ids
    assert lc.rx_datagrams == out["fed"]
    garbage = exp["random"] + exp["bitflip"]
    # (a bit flip can land in a field and leave a valid frame, or hit an unused byte)
    assert lc.bad_frames + lc.unknown_messages >= 0.9 * garbage, (lc, exp)
    # wrong system ids: every one counted by the vehicle link, none reached the adapter
    assert vehicle.stats.other_system >= exp["other_system"], (vehicle.stats, exp)
    # non-finite / non-unit / wrong-frame samples: every one rejected and counted
    rejected = sum(c.adapter.counters.rejected.values())
    assert rejected >= exp["adapter"], (dict(c.adapter.counters.rejected), exp)
    # replays: counted as too old (or, before the estimator was up, before_init)
    ec = c.estimator.counters
    assert ec.rejected_too_old + ec.before_init >= exp["too_old"], (ec, exp)
    assert ec.rejected_nonfinite == 0  # the adapter stopped them all before the estimator
    # the estimate never went non-finite; every setpoint on the wire is finite and in range
    assert out["nonfinite_estimates"] == 0
    sps = [m for m in out["sent"] if m.get_type() == "SET_ATTITUDE_TARGET"]
    assert len(sps) >= out["steps"] - 1 > 90
    assert all(_finite_fields(m) for m in out["sent"])
    assert all(0.0 <= m.thrust <= 1.0 for m in sps)
    assert all(abs(v) <= 6.0 for m in sps for v in (m.body_roll_rate, m.body_pitch_rate,
                                                     m.body_yaw_rate))
    print(f"\nfuzz: {out['fed']} datagrams ({exp}); link bad {lc.bad_frames}, unknown "
          f"{lc.unknown_messages}, good messages {lc.rx_messages}; other system "
          f"{vehicle.stats.other_system}; adapter rejected {rejected}; estimator too old "
          f"{ec.rejected_too_old}, duplicates {ec.duplicates}, outliers {ec.rejected_outlier}; "
          f"{len(sps)} setpoints on the wire, all finite")
