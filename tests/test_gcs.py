"""Ground-station manners of the plant without sockets: STATUSTEXT chunking, MAVLink FTP
answers, REQUEST_DATA_STREAM, SYS_STATUS health bits, and the vehicle's dispatch table fed
with real MAVLink bytes (packed and parsed by pymavlink)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from tpf_sim import gcs
from tpf_sim.gcs import (
    FTP_ACK,
    FTP_ERR_FILE_NOT_FOUND,
    FTP_ERR_UNKNOWN_COMMAND,
    FTP_HEADER,
    FTP_NAK,
    FTP_OPEN_FILE_RO,
    FTP_PAYLOAD_BYTES,
    FTP_TERMINATE_SESSION,
    SENSOR_HEALTH_ALL,
    STATUSTEXT_CHUNK_BYTES,
    data_stream_messages,
    ftp_reply,
    statustext_chunks,
)
from tpf_sim.streams import DEFAULT_RATES_HZ
from tpf_sim.vehicle import SimVehicle, VehicleConfig

from tests.sitl_helpers import MISSIONS
from tpf_offboard.control.metrics import FlightMetrics
from tpf_offboard.core.params import default_vehicle
from tpf_offboard.dynamics.models import hover_state
from tpf_offboard.mavlink.transport import mavlink2 as M
from tpf_offboard.mission.schema import load_mission

pytestmark = pytest.mark.unit

GCS_SYS, GCS_COMP = 255, 190
OFFBOARD_REFUSAL = ("Switching to Offboard is currently not available: no setpoints "
                    "streaming")


def reassemble(chunks: list[gcs.TextChunk]) -> str:
    return b"".join(c.text for c in chunks).decode()


# --- STATUSTEXT --------------------------------------------------------------------------


def test_short_text_is_one_message_with_id_zero() -> None:
    for text in ("", "Armed by external command", "x" * STATUSTEXT_CHUNK_BYTES):
        chunks = statustext_chunks(text, 7)
        assert chunks == [gcs.TextChunk(text.encode(), 0, 0)]


def test_long_text_is_chunked_whole_and_ends_short() -> None:
    chunks = statustext_chunks(OFFBOARD_REFUSAL, 7)
    assert len(OFFBOARD_REFUSAL) == 72
    assert [c.chunk_seq for c in chunks] == [0, 1]
    assert {c.text_id for c in chunks} == {7}
    assert len(chunks[0].text) == 50 and len(chunks[1].text) == 22
    assert reassemble(chunks) == OFFBOARD_REFUSAL


def test_multiple_of_fifty_gets_an_empty_last_chunk() -> None:
    text = "a" * 50 + "b" * 50
    chunks = statustext_chunks(text, 3)
    assert [len(c.text) for c in chunks] == [50, 50, 0]
    assert [c.chunk_seq for c in chunks] == [0, 1, 2]
    assert reassemble(chunks) == text


def test_non_ascii_text_goes_as_ascii_escapes() -> None:
    # per-chunk decoding (pymavlink, MAVProxy) would mangle a character split across chunks,
    # and MAVProxy counts a chunk's length in characters: the wire text is ASCII
    text = "Zürich " * 20
    chunks = statustext_chunks(text, 1)
    assert all(c.text.isascii() for c in chunks)
    assert reassemble(chunks) == "Z\\xfcrich " * 20
    assert [len(c.text) for c in chunks[:-1]] == [50] * (len(chunks) - 1)


def test_text_beyond_256_chunks_is_cut_with_a_marker() -> None:
    chunks = statustext_chunks("y" * 50 * 300, 9)
    assert len(chunks) == gcs.STATUSTEXT_MAX_CHUNKS
    assert chunks[-1].text.endswith(b"...") and len(chunks[-1].text) < 50
    assert chunks[-1].chunk_seq == 255


def test_chunk_id_must_be_in_range() -> None:
    with pytest.raises(ValueError, match="STATUSTEXT id 0"):
        statustext_chunks("z" * 60, 0)


# --- FTP ---------------------------------------------------------------------------------


def ftp_request(opcode: int, seq: int = 41, session: int = 3, data: bytes = b"") -> bytes:
    header = FTP_HEADER.pack(seq, session, opcode, len(data), 0, 0, 0, 0)
    return (header + data).ljust(FTP_PAYLOAD_BYTES, b"\0")


def test_open_is_refused_with_file_not_found() -> None:
    reply = ftp_reply(ftp_request(FTP_OPEN_FILE_RO, data=b"@PARAM/param.pck?withdefaults=1"))
    assert reply is not None and not reply.acked
    assert len(reply.payload) == FTP_PAYLOAD_BYTES
    seq, session, opcode, size, req_opcode, _, _, offset = FTP_HEADER.unpack_from(
        bytes(reply.payload))
    assert (seq, session, opcode, size, req_opcode, offset) == (42, 3, FTP_NAK, 1,
                                                                FTP_OPEN_FILE_RO, 0)
    assert reply.payload[FTP_HEADER.size] == FTP_ERR_FILE_NOT_FOUND == reply.error


def test_terminate_is_acked_and_seq_wraps() -> None:
    reply = ftp_reply(ftp_request(FTP_TERMINATE_SESSION, seq=0xFFFF))
    assert reply is not None and reply.acked and reply.error is None
    seq, _, opcode, size, req_opcode, *_ = FTP_HEADER.unpack_from(bytes(reply.payload))
    assert (seq, opcode, size, req_opcode) == (0, FTP_ACK, 0, FTP_TERMINATE_SESSION)


def test_unknown_opcode_and_non_requests() -> None:
    reply = ftp_reply(ftp_request(77))
    assert reply is not None and reply.error == FTP_ERR_UNKNOWN_COMMAND
    assert ftp_reply(ftp_request(FTP_ACK)) is None  # another server's answer
    assert ftp_reply(ftp_request(FTP_NAK)) is None
    assert ftp_reply(b"\x01\x02") is None  # shorter than a header


def test_every_opcode_has_an_answer() -> None:
    for opcode in range(1, 16):
        assert opcode in gcs.FTP_ANSWERS


# --- streams and health ------------------------------------------------------------------


def test_data_stream_all_is_the_union_of_the_groups() -> None:
    every = data_stream_messages(M.MAV_DATA_STREAM_ALL)
    assert every is not None
    assert set(every) == {M.MAVLINK_MSG_ID_HIGHRES_IMU, M.MAVLINK_MSG_ID_SYS_STATUS,
                          M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
                          M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ATTITUDE,
                          M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION}
    assert set(every) <= set(DEFAULT_RATES_HZ)
    assert data_stream_messages(M.MAV_DATA_STREAM_RC_CHANNELS) == ()
    assert data_stream_messages(99) is None


def test_health_reports_fence_and_every_subsystem_healthy() -> None:
    for bit in (M.MAV_SYS_STATUS_GEOFENCE, M.MAV_SYS_STATUS_SENSOR_3D_MAG,
                M.MAV_SYS_STATUS_AHRS, M.MAV_SYS_STATUS_TERRAIN, M.MAV_SYS_STATUS_LOGGING,
                M.MAV_SYS_STATUS_PREARM_CHECK, M.MAV_SYS_STATUS_SENSOR_3D_GYRO):
        assert SENSOR_HEALTH_ALL & bit == bit
    assert SENSOR_HEALTH_ALL & M.MAV_SYS_STATUS_EXTENSION_USED == 0


# --- the vehicle, fed real bytes ---------------------------------------------------------


class Gcs:
    """Packs messages as a ground station (255/190) and parses them back, so the vehicle
    sees what a socket would deliver."""

    def __init__(self) -> None:
        self.tx = M.MAVLink(None, srcSystem=GCS_SYS, srcComponent=GCS_COMP)
        self.rx = M.MAVLink(None)

    def wire(self, msg: Any) -> Any:
        parsed = self.rx.parse_buffer(msg.pack(self.tx))
        assert parsed is not None and len(parsed) == 1
        return parsed[0]

    def replies(self, vehicle: SimVehicle) -> list[Any]:
        """The vehicle's due messages, through the wire too."""
        enc = M.MAVLink(None, srcSystem=1, srcComponent=1)
        return [self.rx.parse_buffer(o.msg.pack(enc))[0] for o in vehicle.pop_due()]


