"""tpf_offboard.mavlink.codec against pymavlink: the same bytes out, the same message objects in,
the same link counters for damaged input."""

from __future__ import annotations

import copy
import math
import random
import struct
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tpf_offboard.mavlink import codec
from tpf_offboard.mavlink.transport import MavLink, mavlink2, parse_url

M = mavlink2

#: what the plant and the companion exchange (sim/, tpf_offboard/companion/), and a few more
EXCHANGED = ["HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE", "ATTITUDE", "ATTITUDE_QUATERNION",
             "HIGHRES_IMU", "LOCAL_POSITION_NED", "ODOMETRY", "HOME_POSITION", "TIMESYNC",
             "SET_ATTITUDE_TARGET", "SET_ACTUATOR_CONTROL_TARGET", "COMMAND_LONG", "COMMAND_INT",
             "COMMAND_ACK", "PARAM_VALUE", "PARAM_SET", "PARAM_REQUEST_READ",
             "PARAM_REQUEST_LIST", "STATUSTEXT", "NAMED_VALUE_INT", "NAMED_VALUE_FLOAT",
             "MESSAGE_INTERVAL", "AUTOPILOT_VERSION", "MISSION_ACK", "MISSION_COUNT",
             "MISSION_CLEAR_ALL", "MISSION_REQUEST_LIST", "PING", "SYSTEM_TIME",
             "VISION_POSITION_ESTIMATE", "RADIO_STATUS", "SET_POSITION_TARGET_LOCAL_NED"]
CLASSES = {cls.msgname: cls for cls in M.mavlink_map.values()}


# --- comparing ---------------------------------------------------------------------------

def diff(a: Any, b: Any, path: str = "m") -> str | None:
    """Where two values differ (None: the same): types, attribute names in order (message and
    header objects), floats bit for bit (NaN payloads, -0.0), sequences element-wise."""
    if type(a) is not type(b):
        return f"{path}: {type(a).__name__} != {type(b).__name__}"
    if isinstance(a, float):
        return None if struct.pack("<d", a) == struct.pack("<d", b) else f"{path}: {a} != {b}"
    if isinstance(a, list | tuple):
        if len(a) != len(b):
            return f"{path}: length {len(a)} != {len(b)}"
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            if (r := diff(x, y, f"{path}[{i}]")) is not None:
                return r
        return None
    if isinstance(a, M.MAVLink_message | M.MAVLink_header):
        if list(vars(a)) != list(vars(b)):
            return f"{path}: attributes {list(vars(a))} != {list(vars(b))}"
        for k, v in vars(a).items():
            if (r := diff(v, vars(b)[k], f"{path}.{k}")) is not None:
                return r
        return None
    return None if a == b else f"{path}: {a!r} != {b!r}"


def assert_same(a: Any, b: Any) -> None:
    r = diff(a, b)
    assert r is None, r


def pymavlink_parse(data: bytes) -> list[Any]:
    p = M.MAVLink(None)
    p.robust_parsing = True
    return p.parse_buffer(data) or []


def raw_frame(cls: Any, payload: bytes, seq: int = 0, sysid: int = 1, compid: int = 1,
              v1: bool = False, iflags: int = 0, cflags: int = 0) -> bytes:
    """A frame of a payload as given (no truncation), with a good CRC."""
    if v1:
        body = struct.pack("<BBBBBB", 0xFE, len(payload), seq, sysid, compid, cls.id) + payload
    else:
        body = struct.pack("<BBBBBBBHB", 0xFD, len(payload), iflags, cflags, seq, sysid,
                           compid, cls.id & 0xFFFF, cls.id >> 16) + payload
    crc = M.x25crc(body[1:] + bytes([cls.crc_extra])).crc
    return body + struct.pack("<H", crc)


# --- every message of the dialect, random payloads ----------------------------------------

