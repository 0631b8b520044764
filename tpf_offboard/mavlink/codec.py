"""Fast MAVLink framing for the hot paths of :mod:`tpf_offboard.mavlink.transport`.

pymavlink's parser walks a datagram a frame at a time through ``parse_char`` and decodes each
frame with generic per-field Python loops; its packer strips trailing zeros a byte at a time and
builds several intermediate objects. Here both are done with one precompiled ``struct`` per
message id, ``fastcrc`` for the checksum and per-message builder functions generated (once, on
first use of an id) from pymavlink's own message classes, so the results are the same objects
pymavlink makes:

* :func:`parse_datagram` decodes a datagram made only of good, unsigned MAVLink 2 (incompat
  flags 0) or MAVLink 1 frames of known ids, back to back; it returns ``None`` for anything
  else (garbage, bad CRC, unknown id, signed or truncated frames, ...), and then the caller
  hands the whole datagram to pymavlink so that every error is reported exactly as before;
* :class:`FastEncoder` is pymavlink's ``MAVLink`` whose ``send`` packs unsigned MAVLink 2 frames
  itself (same bytes, same ``seq`` and counters, same attributes left on the message); signed,
  forced MAVLink 1 or send-callback sends go through pymavlink.

A message whose class pymavlink builds in a way the generated code cannot mirror exactly (its
constructor transforms an argument, e.g. STATUSTEXT's ``text``) is built by calling that
constructor, as pymavlink's ``decode`` does. tests/test_codec.py checks bytes and message
objects against pymavlink for every message the project exchanges.
"""

from __future__ import annotations

import ast
import inspect
import operator
import struct
import textwrap
from typing import Any, Final

from fastcrc import crc16
from pymavlink.dialects.v20 import common as mavlink2

_crc: Final = crc16.mcrf4xx
_new: Final = object.__new__
_Header = mavlink2.MAVLink_header
_H2: Final = struct.Struct("<BBBBBBHB")  # MAVLink 2 header after STX: len .. msgid (24 bit)
_H1: Final = struct.Struct("<BBBBB")  # MAVLink 1 header after STX: len, seq, sys, comp, msgid
_H2_TX: Final = struct.Struct("<BBBBBBBHB")
_CRC: Final = struct.Struct("<H")
STX_V2: Final = mavlink2.PROTOCOL_MARKER_V2
STX_V1: Final = mavlink2.PROTOCOL_MARKER_V1

#: the attributes ``MAVLink_message.__init__`` sets (checked for each message class)
_BASE_ATTRS: Final = frozenset({"_header", "_payload", "_msgbuf", "_crc", "_fieldnames", "_type",
                                "_signed", "_link_id", "_instances", "_instance_field",
                                "_instance_offset"})
#: of those, the ones ``decode`` sets from the frame (the builder's arguments)
_DECODED: Final = {"_header": "header", "_payload": "msgbuf[6:-2]", "_msgbuf": "msgbuf",
                   "_crc": "crc"}


def _header_is_plain() -> bool:
    """``MAVLink_header`` is a plain object whose ``__dict__`` can be made directly."""
    h = _Header(0, 1, 2, 3, 4, 5, 6)
    return getattr(h, "__dict__", None) == {
        "mlen": 3, "seq": 4, "srcSystem": 5, "srcComponent": 6, "msgId": 0,
        "incompat_flags": 1, "compat_flags": 2} and list(vars(h)) == [
        "mlen", "seq", "srcSystem", "srcComponent", "msgId", "incompat_flags", "compat_flags"]


_PLAIN_HEADER: Final = _header_is_plain()


def make_header(msg_id: int, incompat_flags: int, compat_flags: int, mlen: int, seq: int,
                src_system: int, src_component: int) -> Any:
    """``MAVLink_header(...)``, without running its ``__init__`` when that is equivalent."""
    if not _PLAIN_HEADER:
        return _Header(msg_id, incompat_flags, compat_flags, mlen, seq, src_system,
                       src_component)
    h = _new(_Header)  # attribute stores, in __init__'s order (faster than a __dict__)
    h.mlen = mlen
    h.seq = seq
    h.srcSystem = src_system
    h.srcComponent = src_component
    h.msgId = msg_id
    h.incompat_flags = incompat_flags
    h.compat_flags = compat_flags
    return h


class _Probe:
    """A distinct placeholder argument for checking what a message constructor does."""


