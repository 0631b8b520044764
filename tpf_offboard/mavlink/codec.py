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
_DECODED: Final = {"_header": "h", "_payload": "msgbuf[6:-2]", "_msgbuf": "msgbuf",
                   "_crc": "crc"}


def _header_is_plain() -> bool:
    """``MAVLink_header`` is a plain object whose ``__dict__`` can be made directly."""
    h = _Header(0, 1, 2, 3, 4, 5, 6)
    return getattr(h, "__dict__", None) == {
        "mlen": 3, "seq": 4, "srcSystem": 5, "srcComponent": 6, "msgId": 0,
        "incompat_flags": 1, "compat_flags": 2} and list(vars(h)) == [
        "mlen", "seq", "srcSystem", "srcComponent", "msgId", "incompat_flags", "compat_flags"]


_PLAIN_HEADER: Final = _header_is_plain()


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


def _rx_decoder(cls: type) -> Any:
    """``decode(data, i, end, p, hdr)``: the message object pymavlink's ``decode`` makes of the
    frame ``data[i:end]`` (payload from ``p``; ``hdr`` = length, incompat flags, compat flags,
    seq, system, component), or None for a bad CRC. Generated code: CRC with the message's
    CRC extra, truncated payload zero-extended, one precompiled unpack, the fields set in the
    constructor's order (arrays as lists, strings stripped of trailing NULs), the frame's
    attributes as ``decode`` sets them."""
    unpacker: struct.Struct = cls.unpacker  # type: ignore[attr-defined]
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
    ns: dict[str, Any] = {"_cls": cls, "_new": _new, "_Header": _Header, "_crc16": _crc,
                          "_extra": bytes((cls.crc_extra,)),  # type: ignore[attr-defined]
                          "_unpack": unpacker.unpack, "_unpack_from": unpacker.unpack_from,
                          "_zeros": bytes(unpacker.size)}
    msg_id: int = cls.id  # type: ignore[attr-defined]
    lines = ["def decode(data, i, end, p, hdr):",
             "    mlen = hdr[0]",
             "    crc = data[end - 2] | data[end - 1] << 8",
             "    if _crc16(_extra, _crc16(data[i + 1:end - 2], 0xFFFF)) != crc:",
             "        return None",
             f"    if mlen >= {unpacker.size}:",
             "        t = _unpack_from(data, p)",
             "    else:  # MAVLink 2 trailing-zero truncation",
             "        t = _unpack(data[p:p + mlen] + _zeros[mlen:])"]
    if _PLAIN_HEADER:  # MAVLink_header(...) without its __init__: attribute stores, same order
        lines += ["    h = _new(_Header)", "    h.mlen = mlen", "    h.seq = hdr[3]",
                  "    h.srcSystem = hdr[4]", "    h.srcComponent = hdr[5]",
                  f"    h.msgId = {msg_id}", "    h.incompat_flags = hdr[1]",
                  "    h.compat_flags = hdr[2]"]
    else:
        lines.append(f"    h = _Header({msg_id}, hdr[1], hdr[2], mlen, hdr[3], hdr[4], hdr[5])")
    lines.append("    msgbuf = bytearray(data[i:end])")
    template = _plain_constructor(cls)
    if template is not None:
        # attribute stores in the constructor's order: the same __dict__, and faster than
        # running __init__ or making a dict (CPython keeps such instances' values inline)
        lines.append("    m = _new(_cls)")
        for k, v in template.items():
            if k in _DECODED:
                value = _DECODED[k]
            elif k in names:
                value = args[names.index(k)]
            else:
                value = "_c" + k
                ns[value] = v
            lines.append(f"    m.{k} = {value}")
    else:
        # as decode: construct, then the frame's attributes in decode's order
        lines += [f"    m = _cls({', '.join(args)})", "    m._signed = False",
                  "    m._msgbuf = msgbuf", "    m._payload = msgbuf[6:-2]", "    m._crc = crc",
                  "    m._header = h"]
    lines.append("    return m\n")
    src = "\n".join(lines)
    exec(compile(src, f"<mavlink rx {cls.msgname}>", "exec"), ns)  # type: ignore[attr-defined]
    return ns["decode"]


_decoders: dict[int, Any] = {}


def rx_decoder(msg_id: int) -> Any:
    """The decoder of a message id (None: not in the dialect; not cached, so that garbage
    with random ids cannot grow the cache).

    Parameters
    ----------
    msg_id : int
        The MAVLink message id.

    Returns
    -------
    callable or None
        The payload decoder of that message, or None.
    """
    dec = _decoders.get(msg_id)
    if dec is None:
        cls = mavlink2.mavlink_map.get(msg_id)
        if cls is None:
            return None
        dec = _decoders[msg_id] = _rx_decoder(cls)
    return dec


#: pymavlink's MAV_IGNORE_CRC: bad CRCs accepted; left to pymavlink
ENABLED: Final = not mavlink2.MAVLINK_IGNORE_CRC