@pytest.fixture(scope="module")
def params() -> Any:
    return default_vehicle()


def make_vehicle(params: Any) -> SimVehicle:
    return SimVehicle(VehicleConfig(start="hover"), params,
                      np.asarray(hover_state(params, (0.0, 0.0, 1.0)), dtype=float))


def test_offboard_refusal_arrives_whole_in_chunks(params: Any) -> None:
    v, g = make_vehicle(params), Gcs()
    v.pop_due()
    for _ in range(2):  # two texts: ids differ
        v.handle(g.wire(g.tx.command_long_encode(1, 1, M.MAV_CMD_DO_SET_MODE, 0,
                                                 M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0,
                                                 0, 0, 0, 0)))
    out = g.replies(v)
    texts = [m for m in out if m.get_type() == "STATUSTEXT"]
    assert [(m.id, m.chunk_seq) for m in texts] == [(1, 0), (1, 1), (2, 0), (2, 1)]
    assert all(m.severity == M.MAV_SEVERITY_CRITICAL for m in texts)
    assert texts[0].text + texts[1].text == OFFBOARD_REFUSAL
    assert texts[2].text + texts[3].text == OFFBOARD_REFUSAL
    acks = [m.result for m in out if m.get_type() == "COMMAND_ACK"]
    assert acks == [M.MAV_RESULT_TEMPORARILY_REJECTED] * 2
    assert v.counters.unhandled == {}