def _plain_constructor(cls: type) -> dict[str, Any] | None:
    """For a message class whose constructor only stores its arguments (and the base
    attributes), the attribute order and the constant base values; else None."""
    names: list[str] = list(cls.fieldnames)  # type: ignore[attr-defined]
    probes = [_Probe() for _ in names]
    try:
        m = cls(*probes)
        d = m.__dict__
    except Exception:
        return None
    if set(d) != _BASE_ATTRS | set(names) or len(d) != len(_BASE_ATTRS) + len(names):
        return None
    if any(d[n] is not p for n, p in zip(names, probes, strict=True)):
        return None
    template: dict[str, Any] = {}
    for k, v in d.items():
        if k in names or k in _DECODED:
            template[k] = None
        elif k == "_fieldnames":
            if v is not cls.fieldnames:  # type: ignore[attr-defined]
                return None
            template[k] = v
        elif v is None or type(v) in (bool, int, str):
            template[k] = v
        else:
            return None
    if template.get("_signed") is not False or template.get("_link_id") is not None \
            or template.get("_type") != cls.msgname:  # type: ignore[attr-defined]
        return None
    return template


class RxPlan:
    """How to decode one message id: payload size, CRC extra, unpacker and object builder."""

    __slots__ = ("build", "crc_extra", "size", "unpack", "unpack_from", "zeros")

    def __init__(self, cls: type) -> None:
        unpacker: struct.Struct = cls.unpacker  # type: ignore[attr-defined]
        self.size = unpacker.size
        self.crc_extra = bytes((cls.crc_extra,))  # type: ignore[attr-defined]
        self.unpack = unpacker.unpack
        self.unpack_from = unpacker.unpack_from
        self.zeros = bytes(self.size)
        self.build = _rx_builder(cls, unpacker)


def _rx_builder(cls: type, unpacker: struct.Struct) -> Any:
    """``build(t, header, msgbuf, crc)``: the message object pymavlink's ``decode`` makes from
    the unpacked tuple ``t`` (generated code: fields in declaration order, arrays as lists,
    strings stripped of trailing NULs)."""
    orders: list[int] = cls.orders  # type: ignore[attr-defined]
    lengths: list[int] = cls.lengths  # type: ignore[attr-defined]
    names: list[str] = cls.fieldnames  # type: ignore[attr-defined]
    zero = unpacker.unpack(bytes(unpacker.size))
    args: list[str] = []
    for order in orders:
        n = lengths[order]
        tip = sum(lengths[:order])
        if isinstance(zero[tip], bytes):
            args.append(f"t[{tip}].rstrip(b'\\x00')")
        elif n == 1:
            args.append(f"t[{tip}]")
        else:
            args.append(f"list(t[{tip}:{tip + n}])")
    ns: dict[str, Any] = {"_cls": cls, "_new": _new}
    template = _plain_constructor(cls)
    if template is not None:
        # attribute stores in the constructor's order: the same __dict__, and faster than
        # making one (CPython keeps such instances' values inline)
        lines = ["    m = _new(_cls)"]
        for k, v in template.items():
            if k in _DECODED:
                value = _DECODED[k]
            elif k in names:
                value = args[names.index(k)]
            else:
                value = "_c" + k
                ns[value] = v
            lines.append(f"    m.{k} = {value}")
        body = "\n".join([*lines, "    return m\n"])
    else:
        # as decode: construct, then the frame's attributes in decode's order
        body = (f"    m = _cls({', '.join(args)})\n"
                "    m._signed = False\n"
                "    m._msgbuf = msgbuf\n"
                "    m._payload = msgbuf[6:-2]\n"
                "    m._crc = crc\n"
                "    m._header = header\n"
                "    return m\n")
    src = f"def build(t, header, msgbuf, crc):\n{body}"
    exec(compile(src, f"<mavlink rx {cls.msgname}>", "exec"), ns)  # type: ignore[attr-defined]
    return ns["build"]


_rx_plans: dict[int, RxPlan | None] = {}


def rx_plan(msg_id: int) -> RxPlan | None:
    """The decoding plan of a message id (None: not in the dialect)."""
    try:
        return _rx_plans[msg_id]
    except KeyError:
        cls = mavlink2.mavlink_map.get(msg_id)
        plan = RxPlan(cls) if cls is not None else None
        _rx_plans[msg_id] = plan
        return plan