@pytest.mark.parametrize("msg_id", sorted(M.mavlink_map))
def test_every_dialect_message_random_payloads(msg_id: int) -> None:
    """Random payloads (full, truncated, over-long, MAVLink 1): parse_datagram gives what
    pymavlink's parser gives; packing the decoded message gives pymavlink's bytes and leaves
    the same attributes on the message."""
    cls = M.mavlink_map[msg_id]
    rng = random.Random(msg_id)
    size = cls.unpacker.size
    for k in range(24):
        pl = bytes(rng.getrandbits(8) if rng.random() < 0.7 else 0 for _ in range(size))
        if k % 4 == 1:
            pl = pl.rstrip(b"\0") or pl[:1]  # as a MAVLink 2 sender truncates
        elif k % 4 == 2:
            pl = pl[:rng.randrange(1, size + 1)]  # any shorter payload
        elif k % 4 == 3 and size < 255:
            pl += bytes(rng.getrandbits(8) for _ in range(rng.randrange(1, 256 - size)))
        v1 = k % 6 == 5 and msg_id < 256
        fr = raw_frame(cls, pl, seq=k, sysid=rng.randrange(256), compid=rng.randrange(256),
                       v1=v1, cflags=rng.choice([0, 0, 1, 0x80]) if not v1 else 0)
        ref = pymavlink_parse(fr)
        got = codec.parse_datagram(fr)
        assert got is not None and len(ref) == len(got) == 1
        assert_same(ref[0], got[0])
        # pack what was decoded, both ways
        m1, m2 = ref[0], copy.deepcopy(ref[0])
        mav1 = M.MAVLink(None, rng.randrange(256), rng.randrange(256))
        mav2 = M.MAVLink(None, mav1.srcSystem, mav1.srcComponent)
        mav1.seq = mav2.seq = rng.randrange(256)
        assert codec.pack_frame(m2, mav2) == m1.pack(mav1)
        assert_same(m1, m2)


# --- the exchanged messages, random field values -----------------------------------------

_INT_RANGES = {"uint8_t": (0, 2**8 - 1), "int8_t": (-(2**7), 2**7 - 1),
               "uint16_t": (0, 2**16 - 1), "int16_t": (-(2**15), 2**15 - 1),
               "uint32_t": (0, 2**32 - 1), "int32_t": (-(2**31), 2**31 - 1),
               "uint64_t": (0, 2**64 - 1), "int64_t": (-(2**63), 2**63 - 1)}


def _float_st(fieldtype: str) -> st.SearchStrategy[float]:
    specials = st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -0.0, 1e-45, 3.4e38])
    if fieldtype == "float":
        return st.one_of(specials, st.floats(width=32, allow_nan=True, allow_infinity=True))
    return st.one_of(specials, st.floats(allow_nan=True, allow_infinity=True))


def _field_st(cls: Any, name: str) -> st.SearchStrategy[Any]:
    ftype = cls.fieldtypes[cls.fieldnames.index(name)]
    n = cls.array_lengths[cls.ordered_fieldnames.index(name)]
    if ftype == "char":
        # mostly text, sometimes any bytes; up to the field length, sometimes longer
        return st.one_of(st.binary(max_size=n + 2),
                         st.text("abcXYZ_ 09", max_size=n).map(str.encode))
    elem: st.SearchStrategy[Any]
    if ftype in ("float", "double"):
        elem = _float_st(ftype)
    else:
        lo, hi = _INT_RANGES[ftype]
        elem = st.one_of(st.just(0), st.integers(lo, hi))
    if n:
        return st.lists(elem, min_size=n, max_size=n)
    return elem


@st.composite
def _message_args(draw: Any, cls: Any) -> list[Any]:
    return [draw(_field_st(cls, name)) for name in cls.fieldnames]


def _exchanged_params() -> list[Any]:
    return [pytest.param(CLASSES[name], id=name) for name in EXCHANGED]