def parse_datagram(data: bytes) -> list[Any] | None:
    """The messages of a datagram of good unsigned MAVLink 2 / MAVLink 1 frames of known ids,
    exactly as pymavlink's ``parse_buffer`` returns them; None when the datagram holds
    anything else (the caller then parses it with pymavlink).

    Parameters
    ----------
    data : bytes
        One UDP datagram.

    Returns
    -------
    list of pymavlink message, or None
        The decoded messages in order, or None.
    """
    n = len(data)
    i = 0
    out: list[Any] = []
    decoders = _decoders
    while i < n:
        stx = data[i]
        if stx == STX_V2:
            if i + 1 >= n:
                return None
            end = i + 12 + data[i + 1]
            if end > n:
                return None
            hdr = _H2.unpack_from(data, i + 1)
            if hdr[1]:  # incompat flags: signed, or unknown to this parser
                return None
            msg_id = hdr[6] | hdr[7] << 16
            p = i + 10
        elif stx == STX_V1:
            if i + 1 >= n:
                return None
            end = i + 8 + data[i + 1]
            if end > n:
                return None
            mlen, seq, sysid, compid, msg_id = _H1.unpack_from(data, i + 1)
            hdr = (mlen, 0, 0, seq, sysid, compid)
            p = i + 6
        else:
            return None
        dec = decoders.get(msg_id)
        if dec is None:
            dec = rx_decoder(msg_id)
            if dec is None:
                return None
        try:
            m = dec(data, i, end, p, hdr)
        except Exception:
            return None  # pymavlink reports it ("Unable to instantiate ...")
        if m is None:  # bad CRC
            return None
        out.append(m)
        i = end
    return out


# --- sending -----------------------------------------------------------------------------


def _tx_packer(cls: type) -> Any:
    """``pack(msg, mav) -> bytes``: what pymavlink's ``msg.pack(mav)`` does for an unsigned
    MAVLink 2 frame, as one generated function: the payload from the ``self.unpacker.pack(...)``
    argument expressions of the class's own ``pack`` (``return self._pack(mav,
    self.crc_extra, self.unpacker.pack(...), force_mavlink1=force_mavlink1)``; None if it is
    not of that form), trailing zeros stripped (one byte kept), header, CRC, and the same
    attributes set on ``msg`` in the same order as ``MAVLink_message._pack``."""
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
    msg_id: int = cls.id  # type: ignore[attr-defined]
    ns: dict[str, Any] = {"_pack": cls.unpacker.pack,  # type: ignore[attr-defined]
                          "_extra": bytes((cls.crc_extra,)),  # type: ignore[attr-defined]
                          "_crc16": _crc, "_new": _new, "_Header": _Header,
                          "_hpack": _H2_TX.pack, "_cpack": _CRC.pack}
    lines = ["def pack(self, mav):",
             f"    payload = _pack({', '.join(_array_runs(inner.args, ns))})",
             "    stripped = payload.rstrip(b'\\x00')",
             "    plen = len(stripped)",
             "    if plen == 0:  # pymavlink keeps one byte of an all-zero payload",
             "        plen = min(len(payload), 1)",
             "        stripped = payload[:plen]",
             "    self._payload = stripped",
             "    seq = mav.seq",
             "    src_system = mav.srcSystem",
             "    src_component = mav.srcComponent"]
    if _PLAIN_HEADER:
        lines += ["    h = _new(_Header)", "    h.mlen = plen", "    h.seq = seq",
                  "    h.srcSystem = src_system", "    h.srcComponent = src_component",
                  f"    h.msgId = {msg_id}", "    h.incompat_flags = 0", "    h.compat_flags = 0"]
    else:
        lines.append(f"    h = _Header({msg_id}, 0, 0, plen, seq, src_system, src_component)")
    lines += ["    self._header = h",
              f"    body = _hpack(253, plen, 0, 0, seq, src_system, src_component, "
              f"{msg_id & 0xFFFF}, {msg_id >> 16}) + stripped",
              "    crc = _crc16(_extra, _crc16(body[1:], 0xFFFF))",
              "    frame = body + _cpack(crc)",
              "    self._msgbuf = bytearray(frame)",
              "    self._crc = crc",
              "    return frame\n"]
    exec(compile("\n".join(lines), f"<mavlink tx {cls.__name__}>", "exec"), ns)
    return ns["pack"]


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


_packers: dict[type, Any] = {}


def tx_packer(cls: type) -> Any:
    """The packer of a message class (None: leave it to pymavlink).

    Parameters
    ----------
    cls : type
        A pymavlink message class.

    Returns
    -------
    callable or None
        The payload packer (cached per class), or None.
    """
    try:
        return _packers[cls]
    except KeyError:
        packer = None
        if mavlink2.mavlink_map.get(getattr(cls, "id", -1)) is cls:
            packer = _tx_packer(cls)
        _packers[cls] = packer
        return packer


def pack_frame(msg: Any, mav: Any) -> bytes | None:
    """The unsigned MAVLink 2 frame pymavlink's ``msg.pack(mav)`` makes, leaving the same
    ``_payload``, ``_header``, ``_msgbuf`` and ``_crc`` on ``msg``; None if the message class
    has no packer (the caller then uses pymavlink).

    Parameters
    ----------
    msg : pymavlink message
        The message to send.
    mav : pymavlink MAVLink
        The encoder: its source system and component, and the sequence number it advances.

    Returns
    -------
    bytes or None
        The frame, or None.
    """
    cls = type(msg)
    packer = _packers.get(cls)
    if packer is None:
        packer = tx_packer(cls)
        if packer is None:
            return None
    frame: bytes = packer(msg, mav)
    return frame


class FastEncoder(mavlink2.MAVLink):
    """pymavlink's ``MAVLink`` whose ``send`` packs unsigned MAVLink 2 frames with
    :func:`pack_frame` (signed, forced MAVLink 1 and send-callback sends: pymavlink's)."""

    def send(self, mavmsg: mavlink2.MAVLink_message, force_mavlink1: bool = False) -> None:
        """Pack and write one message as pymavlink's ``MAVLink.send`` does.

        Parameters
        ----------
        mavmsg : pymavlink message
            The message.
        force_mavlink1 : bool
            Send it as MAVLink 1 (pymavlink's path).
        """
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