#: pymavlink's MAV_IGNORE_CRC: bad CRCs accepted; left to pymavlink
ENABLED: Final = not mavlink2.MAVLINK_IGNORE_CRC


def parse_datagram(data: bytes) -> list[Any] | None:
    """The messages of a datagram of good unsigned MAVLink 2 / MAVLink 1 frames of known ids,
    exactly as pymavlink's ``parse_buffer`` returns them; None when the datagram holds
    anything else (the caller then parses it with pymavlink)."""
    n = len(data)
    i = 0
    out: list[Any] = []
    plans = _rx_plans
    crc16f = _crc
    while i < n:
        stx = data[i]
        if stx == STX_V2:
            if i + 1 >= n:
                return None
            mlen = data[i + 1]
            end = i + 12 + mlen
            if end > n:
                return None
            _, iflags, cflags, seq, sysid, compid, idlo, idhi = _H2.unpack_from(data, i + 1)
            if iflags:
                return None
            msg_id = idlo | idhi << 16
            p = i + 10
        elif stx == STX_V1:
            if i + 1 >= n:
                return None
            mlen = data[i + 1]
            end = i + 8 + mlen
            if end > n:
                return None
            _, seq, sysid, compid, msg_id = _H1.unpack_from(data, i + 1)
            iflags = cflags = 0
            p = i + 6
        else:
            return None
        plan = plans.get(msg_id)
        if plan is None:
            plan = rx_plan(msg_id)
            if plan is None:
                return None
        crc = data[end - 2] | data[end - 1] << 8
        if crc16f(plan.crc_extra, crc16f(data[i + 1:end - 2], 0xFFFF)) != crc:
            return None
        if mlen >= plan.size:
            t = plan.unpack_from(data, p)
        else:  # MAVLink 2 trailing-zero truncation
            t = plan.unpack(data[p:p + mlen] + plan.zeros[mlen:])
        if _PLAIN_HEADER:  # make_header, inline
            header = _new(_Header)
            header.mlen = mlen
            header.seq = seq
            header.srcSystem = sysid
            header.srcComponent = compid
            header.msgId = msg_id
            header.incompat_flags = iflags
            header.compat_flags = cflags
        else:
            header = _Header(msg_id, iflags, cflags, mlen, seq, sysid, compid)
        try:
            m = plan.build(t, header, bytearray(data[i:end]), crc)
        except Exception:
            return None  # pymavlink reports it ("Unable to instantiate ...")
        out.append(m)
        i = end
    return out


# --- sending -----------------------------------------------------------------------------


class TxPlan:
    """How to pack one message class: its payload function (pymavlink's own ``pack`` argument
    expressions, compiled), CRC extra and id bytes."""

    __slots__ = ("crc_extra", "id_hi", "id_lo", "msg_id", "payload")

    def __init__(self, cls: type, payload: Any) -> None:
        self.msg_id: int = cls.id  # type: ignore[attr-defined]
        self.id_lo = self.msg_id & 0xFFFF
        self.id_hi = self.msg_id >> 16
        self.crc_extra = bytes((cls.crc_extra,))  # type: ignore[attr-defined]
        self.payload = payload


def _tx_payload(cls: type) -> Any:
    """``payload(msg) -> bytes``: the ``self.unpacker.pack(...)`` call of the class's ``pack``
    (``return self._pack(mav, self.crc_extra, self.unpacker.pack(...), force_mavlink1=...)``),
    compiled on its own; None if ``pack`` is not of that form."""
    pack = cls.__dict__.get("pack")
    if pack is None:
        return None
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(pack)))
    except (OSError, TypeError, SyntaxError):
        return None
    fn = tree.body[0]
    if not isinstance(fn, ast.FunctionDef) or len(fn.body) != 1:
        return None
    ret = fn.body[0]
    if not (isinstance(ret, ast.Return) and isinstance(ret.value, ast.Call)):
        return None
    call = ret.value
    if ast.unparse(call.func) != "self._pack" or len(call.args) != 3 \
            or ast.unparse(call.args[0]) != "mav" \
            or ast.unparse(call.args[1]) != "self.crc_extra" \
            or [(k.arg, ast.unparse(k.value)) for k in call.keywords] != [
                ("force_mavlink1", "force_mavlink1")]:
        return None
    inner = call.args[2]
    if not (isinstance(inner, ast.Call) and ast.unparse(inner.func) == "self.unpacker.pack"
            and not inner.keywords):
        return None
    ns: dict[str, Any] = {"_pack": cls.unpacker.pack}  # type: ignore[attr-defined]
    src = f"def payload(self):\n    return _pack({', '.join(_array_runs(inner.args, ns))})\n"
    exec(compile(src, f"<mavlink tx {cls.__name__}>", "exec"), ns)
    return ns["payload"]