@pytest.mark.parametrize("cls", _exchanged_params())
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_exchanged_messages_bytes_and_objects(cls: Any, data: Any) -> None:
    """A message with random field values (NaN, infinities, -0.0, extreme integers, strings
    of any length): FastEncoder.send writes pymavlink's bytes with pymavlink's seq and leaves
    the same attributes on the message; parse_datagram of those bytes gives pymavlink's
    message, alone and in a datagram with others."""
    args = data.draw(_message_args(cls))
    sysid, compid, seq = (data.draw(st.integers(0, 255)) for _ in range(3))
    m1, m2 = cls(*copy.deepcopy(args)), cls(*copy.deepcopy(args))
    out1: list[bytes] = []
    out2: list[bytes] = []

    class W:
        def __init__(self, out: list[bytes]) -> None:
            self.write = lambda b: out.append(bytes(b))

    slow, fast = M.MAVLink(W(out1), sysid, compid), codec.FastEncoder(W(out2), sysid, compid)
    slow.seq = fast.seq = seq
    try:
        slow.send(m1)
    except Exception as exc:  # e.g. a double out of float range for a float field
        with pytest.raises(type(exc)):
            fast.send(m2)
        return
    fast.send(m2)
    assert out1 == out2
    assert (slow.seq, slow.total_packets_sent, slow.total_bytes_sent) == (
        fast.seq, fast.total_packets_sent, fast.total_bytes_sent)
    assert_same(m1, m2)
    frame = out1[0]
    ref, got = pymavlink_parse(frame), codec.parse_datagram(frame)
    assert got is not None
    assert_same(ref, got)
    assert got[0].to_dict().keys() == ref[0].to_dict().keys()
    # in a datagram, between others (and a MAVLink 1 frame when the id fits)
    hb = M.MAVLink(None, 1, 1)
    others = [bytes(hb.heartbeat_encode(2, 12, 0, 0, 4).pack(hb)),
              bytes(hb.attitude_encode(1, 0.1, 0.2, 0.3, 0, 0, 0).pack(hb, force_mavlink1=True))]
    if cls.id < 256:
        v1 = bytes(copy.deepcopy(m1).pack(M.MAVLink(None, 3, 4), force_mavlink1=True))
        others.append(v1)
    datagram = others[0] + frame + b"".join(others[1:]) + frame
    ref, got = pymavlink_parse(datagram), codec.parse_datagram(datagram)
    assert got is not None
    assert_same(ref, got)


def test_ordinary_values_to_dict_and_accessors() -> None:
    """What consumers use: get_*(), attributes, arrays as lists, strings, to_dict()."""
    enc = M.MAVLink(None, 1, 1)
    q = [1.0, 0.0, 0.0, 0.0]
    cov = [math.nan] + [0.0] * 20
    frames = [enc.odometry_encode(5, 1, 12, 1.0, 2.0, 3.0, q, 0, 0, 0, 0, 0, 0, cov, cov, 1, 2,
                                  100),
              enc.statustext_encode(4, b"hello"),
              enc.param_value_encode(b"MPC_LAND_SPEED", 0.7, 9, 100, 3)]
    data = b""
    for m in frames:
        data += bytes(m.pack(enc))
        enc.seq += 1
    got = codec.parse_datagram(data)
    assert got is not None
    odo, text, pv = got
    assert (odo.get_type(), odo.get_msgId(), odo.get_srcSystem(), odo.get_srcComponent(),
            odo.get_seq(), odo.get_signed()) == ("ODOMETRY", 331, 1, 1, 0, False)
    assert odo.q == q and isinstance(odo.pose_covariance, list)
    assert math.isnan(odo.pose_covariance[0]) and odo.quality == 100
    assert text.text == "hello" and text.get_seq() == 1
    assert pv.param_id == "MPC_LAND_SPEED" and pv.to_dict()["param_id"] == "MPC_LAND_SPEED"
    assert diff([m.to_dict() for m in got][1:],
                [m.to_dict() for m in pymavlink_parse(data)][1:]) is None
    assert got[0].get_msgbuf() == bytearray(frames[0].get_msgbuf())


# --- damaged datagrams: the same messages and counters as pymavlink -----------------------

def _pool() -> list[bytes]:
    """Frames to build datagrams from: good v2 (truncated payloads), v1, signed, unknown id,
    other incompat flags."""
    enc = M.MAVLink(None, 1, 1)
    cov = [math.nan] + [0.0] * 20
    msgs = [enc.heartbeat_encode(2, 12, 129, 0x00060000, 4),
            enc.attitude_quaternion_encode(1, 1, 0, 0, 0, 0.1, 0.2, 0.3),
            enc.odometry_encode(5, 1, 12, 1, 2, 3, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, cov, cov),
            enc.local_position_ned_encode(7, 0, 0, 0, 0, 0, 0),
            enc.statustext_encode(6, b"armed"),
            enc.set_attitude_target_encode(9, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5)]
    pool = []
    for i, m in enumerate(msgs):
        enc.seq = i
        pool.append(bytes(m.pack(enc)))
        if m.id < 256:
            pool.append(bytes(copy.deepcopy(m).pack(enc, force_mavlink1=True)))
    signer = M.MAVLink(None, 1, 1)
    signer.signing.secret_key = b"\x42" * 32
    signer.signing.sign_outgoing = True
    signer.signing.timestamp = 1
    pool.append(bytes(msgs[0].pack(signer)))
    unknown = bytearray(pool[0])
    unknown[7] = 0xEE
    pool.append(bytes(unknown))
    pool.append(raw_frame(CLASSES["HEARTBEAT"], bytes(9), iflags=0x02))
    return pool


