"""The plant as a MAVLink vehicle: ``tpf-sim`` in a subprocess, a pymavlink peer in the test,
real UDP sockets on loopback."""

from __future__ import annotations

import asyncio
import contextlib
import csv
import functools
import json
import math
import signal
import sys
from collections import Counter
from collections.abc import AsyncIterator, Callable, Coroutine
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from tpf_sim.cli import main as sim_main

from tpf_offboard.analysis.ports import free_port
from tpf_offboard.core.params import default_vehicle
from tpf_offboard.mavlink.transport import MavLink, mavlink2, open_link

M = mavlink2
HOST = "127.0.0.1"
OFFBOARD = 0x00060000
POSITION = 0x00030000
HOLD = 0x03040000
P = default_vehicle()
HOVER = P.hover_thrust_n / P.max_thrust_n


def run_async(fn: Callable[..., Coroutine[Any, Any, None]]) -> Callable[..., None]:
    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> None:
        asyncio.run(asyncio.wait_for(fn(*args, **kwargs), 60.0))

    return wrapper


@dataclass
class Plant:
    link: MavLink
    proc: asyncio.subprocess.Process
    stderr: str = ""
    latest: dict[tuple[int, str], Any] = field(default_factory=dict)
    #: every STATUSTEXT received, in order (long texts come in chunks)
    statustexts: list[Any] = field(default_factory=list)

    def text(self, text_id: int) -> str:
        """A chunked STATUSTEXT (MAVLink 2 ``id``), reassembled in ``chunk_seq`` order."""
        chunks = sorted((m for m in self.statustexts if m.id == text_id),
                        key=lambda m: m.chunk_seq)
        return "".join(str(m.text) for m in chunks)

    async def expect(self, pred: Callable[[Any], bool], timeout_s: float = 10.0,
                     what: str = "message") -> Any:
        """The first received message satisfying ``pred``; fails (never skips) on timeout."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while True:
            remaining = deadline - loop.time()
            if remaining <= 0:
                raise AssertionError(f"no {what} within {timeout_s} s")
            try:
                m = await self.link.recv(timeout_s=remaining)
            except TimeoutError:
                continue
            self.latest[(m.get_srcSystem(), m.get_type())] = m
            if m.get_type() == "STATUSTEXT":
                self.statustexts.append(m)
            if pred(m):
                return m

    async def heartbeat(self, pred: Callable[[Any], bool] = lambda m: True,
                        timeout_s: float = 10.0) -> Any:
        return await self.expect(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1
                                 and m.get_srcComponent() == 1 and pred(m), timeout_s,
                                 "matching HEARTBEAT")

    def command(self, cmd: int, *params: float, target: int = 1) -> None:
        p = [*params, 0, 0, 0, 0, 0, 0, 0][:7]
        self.link.send(self.link.mav.command_long_encode(target, 1, cmd, 0, *p))

    async def command_ack(self, cmd: int, *params: float) -> int:
        self.command(cmd, *params)
        ack = await self.expect(lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd,
                                5.0, f"COMMAND_ACK for {cmd}")
        assert ack.target_system == 255 and ack.target_component == 190
        return int(ack.result)

    def rates(self, roll: float, pitch: float, yaw: float, thrust: float,
              type_mask: int = 128, target: int = 1, stamp_ms: int = 0) -> None:
        self.link.send(self.link.mav.set_attitude_target_encode(
            stamp_ms, target, 1, type_mask, [1, 0, 0, 0], roll, pitch, yaw, thrust))

    def torque(self, controls: list[float], group: int = 0) -> None:
        self.link.send(self.link.mav.set_actuator_control_target_encode(
            0, group, 1, 1, (controls + [0.0] * 8)[:8]))

    async def count_over_plant_time(self, span_s: float, timeout_s: float = 30.0
                                    ) -> Counter[tuple[int, str]]:
        """Messages per (system, type) whose own time stamp (``time_boot_ms`` or
        ``time_usec``, the plant clock) falls in a window of ``span_s`` of plant time that
        starts at the first stamped message from now: rates on the plant's clock, whatever
        the load on the machine (a wall-clock window catches a stalled plant's backlog)."""
        counts: Counter[tuple[int, str]] = Counter()
        t0_us: int | None = None
        span_us = round(span_s * 1e6)
        margin_us = 100_000  # the mocap latency (5 ms) and any reordering, with headroom
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while True:
            if loop.time() > deadline:
                raise AssertionError(f"{span_s} s of plant time not seen in {timeout_s} s")
            m = await self.link.recv(timeout_s=timeout_s)
            self.latest[(m.get_srcSystem(), m.get_type())] = m
            if hasattr(m, "time_usec"):
                stamp_us = int(m.time_usec)
            elif hasattr(m, "time_boot_ms"):
                stamp_us = int(m.time_boot_ms) * 1000
            else:
                continue
            if t0_us is None:
                t0_us = stamp_us
            if t0_us <= stamp_us < t0_us + span_us:
                counts[(m.get_srcSystem(), m.get_type())] += 1
            if stamp_us >= t0_us + span_us + margin_us:
                return counts

    async def marker(self, timeout_s: float = 5.0) -> int:
        """Next lockstep marker (TIMESYNC tc1 = 0); returns the plant time [ns]."""
        m = await self.expect(lambda m: m.get_type() == "TIMESYNC" and m.tc1 == 0, timeout_s,
                              "lockstep TIMESYNC")
        return int(m.ts1)

    async def finish(self, timeout_s: float = 15.0) -> int:
        if self.proc.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(signal.SIGTERM)
        _, err = await asyncio.wait_for(self.proc.communicate(), timeout_s)
        self.stderr = err.decode()
        assert self.proc.returncode is not None
        return self.proc.returncode

    def counters(self) -> dict[str, Any]:
        for line in self.stderr.splitlines():
            if line.startswith("tpf-sim: vehicle "):
                data: dict[str, Any] = json.loads(line.removeprefix("tpf-sim: vehicle "))
                return data
        raise AssertionError(f"no counters in stderr:\n{self.stderr}")

    def link_counters(self) -> dict[str, int]:
        for line in self.stderr.splitlines():
            if line.startswith("tpf-sim: link "):
                data: dict[str, int] = json.loads(line.removeprefix("tpf-sim: link "))
                return data
        raise AssertionError(f"no link counters in stderr:\n{self.stderr}")


@contextlib.asynccontextmanager
async def plant(*args: str) -> AsyncIterator[Plant]:
    """``tpf-sim --mavlink udpout:`` to a listening link of the test (GCS ids 255/190)."""
    async with open_link(f"udpin:{HOST}:0", source_system=255, source_component=190) as link:
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "tpf_sim.cli", "--mavlink", f"udpout:{HOST}:{link.local_port}",
            *args, stdout=asyncio.subprocess.DEVNULL, stderr=asyncio.subprocess.PIPE)
        p = Plant(link, proc)
        try:
            yield p
        finally:
            if proc.returncode is None:
                await p.finish()