def _element(node: ast.expr) -> tuple[str, int] | None:
    """``self.NAME[K]`` -> (NAME, K)."""
    if isinstance(node, ast.Subscript) and isinstance(node.slice, ast.Constant) \
            and type(node.slice.value) is int and isinstance(node.value, ast.Attribute) \
            and isinstance(node.value.value, ast.Name) and node.value.value.id == "self":
        return node.value.attr, node.slice.value
    return None


def _array_runs(args: list[ast.expr], ns: dict[str, Any]) -> list[str]:
    """The argument expressions, each run ``self.a[0], self.a[1], ..., self.a[k-1]`` written
    ``*_gk(self.a)`` with ``_gk = operator.itemgetter(0, ..., k-1)`` (the same ``__getitem__``
    calls in the same order, in C)."""
    out: list[str] = []
    i = 0
    while i < len(args):
        el = _element(args[i])
        k = 0
        if el is not None and el[1] == 0:
            while i + k < len(args) and _element(args[i + k]) == (el[0], k):
                k += 1
        if k >= 2:
            assert el is not None
            ns[f"_g{k}"] = operator.itemgetter(*range(k))
            out.append(f"*_g{k}(self.{el[0]})")
            i += k
        else:
            out.append(ast.unparse(args[i]))
            i += 1
    return out


_tx_plans: dict[type, TxPlan | None] = {}


def tx_plan(cls: type) -> TxPlan | None:
    """The packing plan of a message class (None: leave it to pymavlink)."""
    try:
        return _tx_plans[cls]
    except KeyError:
        plan = None
        if mavlink2.mavlink_map.get(getattr(cls, "id", -1)) is cls:
            payload = _tx_payload(cls)
            if payload is not None:
                plan = TxPlan(cls, payload)
        _tx_plans[cls] = plan
        return plan


def pack_frame(msg: Any, mav: Any) -> bytes | None:
    """The unsigned MAVLink 2 frame pymavlink's ``msg.pack(mav)`` makes, leaving the same
    ``_payload``, ``_header``, ``_msgbuf`` and ``_crc`` on ``msg``; None if the message class
    has no plan (the caller then uses pymavlink)."""
    cls = type(msg)
    plan = _tx_plans.get(cls)
    if plan is None:
        plan = tx_plan(cls)
        if plan is None:
            return None
    payload: bytes = plan.payload(msg)
    stripped = payload.rstrip(b"\x00")
    plen = len(stripped)
    if plen == 0:  # pymavlink keeps one byte of an all-zero payload
        plen = min(len(payload), 1)
        stripped = payload[:plen]
    seq = mav.seq
    src_system = mav.srcSystem
    src_component = mav.srcComponent
    body = _H2_TX.pack(STX_V2, plen, 0, 0, seq, src_system, src_component, plan.id_lo,
                       plan.id_hi) + stripped
    crc = _crc(plan.crc_extra, _crc(body[1:], 0xFFFF))
    frame = body + _CRC.pack(crc)
    msg._payload = stripped
    msg._header = make_header(plan.msg_id, 0, 0, plen, seq, src_system, src_component)
    msg._msgbuf = bytearray(frame)
    msg._crc = crc
    return frame


class FastEncoder(mavlink2.MAVLink):
    """pymavlink's ``MAVLink`` whose ``send`` packs unsigned MAVLink 2 frames with
    :func:`pack_frame` (signed, forced MAVLink 1 and send-callback sends: pymavlink's)."""

    def send(self, mavmsg: mavlink2.MAVLink_message, force_mavlink1: bool = False) -> None:
        if force_mavlink1 or self.signing.sign_outgoing or self.send_callback is not None:
            super().send(mavmsg, force_mavlink1=force_mavlink1)
            return
        buf = pack_frame(mavmsg, self)
        if buf is None:
            super().send(mavmsg)
            return
        mav: Any = self  # (pymavlink's attributes are untyped)
        mav.file.write(buf)
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(buf)