def _link(fast: bool) -> tuple[MavLink, list[Any]]:
    link = MavLink(parse_url("udpin:127.0.0.1:0"), 245, 191)
    link.fast_codec = fast
    got: list[Any] = []
    link.add_callback(got.append)
    return link, got


@st.composite
def _datagram(draw: Any, pool: list[bytes]) -> bytes:
    frames = draw(st.lists(st.sampled_from(pool), min_size=0, max_size=5))
    data = bytearray(b"".join(frames))
    for _ in range(draw(st.integers(0, 2))):
        op = draw(st.sampled_from(["flip", "cut", "garbage", "drop"]))
        if not data and op != "garbage":
            continue
        at = draw(st.integers(0, max(len(data) - 1, 0)))
        if op == "flip":
            data[at] ^= 1 << draw(st.integers(0, 7))
        elif op == "cut":
            del data[at:]
        elif op == "garbage":
            data[at:at] = draw(st.binary(min_size=1, max_size=12))
        else:
            del data[at]
    return bytes(data)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_damaged_datagrams_same_messages_and_counters(data: Any) -> None:
    """Sequences of datagrams made of good, MAVLink 1, signed, unknown and bad-flag frames,
    concatenated, bit-flipped, cut short, with garbage in between: the fast link delivers the
    same messages and counts the same as a link that parses everything with pymavlink."""
    pool = _pool()
    datagrams = data.draw(st.lists(_datagram(pool), min_size=1, max_size=6))
    fast, got_fast = _link(True)
    slow, got_slow = _link(False)
    for d in datagrams:
        fast._datagram(d, ("127.0.0.1", 1))
        slow._datagram(d, ("127.0.0.1", 1))
    assert fast.counters == slow.counters
    assert_same(got_fast, got_slow)
    assert fast.pending() == slow.pending() == len(got_fast)
    for name in ("total_bytes_received", "total_packets_received"):
        if fast.counters.bad_frames == fast.counters.unknown_messages == 0:
            assert getattr(fast._parser, name) == getattr(slow._parser, name)


def test_fast_path_takes_clean_datagrams_only() -> None:
    pool = _pool()
    good = pool[:-3]  # v2 and v1 frames of known ids
    assert len(codec.parse_datagram(b"".join(good)) or []) == len(good) == 11
    assert codec.parse_datagram(b"") == []
    for bad in pool[-3:]:  # signed, unknown id, incompat flags 2
        assert codec.parse_datagram(good[0] + bad) is None
    assert codec.parse_datagram(good[0][:-1]) is None
    assert codec.parse_datagram(b"\x00" + good[0]) is None
    flipped = bytearray(good[0])
    flipped[-1] ^= 1
    assert codec.parse_datagram(bytes(flipped)) is None


def test_link_encoders_are_fast_and_signing_stays_with_pymavlink() -> None:
    link = MavLink(parse_url("udpout:127.0.0.1:9"), 1, 1)
    wire: list[bytes] = []
    link._write = wire.append  # type: ignore[method-assign, assignment]
    ref = M.MAVLink(None, 1, 1)
    for i in range(300):  # seq wraps
        link.send(link.mav.timesync_encode(i, i * 3))
    link.send(link.mav.heartbeat_encode(2, 12, 0, 0, 4), source_system=2)
    assert isinstance(link.mav, codec.FastEncoder)
    expected = [bytes(ref.timesync_encode(i, i * 3).pack(ref)) for i in range(300)
                if ref.__setattr__("seq", i % 256) is None]
    assert wire[:300] == expected
    assert wire[300] == bytes(M.MAVLink(None, 2, 1).heartbeat_encode(2, 12, 0, 0, 4)
                              .pack(M.MAVLink(None, 2, 1)))
    assert link.mav.seq == 300 % 256
    signed = MavLink(parse_url("udpout:127.0.0.1:9"), 1, 1, signing_key=b"\x01" * 32)
    assert not signed.fast_codec
    swire: list[bytes] = []
    signed._write = swire.append  # type: ignore[method-assign, assignment]
    signed.send(signed.mav.heartbeat_encode(2, 12, 0, 0, 4))
    assert swire[0][2] & M.MAVLINK_IFLAG_SIGNED and len(swire[0]) == 12 + 9 + 13