def read_truth(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


# ---------------------------------------------------------------------------------------------


@run_async
async def test_discovery_streams_and_requests() -> None:
    async with plant("--start", "hover", "--quiet") as p:
        hb = await p.heartbeat(timeout_s=20.0)
        assert (hb.type, hb.autopilot) == (M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4)
        assert hb.custom_mode == POSITION and hb.base_mode & 1 and hb.base_mode & 128
        assert hb.system_status == M.MAV_STATE_ACTIVE
        # stream rates over 2 s of plant time (the messages' own stamps)
        counts = await p.count_over_plant_time(2.0)
        expected = {(1, "ATTITUDE"): 250, (1, "ATTITUDE_QUATERNION"): 250,
                    (1, "HIGHRES_IMU"): 250, (1, "ODOMETRY"): 120, (2, "ODOMETRY"): 120,
                    (1, "LOCAL_POSITION_NED"): 50}
        measured = {k: counts[k] / 2.0 for k in expected}
        print("measured stream rates [Hz, plant clock]:", measured)
        for k, hz in expected.items():
            # the schedule is exact on the plant clock: one message either way at the window's
            # ends, a little more for datagrams the loaded machine lost on loopback
            assert abs(measured[k] - hz) <= 0.02 * hz, f"{k}: {measured[k]} Hz, want {hz}"
        assert p.latest.get((2, "HEARTBEAT")) is not None
        assert p.latest.get((1, "SYS_STATUS")) is not None

        # SET_MESSAGE_INTERVAL: LOCAL_POSITION_NED at 100 Hz
        res = await p.command_ack(M.MAV_CMD_SET_MESSAGE_INTERVAL,
                                  M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10_000)
        assert res == M.MAV_RESULT_ACCEPTED
        await p.expect(lambda m: m.get_type() == "LOCAL_POSITION_NED")
        n = (await p.count_over_plant_time(1.0))[(1, "LOCAL_POSITION_NED")]
        print("LOCAL_POSITION_NED after SET_MESSAGE_INTERVAL [Hz, plant clock]:", n)
        assert 98 <= n <= 101
        assert await p.command_ack(M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000) == \
            M.MAV_RESULT_UNSUPPORTED

        # REQUEST_MESSAGE: AUTOPILOT_VERSION and HOME_POSITION
        assert await p.command_ack(M.MAV_CMD_REQUEST_MESSAGE,
                                   M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == M.MAV_RESULT_ACCEPTED
        av = await p.expect(lambda m: m.get_type() == "AUTOPILOT_VERSION")
        assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert av.flight_sw_version >> 24 == 1
        assert await p.command_ack(M.MAV_CMD_REQUEST_MESSAGE,
                                   M.MAVLINK_MSG_ID_HOME_POSITION) == M.MAV_RESULT_ACCEPTED
        home = await p.expect(lambda m: m.get_type() == "HOME_POSITION")
        assert home.z == pytest.approx(-2.0, abs=1e-6)  # default hover start: vehicle at 2 m
        assert await p.command_ack(M.MAV_CMD_REQUEST_MESSAGE, 77777) == M.MAV_RESULT_UNSUPPORTED
        assert await p.command_ack(246, 1) == M.MAV_RESULT_UNSUPPORTED  # reboot: not here

        # parameters
        p.link.send(p.link.mav.param_request_list_encode(1, 1))
        first = await p.expect(lambda m: m.get_type() == "PARAM_VALUE")
        names = {first.param_id}
        while len(names) < first.param_count:
            m = await p.expect(lambda m: m.get_type() == "PARAM_VALUE", 2.0)
            names.add(m.param_id)
        assert {"COM_OF_LOSS_T", "COM_OBL_RC_ACT", "MC_ROLLRATE_P"} <= names
        p.link.send(p.link.mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", 2.5,
                                                M.MAV_PARAM_TYPE_REAL32))
        pv = await p.expect(lambda m: m.get_type() == "PARAM_VALUE"
                            and m.param_id == "COM_OF_LOSS_T")
        assert pv.param_value == pytest.approx(2.5)
        # integers travel bytewise (PARAM_ENCODE_BYTEWISE)
        import struct

        wire = struct.unpack("<f", struct.pack("<i", 4))[0]
        p.link.send(p.link.mav.param_set_encode(1, 1, b"COM_OBL_RC_ACT", wire,
                                                M.MAV_PARAM_TYPE_INT32))
        pv = await p.expect(lambda m: m.get_type() == "PARAM_VALUE"
                            and m.param_id == "COM_OBL_RC_ACT")
        assert struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == 4

        # mission, geofence, rally: all empty
        for mtype in (0, 1, 2):
            p.link.send(p.link.mav.mission_request_list_encode(1, 1, mtype))
            mc = await p.expect(lambda m: m.get_type() == "MISSION_COUNT")
            assert (mc.count, mc.mission_type, mc.target_system) == (0, mtype, 255)
        # PING is answered
        p.link.send(p.link.mav.ping_encode(123456, 42, 0, 0))
        pong = await p.expect(lambda m: m.get_type() == "PING")
        assert (pong.seq, pong.time_usec, pong.target_system) == (42, 123456, 255)


@run_async
async def test_udpin_replies_to_the_peer_it_heard() -> None:
    port = free_port()
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "tpf_sim.cli", "--mavlink", f"udpin:{HOST}:{port}", "--quiet",
        stdout=asyncio.subprocess.DEVNULL, stderr=asyncio.subprocess.PIPE)
    try:
        async with open_link(f"udpout:{HOST}:{port}") as link:
            p = Plant(link, proc)
            loop = asyncio.get_running_loop()
            deadline = loop.time() + 20.0
            hb = None
            while hb is None and loop.time() < deadline:
                link.send(link.mav.heartbeat_encode(6, 8, 0, 0, 0))  # a GCS heartbeat
                with contextlib.suppress(AssertionError):
                    hb = await p.heartbeat(timeout_s=0.5)
            assert hb is not None and hb.autopilot == M.MAV_AUTOPILOT_PX4
            assert await p.finish() == 0
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()