def test_ftp_request_gets_a_nak_addressed_to_its_sender(params: Any) -> None:
    v, g = make_vehicle(params), Gcs()
    v.pop_due()
    req = ftp_request(FTP_OPEN_FILE_RO, seq=5, session=0, data=b"@PARAM/param.pck")
    v.handle(g.wire(g.tx.file_transfer_protocol_encode(0, 1, 1, list(req))))
    (reply,) = [m for m in g.replies(v) if m.get_type() == "FILE_TRANSFER_PROTOCOL"]
    assert (reply.target_system, reply.target_component) == (GCS_SYS, GCS_COMP)
    seq, _, opcode, _, req_opcode, *_ = FTP_HEADER.unpack_from(bytes(reply.payload))
    assert (seq, opcode, req_opcode) == (6, FTP_NAK, FTP_OPEN_FILE_RO)
    assert reply.payload[FTP_HEADER.size] == FTP_ERR_FILE_NOT_FOUND
    assert v.counters.ftp_naks == 1 and v.counters.unhandled == {}


def test_request_data_stream_raises_never_slows_and_stop_restores(params: Any) -> None:
    v, g = make_vehicle(params), Gcs()
    s = v.streams
    attitude, sys_status = M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_SYS_STATUS
    assert s.interval_us(attitude) == 4000 and s.interval_us(sys_status) == 1_000_000
    # MAVProxy's request: every stream at 4 Hz
    v.handle(g.wire(g.tx.request_data_stream_encode(1, 1, M.MAV_DATA_STREAM_ALL, 4, 1)))
    assert s.interval_us(attitude) == 4000  # 250 Hz kept
    assert s.interval_us(sys_status) == 250_000  # 1 Hz raised to 4 Hz
    assert s.interval_us(M.MAVLINK_MSG_ID_HOME_POSITION) == 0  # in no group
    v.handle(g.wire(g.tx.request_data_stream_encode(1, 1, M.MAV_DATA_STREAM_EXTRA1, 1000, 1)))
    assert s.interval_us(attitude) == 1000
    assert s.interval_us(M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION) == 1000
    v.handle(g.wire(g.tx.request_data_stream_encode(1, 1, M.MAV_DATA_STREAM_EXTRA1, 0, 0)))
    assert s.interval_us(attitude) == 4000  # stop: back to the PX4 default
    # a rate above the physics rate is clamped to one physics step
    v.handle(g.wire(g.tx.request_data_stream_encode(1, 1, M.MAV_DATA_STREAM_POSITION,
                                                    60000, 1)))
    assert s.interval_us(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED) == v.dt_us
    assert v.counters.unhandled == {}
    v.handle(g.wire(g.tx.request_data_stream_encode(1, 1, 42, 4, 1)))
    assert v.counters.unhandled == {"REQUEST_DATA_STREAM 42": 1}