@run_async
async def test_offboard_protocol_refusal_and_loss_failsafe(tmp_path: Path) -> None:
    truth, summary = tmp_path / "truth.csv", tmp_path / "summary.json"
    async with plant("--start", "hover", "--lockstep", "--lockstep-timeout-s", "0.2",
                     "--speed", "4", "--param", "COM_OBL_RC_ACT=5", "--truth-record",
                     str(truth), "--summary-json", str(summary)) as p:
        await p.marker(timeout_s=20.0)
        hb = await p.heartbeat()
        assert hb.custom_mode == POSITION and hb.base_mode & 128
        # no setpoints yet: OFFBOARD refused, and the heartbeat says so
        assert await p.command_ack(M.MAV_CMD_DO_SET_MODE, 1, 6, 0) == \
            M.MAV_RESULT_TEMPORARILY_REJECTED
        refusal = p.latest.get((1, "STATUSTEXT"))  # sent just before the ACK: 2 chunks
        assert refusal is not None and refusal.id != 0 and refusal.chunk_seq == 1
        assert p.text(refusal.id) == ("Switching to Offboard is currently not available: "
                                      "no setpoints streaming")
        # stream setpoints in lockstep, switch at period 20
        t_last_ns = 0
        for k in range(300):
            if k == 20:
                p.command(M.MAV_CMD_DO_SET_MODE, 1, 6, 0)
            p.rates(0.0, 0.0, 0.0, HOVER)
            t_last_ns = await p.marker()
        ack = p.latest.get((1, "COMMAND_ACK"))
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        hb = await p.heartbeat()
        assert hb.custom_mode == OFFBOARD
        # stop sending: after the lockstep timeout the plant runs on; COM_OF_LOSS_T later it
        # leaves OFFBOARD for HOLD (COM_OBL_RC_ACT = 5) and reports it
        text = await p.expect(lambda m: m.get_type() == "STATUSTEXT", 10.0, "failsafe text")
        assert "Failsafe" in str(text.text)
        hb = await p.heartbeat(lambda m: m.custom_mode != OFFBOARD)
        assert hb.custom_mode == HOLD and hb.system_status == M.MAV_STATE_CRITICAL
        assert hb.base_mode & 128  # still armed, holding
        # let it hold for 2 s of plant time
        await p.expect(lambda m: m.get_type() == "ATTITUDE"
                       and m.time_boot_ms > t_last_ns / 1e6 + 3500, 15.0)
        assert await p.finish() == 0
    rows = read_truth(truth)
    modes = [(float(r["t_s"]), r["mode"]) for r in rows]
    t_off = next(t for t, m in modes if m == "OFFBOARD")
    t_hold = next(t for t, m in modes if m == "HOLD")
    # the last setpoint was consumed at the start of the period that the last marker closed
    t_sp = t_last_ns / 1e9 - 0.005
    print(f"OFFBOARD at {t_off:.3f} s, last setpoint {t_sp:.3f} s, HOLD at {t_hold:.3f} s")
    assert 0.0 < t_off < t_sp
    # COM_OF_LOSS_T of plant time, seen at the next 5 ms record
    assert 1.0 < t_hold - t_sp <= 1.0 + 0.0051
    at_hold = next(r for r in rows if r["mode"] == "HOLD")
    later = [r for r in rows if float(r["t_s"]) > t_hold]
    drift = max(math.dist([float(r[f"quad_{a}_m"]) for a in "xyz"],
                          [float(at_hold[f"quad_{a}_m"]) for a in "xyz"]) for r in later)
    print(f"drift while holding: {drift:.4f} m over {float(later[-1]['t_s']) - t_hold:.2f} s")
    assert drift < 0.05
    s = json.loads(summary.read_text())
    assert s["offboard_losses"] == 1 and s["failsafe"] == "hold"
    assert s["slack_events"] == 0 and s["tension_min_n"] == pytest.approx(
        P.hover_tension_n, rel=1e-3)


@run_async
async def test_both_setpoint_kinds_in_frd(tmp_path: Path) -> None:
    truth = tmp_path / "truth.csv"
    async with plant("--start", "hover", "--lockstep", "--no-noise", "--truth-record",
                     str(truth), "--quiet") as p:
        await p.marker(timeout_s=20.0)
        for k in range(10):
            if k == 5:
                p.command(M.MAV_CMD_DO_SET_MODE, 1, 6, 0)
            p.rates(0.0, 0.0, 0.0, HOVER)
            await p.marker()
        # rate mode: +0.4 rad/s FRD roll rate (right wing down) for 0.5 s
        for _ in range(100):
            p.rates(0.4, 0.0, 0.0, HOVER)
            await p.marker()
        att = p.latest[(1, "ATTITUDE")]
        print(f"roll after 0.5 s at 0.4 rad/s: {att.roll:.4f} rad, rate {att.rollspeed:.4f}")
        assert 0.17 <= att.roll <= 0.21 and att.rollspeed == pytest.approx(0.4, abs=0.02)
        for _ in range(100):  # and back to level
            p.rates(-0.4, 0.0, 0.0, HOVER)
            await p.marker()
        for _ in range(20):
            p.rates(0.0, 0.0, 0.0, HOVER)
            await p.marker()
        assert abs(p.latest[(1, "ATTITUDE")].roll) < 0.02
        z0 = p.latest[(1, "LOCAL_POSITION_NED")].z
        # torque mode: yaw torque +1 % (FRD, clockwise from above), 10 % more than hover thrust
        for _ in range(100):
            p.torque([0.0, 0.0, 0.01, 1.1 * HOVER])
            await p.marker()
        att = p.latest[(1, "ATTITUDE")]
        pos = p.latest[(1, "LOCAL_POSITION_NED")]
        expected_r = 0.01 * P.max_torque_nm / P.inertia_kg_m2[2] * 0.5
        print(f"yawspeed {att.yawspeed:.4f} rad/s (open loop {expected_r:.4f}), "
              f"vz {pos.vz:.3f} m/s, dz {pos.z - z0:.3f} m")
        assert att.yawspeed == pytest.approx(expected_r, rel=0.1)
        assert pos.vz < -0.3 and pos.z < z0 - 0.05  # climbing: NED z decreases
        assert await p.finish() == 0
    rows = read_truth(truth)
    # in the internal FLU frame the same yaw rate is negative (z up)
    assert float(rows[-1]["rate_z_rad_s"]) < -0.2