def test_sys_status_health_bits_on_the_wire(params: Any) -> None:
    v, g = make_vehicle(params), Gcs()
    v.pop_due()
    v.handle(g.wire(g.tx.command_long_encode(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                             M.MAVLINK_MSG_ID_SYS_STATUS, 0, 0, 0, 0, 0, 0)))
    (st,) = [m for m in g.replies(v) if m.get_type() == "SYS_STATUS"]
    fence = M.MAV_SYS_STATUS_GEOFENCE
    assert st.onboard_control_sensors_health & fence == fence  # MAVProxy: no "fence breach"
    assert st.onboard_control_sensors_present & fence == 0  # no fence present
    present = st.onboard_control_sensors_present
    assert st.onboard_control_sensors_health & present == present


def test_dispatch_table_covers_what_the_chain_handled(params: Any) -> None:
    """Every message the plant answered before the table still gets its answer; the ones it
    ignores quietly are not counted as unhandled; others are."""
    v, g = make_vehicle(params), Gcs()
    v.pop_due()
    sent = [
        g.tx.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0),
        g.tx.param_request_list_encode(1, 1),
        g.tx.param_request_read_encode(1, 1, b"MPC_LAND_SPEED", -1),
        g.tx.param_set_encode(1, 1, b"COM_OF_LOSS_T", 2.0, M.MAV_PARAM_TYPE_REAL32),
        g.tx.mission_request_list_encode(1, 1, M.MAV_MISSION_TYPE_FENCE),
        g.tx.mission_clear_all_encode(1, 1, M.MAV_MISSION_TYPE_MISSION),
        g.tx.ping_encode(123, 4, 0, 0),
        g.tx.timesync_encode(0, 555),
        g.tx.mission_ack_encode(1, 1, 0, 0),
        g.tx.system_time_encode(0, 0),
        g.tx.named_value_int_encode(0, b"tpf_eval", 1),
        g.tx.command_long_encode(1, 1, M.MAV_CMD_NAV_LOITER_UNLIM, 0, 0, 0, 0, 0, 0, 0, 0),
    ]
    for m in sent:
        assert v.handle(g.wire(m)) is False
    kinds = [m.get_type() for m in g.replies(v)]
    n_params = len(v.param_set)
    assert kinds.count("PARAM_VALUE") == n_params + 2
    for kind in ("MISSION_COUNT", "MISSION_ACK", "PING", "TIMESYNC", "COMMAND_ACK"):
        assert kind in kinds, kinds
    assert v.eval_window is True
    assert v.param_set["COM_OF_LOSS_T"] == 2.0
    assert v.counters.unhandled == {}
    v.handle(g.wire(g.tx.gps_global_origin_encode(0, 0, 0)))
    assert v.counters.unhandled == {"GPS_GLOBAL_ORIGIN": 1}


def test_setpoints_dispatch_and_other_targets(params: Any) -> None:
    v, g = make_vehicle(params), Gcs()
    rates = g.tx.set_attitude_target_encode(10, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, 0.5)
    assert v.handle(g.wire(rates)) is True
    assert v.counters.setpoints_accepted == 1
    stale = g.tx.set_attitude_target_encode(10, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, 0.5)
    assert v.handle(g.wire(stale)) is False  # same stamp: a duplicated datagram
    assert v.counters.setpoints_rejected["stale"] == 1
    torque = g.tx.set_actuator_control_target_encode(20_000, 0, 1, 1, [0.0] * 8)
    assert v.handle(g.wire(torque)) is True
    other = g.tx.set_attitude_target_encode(30, 7, 1, 128, [1, 0, 0, 0], 0, 0, 0, 0.5)
    assert v.handle(g.wire(other)) is True  # ends a lockstep wait, is not used
    assert v.counters.other_target == 1 and v.counters.setpoints_accepted == 2


def test_a_late_close_of_the_evaluation_window_drops_what_came_after_its_stamp(
        params: Any) -> None:
    """The companion's close marker carries the time of the switch (its repeats too): a plant
    that hears it only later (its first copies lost) drops the samples it counted after that
    time, which were the lowering, not path following. A close heard in time drops nothing."""
    mission = load_mission(MISSIONS / "circle.yaml")
    metrics = FlightMetrics(mission.path, mission.reference)
    v, g = make_vehicle(params), Gcs()
    v.metrics = metrics
    v.pop_due()
    v.handle(g.wire(g.tx.named_value_int_encode(0, b"tpf_eval", 1)))
    x = np.asarray(mission.initial_state(params), dtype=float)
    for k in range(2001):  # 0 .. 10 s at 200 Hz, the last 1000 saturated
        metrics.add(k * 0.005, x, 9.6, np.zeros(3), k > 1000)
    assert metrics.saturated_steps == 1000
    v.handle(g.wire(g.tx.named_value_int_encode(10_000, b"tpf_eval", 0)))  # in time
    assert len(metrics.t) == 2001 and v.eval_window is False
    v.handle(g.wire(g.tx.named_value_int_encode(0, b"tpf_eval", 1)))
    v.handle(g.wire(g.tx.named_value_int_encode(7_500, b"tpf_eval", 0)))  # 2.5 s late
    assert len(metrics.t) == 1501 and metrics.t[-1] == pytest.approx(7.5, abs=1e-9)
    assert metrics.saturated_steps == 500
    assert all(len(s) == 1501 for s in (metrics.cross, metrics.speed_err, metrics.thrust,
                                        metrics.tilt))
    v.handle(g.wire(g.tx.named_value_int_encode(5_000, b"tpf_eval", 0)))  # a repeat: closed
    assert len(metrics.t) == 1501


def test_slack_events_in_the_window_stop_counting_when_it_closes(params: Any) -> None:
    """The summary's ``slack_events_in_window`` counts what happened while the evaluation
    window was open, not the lowering's slack after it closed (it counted those: 2 against 1 in
    a flight with a long wait in LAND); ``slack_events`` stays the whole flight's."""
    v, g = make_vehicle(params), Gcs()
    v.pop_due()
    counters = v.plant.counters
    counters.slack_events += 1  # before the first window: not path following
    v._record()
    v.handle(g.wire(g.tx.named_value_int_encode(0, b"tpf_eval", 1)))
    counters.slack_events += 1
    v._record()
    v.handle(g.wire(g.tx.named_value_int_encode(1_000, b"tpf_eval", 0)))
    counters.slack_events += 2  # the lowering
    v._record()
    v._record()
    summary = v.plant_summary()
    assert summary["slack_events"] == 4
    assert summary["slack_events_in_window"] == 1


def test_a_late_first_open_of_the_evaluation_window_keeps_what_came_after_its_stamp(
        params: Any) -> None:
    """The first open marker's three copies lost, a heartbeat's repeat heard 0.6 s after its
    stamp: the samples counted since the stamp stay (path following), those before it go
    (the window was 7.445 s of 8 in a 20 % loss flight, the whole run of ad1c81e). An open heard
    in time still starts the window from nothing."""
    mission = load_mission(MISSIONS / "circle.yaml")
    x = np.asarray(mission.initial_state(params), dtype=float)

    def flown(metrics: FlightMetrics, v: SimVehicle, end_s: float) -> None:
        for k in range(round(end_s / 0.005) + 1):
            metrics.add(k * 0.005, x, 9.6, np.zeros(3), False)
        v.steps = round(end_s * 1_000_000 / v.dt_us)  # the plant clock at end_s

    g = Gcs()
    late, v = FlightMetrics(mission.path, mission.reference), make_vehicle(params)
    v.metrics = late
    v.pop_due()
    flown(late, v, 10.6)  # 0 .. 10.6 s counted by default (no marker yet)
    v.handle(g.wire(g.tx.named_value_int_encode(10_000, b"tpf_eval", 1)))  # stamped 10 s
    assert v.eval_window is True
    assert late.t[0] == pytest.approx(10.0, abs=1e-9) and len(late.t) == 121
    assert all(len(s) == 121 for s in (late.cross, late.speed_err, late.thrust, late.tilt))
    in_time, w = FlightMetrics(mission.path, mission.reference), make_vehicle(params)
    w.metrics = in_time
    w.pop_due()
    flown(in_time, w, 10.1)
    w.handle(g.wire(g.tx.named_value_int_encode(10_000, b"tpf_eval", 1)))  # 0.1 s: in time
    assert len(in_time.t) == 0 and w.eval_window is True