@run_async
async def test_bad_input_rejected_and_counted() -> None:
    async with plant("--start", "ground") as p:
        await p.heartbeat(timeout_s=20.0)
        nan, inf = float("nan"), float("inf")
        p.rates(0.0, 0.0, 0.0, nan)  # non-finite
        p.rates(inf, 0.0, 0.0, 0.5)  # non-finite
        p.rates(0.0, 0.0, 0.0, 1.5)  # thrust out of range
        p.rates(50.0, 0.0, 0.0, 0.5)  # rate out of range
        p.rates(0.0, 0.0, 0.0, 0.5, type_mask=0)  # attitude mode: unsupported
        p.torque([0.0, 0.0, 0.0, 0.5], group=1)  # unsupported group
        p.torque([2.0, 0.0, 0.0, 0.5])  # torque out of range
        p.rates(0.0, 0.0, 0.0, 0.5, target=7)  # for another system
        p.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=9)  # for another system
        # garbage on the link (the plant's udpout socket only hears its peer)
        p.link.send_bytes(b"\xfd\x09garbage!")
        p.link.send_bytes(b"hello")
        # none of it was a valid setpoint: OFFBOARD is refused
        assert await p.command_ack(M.MAV_CMD_DO_SET_MODE, 1, 6, 0) == \
            M.MAV_RESULT_TEMPORARILY_REJECTED
        assert await p.command_ack(M.MAV_CMD_COMPONENT_ARM_DISARM, 0.5) == M.MAV_RESULT_DENIED
        assert await p.command_ack(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        await p.heartbeat(lambda m: m.base_mode & 128)
        pos = await p.expect(lambda m: m.get_type() == "LOCAL_POSITION_NED")
        assert abs(pos.z) < 0.01  # armed in POSITION on the ground: it stays there
        assert await p.command_ack(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_ACCEPTED
        await p.heartbeat(lambda m: not m.base_mode & 128)
        assert await p.finish() == 0
    c = p.counters()
    print("vehicle counters:", c)
    assert c["setpoints_accepted"] == 0
    assert c["setpoints_rejected"] == {"non_finite": 2, "out_of_range": 3, "type_mask": 1,
                                       "group": 1}
    assert c["other_target"] == 2
    assert p.link_counters()["bad_frames"] >= 2
    assert "tpf-sim: last rejection:" in p.stderr


async def _lockstep_run(truth: Path) -> None:
    """A closed loop on received telemetry (a crude altitude/attitude hold), in lockstep."""
    async with plant("--start", "hover", "--lockstep", "--seed", "3", "--duration", "1.5",
                     "--truth-record", str(truth), "--quiet", "--mocap-latency-ms", "10") as p:
        await p.marker(timeout_s=20.0)
        k = 0
        while p.proc.returncode is None:
            if k == 5:
                p.command(M.MAV_CMD_DO_SET_MODE, 1, 6, 0)
            att = p.latest.get((1, "ATTITUDE"))
            odo = p.latest.get((1, "ODOMETRY"))
            thrust, roll_rate, pitch_rate = HOVER, 0.0, 0.0
            if att is not None and odo is not None:
                thrust = HOVER * (1.0 + 0.3 * (odo.z + 2.0) + 0.2 * odo.vz)
                roll_rate, pitch_rate = -5.0 * att.roll, -5.0 * att.pitch
            p.rates(roll_rate, pitch_rate, 0.0, min(max(thrust, 0.0), 1.0))
            k += 1
            # the next marker, or the plant's exit at --duration: a loaded machine may take
            # seconds for a period, so a timeout alone does not mean the run is over (with
            # a 2 s timeout taken as the end, a run under load stopped after 214 periods)
            waited_s = 0.0
            while p.proc.returncode is None:
                try:
                    await p.marker(timeout_s=2.0)
                    break
                except AssertionError:
                    waited_s += 2.0
                    assert waited_s < 120.0, "no lockstep marker for 120 s, the plant still runs"
        assert await p.finish() == 0


def _queued_markers(p: Plant) -> list[int]:
    """The plant times [ns] of the lockstep markers already received and not yet read."""
    out: list[int] = []
    while (m := p.link.recv_nowait()) is not None:
        if m.get_type() == "TIMESYNC" and m.tc1 == 0:
            out.append(int(m.ts1))
    return out


STALL_S = 1.5  # wall: longer than the plant's lockstep timeout below
SETTLE_S = 0.02  # wall: what a period's datagram takes to come, with headroom
CATCH_UP_PERIODS = 400  # answered one by one after the backlog (the backlog is about 200)


@run_async
async def test_lockstep_late_answers_do_not_keep_the_plant_ahead() -> None:
    """A client that stalls (a loaded machine) and then answers, one by one, the markers that
    queued up while the plant ran free: those answers are late (stamped with markers older than
    the plant's clock); the plant applies and counts them but does not take them as its
    period's answer, so once the client has caught up the plant waits for it again: one marker
    per answer, not the stall's backlog for the rest of the run (a loop delay of the stall's
    length, which once grew a payload's swing into the tilt failsafe)."""
    async with plant("--start", "hover", "--lockstep", "--lockstep-timeout-s", "0.5") as p:
        t_ns = await p.marker(timeout_s=20.0)
        for _ in range(20):  # in step, stamped as the companion stamps: the marker's time
            p.rates(0.0, 0.0, 0.0, HOVER, stamp_ms=t_ns // 1_000_000)
            t_ns = await p.marker()
        await asyncio.sleep(STALL_S)  # nothing read, nothing answered: the plant runs free
        backlog = _queued_markers(p)
        assert len(backlog) > 20, backlog  # (1.5 - 0.5) s of free running, 5 ms a period
        # answer every queued marker, oldest first, then each as it comes, as the companion
        # steps: once an answer is on time again the plant waits for it
        for m_ns in backlog:
            p.rates(0.0, 0.0, 0.0, HOVER, stamp_ms=m_ns // 1_000_000)
        answered = len(backlog)
        for _ in range(CATCH_UP_PERIODS):
            t_ns = await p.marker()
            p.rates(0.0, 0.0, 0.0, HOVER, stamp_ms=t_ns // 1_000_000)
            answered += 1
        pending = [await p.marker()]
        waiting: list[int] = []
        for _ in range(30):
            for m_ns in pending:  # every marker answered, in order
                p.rates(0.0, 0.0, 0.0, HOVER, stamp_ms=m_ns // 1_000_000)
            await asyncio.sleep(SETTLE_S)
            pending = _queued_markers(p)
            waiting.append(len(pending))
            if not pending:
                pending = [await p.marker()]
        assert await p.finish() == 0
    late = p.counters()["setpoints_late"]
    print(f"backlog {len(backlog)} markers, {answered} answers to it; markers waiting after "
          f"each answer later: {waiting}; late setpoints {late}")
    # one each (a machine stall of more than the 0.5 s lockstep timeout may add a few)
    assert sorted(waiting)[len(waiting) // 2] == 1, waiting
    assert 0 < late <= answered


def test_lockstep_is_deterministic(tmp_path: Path) -> None:
    asyncio.run(_lockstep_run(tmp_path / "a.csv"))
    asyncio.run(_lockstep_run(tmp_path / "b.csv"))
    a = (tmp_path / "a.csv").read_text().splitlines()
    b = (tmp_path / "b.csv").read_text().splitlines()
    assert len(a) == 302  # header + t = 0 + 300 periods of 5 ms
    assert a == b
    z = [float(r.split(",")[9]) for r in a[1:]]
    assert max(z) - min(z) > 1e-4  # the perturbed vehicle did move under the loop


def test_cli_bad_input_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "v.yaml"
    bad.write_text("quad_mass_kg: 0.9\nwingspan_m: 2\n")
    cases = [
        (["--mavlink", "udpout:127.0.0.1"], "KIND:HOST:PORT"),
        (["--mavlink", "/nonexistent/tty"], "could not open port /nonexistent/tty"),
        (["--vehicle", str(bad)], "wingspan_m: unknown key"),
        (["--vehicle", str(tmp_path / "none.yaml")], "no such vehicle file"),
        (["--push", "wing:1:1:0,0,0"], "push 'wing:1:1:0,0,0'"),
        (["--wind-enu", "1,2"], "--wind-enu '1,2'"),
        (["--param", "COM_OF_LOSS_T=abc"], "NAME=NUMBER"),
        (["--stream", "FOO=5"], "unknown message"),
        (["--mission", str(tmp_path / "none.yaml")], "no such mission file"),
    ]
    for argv, needle in cases:
        assert sim_main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and err.startswith("tpf-sim: error: "), err
        assert needle in err, err
