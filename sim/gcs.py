"""Ground-station manners of the plant, as pure functions: STATUSTEXT chunking (MAVLink 2
``id``/``chunk_seq``), answers to MAVLink FTP (FILE_TRANSFER_PROTOCOL) for a vehicle without a
file system, and the MAV_DATA_STREAM groups of REQUEST_DATA_STREAM mapped onto the plant's PX4
streams. No I/O: :class:`tpf_sim.vehicle.SimVehicle` encodes and sends what these return.

References (behaviour checked against the clients, not guessed): MAVLink's STATUSTEXT and FTP
message definitions (common.xml); MAVProxy's ``mavproxy_link`` (reassembles chunks by
``(system, component, id)``, a chunk shorter than 50 bytes or ``id == 0`` ends a text) and
``mavproxy_ftp`` / ``mavproxy_param`` (parameters are first asked for as
``@PARAM/param.pck`` over FTP; a NAK of the open makes it fall back to PARAM_REQUEST_LIST at
once, no answer makes it retry the open for about 3 s first).
"""

from __future__ import annotations

import struct
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Final

from tpf_offboard.mavlink.transport import mavlink2 as M

# --- STATUSTEXT --------------------------------------------------------------------------

#: bytes of text in one STATUSTEXT (char[50], NUL-terminated only when shorter)
STATUSTEXT_CHUNK_BYTES: Final = 50
#: chunk_seq is a uint8: a text is cut, with a marker, beyond this many chunks (12.7 kB)
STATUSTEXT_MAX_CHUNKS: Final = 256
#: ids of multi-chunk texts run 1..65535 (uint16; 0 means "a text of one chunk")
STATUSTEXT_ID_MAX: Final = 0xFFFF


@dataclass(frozen=True)
class TextChunk:
    """One STATUSTEXT of a (possibly longer) text: ``text`` <= 50 bytes ASCII, ``text_id`` 0
    for a text of one chunk, ``chunk_seq`` from 0."""

    text: bytes
    text_id: int
    chunk_seq: int


def statustext_chunks(text: str, text_id: int) -> list[TextChunk]:
    """The STATUSTEXT messages that carry ``text`` whole.

    Parameters
    ----------
    text
        The status line (any length). It goes as ASCII, other characters as Python escapes
        (``ü`` -> ``\\xfc``): receivers decode each chunk on its own and MAVProxy takes a
        chunk of fewer than 50 *characters* for the last one, so a multi-byte character would
        be mangled at a chunk border or end the text early.
    text_id
        The id of this text if it needs several chunks (1..65535, unique among the texts in
        flight); unused for a text of at most 50 bytes, which goes as one message with id 0.

    Returns
    -------
    list[TextChunk]
        50-byte chunks with ``chunk_seq`` 0, 1, ...; the last one is shorter than 50 bytes,
        so that a receiver knows the text has ended (an empty chunk follows a text whose length
        is a multiple of 50, since a full chunk carries no NUL terminator).
    """
    data = text.encode("ascii", errors="backslashreplace")
    n = STATUSTEXT_CHUNK_BYTES
    if len(data) <= n:
        return [TextChunk(data, 0, 0)]
    if not 1 <= text_id <= STATUSTEXT_ID_MAX:
        raise ValueError(f"STATUSTEXT id {text_id} outside 1..{STATUSTEXT_ID_MAX}")
    pieces = [data[i:i + n] for i in range(0, len(data), n)]
    if len(pieces[-1]) == n:
        pieces.append(b"")
    if len(pieces) > STATUSTEXT_MAX_CHUNKS:
        marker = b"..."
        pieces = pieces[:STATUSTEXT_MAX_CHUNKS]
        pieces[-1] = pieces[-1][: n - 1 - len(marker)] + marker
    return [TextChunk(p, text_id, k) for k, p in enumerate(pieces)]


# --- MAVLink FTP -------------------------------------------------------------------------

#: FILE_TRANSFER_PROTOCOL payload: seq (uint16), session, opcode, size, req_opcode,
#: burst_complete, padding (uint8 each), offset (uint32), then data
FTP_HEADER: Final = struct.Struct("<HBBBBBBI")
FTP_PAYLOAD_BYTES: Final = 251
FTP_DATA_BYTES: Final = FTP_PAYLOAD_BYTES - FTP_HEADER.size

# opcodes (MAVLink FTP)
FTP_TERMINATE_SESSION: Final = 1
FTP_RESET_SESSIONS: Final = 2
FTP_LIST_DIRECTORY: Final = 3
FTP_OPEN_FILE_RO: Final = 4
FTP_READ_FILE: Final = 5
FTP_CREATE_FILE: Final = 6
FTP_WRITE_FILE: Final = 7
FTP_REMOVE_FILE: Final = 8
FTP_CREATE_DIRECTORY: Final = 9
FTP_REMOVE_DIRECTORY: Final = 10
FTP_OPEN_FILE_WO: Final = 11
FTP_TRUNCATE_FILE: Final = 12
FTP_RENAME: Final = 13
FTP_CALC_FILE_CRC32: Final = 14
FTP_BURST_READ_FILE: Final = 15
FTP_ACK: Final = 128
FTP_NAK: Final = 129

# NAK error codes (first data byte)
FTP_ERR_INVALID_SESSION: Final = 4
FTP_ERR_UNKNOWN_COMMAND: Final = 7
FTP_ERR_FILE_PROTECTED: Final = 9
FTP_ERR_FILE_NOT_FOUND: Final = 10

#: the plant has no file system: what each request is answered with (None: ACK, else the NAK
#: error). Reads of a path find nothing (a GCS then falls back at once: MAVProxy to
#: PARAM_REQUEST_LIST), writes are refused, session operations name a session never opened.
FTP_ANSWERS: Final[Mapping[int, int | None]] = {
    FTP_TERMINATE_SESSION: None,
    FTP_RESET_SESSIONS: None,
    FTP_LIST_DIRECTORY: FTP_ERR_FILE_NOT_FOUND,
    FTP_OPEN_FILE_RO: FTP_ERR_FILE_NOT_FOUND,
    FTP_CALC_FILE_CRC32: FTP_ERR_FILE_NOT_FOUND,
    FTP_READ_FILE: FTP_ERR_INVALID_SESSION,
    FTP_BURST_READ_FILE: FTP_ERR_INVALID_SESSION,
    FTP_WRITE_FILE: FTP_ERR_INVALID_SESSION,
    FTP_CREATE_FILE: FTP_ERR_FILE_PROTECTED,
    FTP_OPEN_FILE_WO: FTP_ERR_FILE_PROTECTED,
    FTP_TRUNCATE_FILE: FTP_ERR_FILE_PROTECTED,
    FTP_REMOVE_FILE: FTP_ERR_FILE_PROTECTED,
    FTP_CREATE_DIRECTORY: FTP_ERR_FILE_PROTECTED,
    FTP_REMOVE_DIRECTORY: FTP_ERR_FILE_PROTECTED,
    FTP_RENAME: FTP_ERR_FILE_PROTECTED,
}


@dataclass(frozen=True)
class FtpReply:
    """The answer to one FTP request: the 251-byte payload, and what it says."""

    payload: list[int]
    acked: bool
    error: int | None


def ftp_reply(request_payload: bytes | list[int]) -> FtpReply | None:
    """The plant's answer to a FILE_TRANSFER_PROTOCOL request (None: not a request, e.g.
    an ACK/NAK of another server, or shorter than a header).

    Parameters
    ----------
    request_payload
        The request's payload (251 bytes: header, then data).

    Returns
    -------
    FtpReply | None
        ACK (size 0) or NAK (size 1, the error code) with ``seq`` one more than the request's,
        the request's session, and the request's opcode in ``req_opcode`` (the fields a client
        matches an answer with).
    """
    raw = bytes(request_payload)
    if len(raw) < FTP_HEADER.size:
        return None
    seq, session, opcode, _size, _req, _burst, _pad, _offset = FTP_HEADER.unpack_from(raw)
    if opcode in (FTP_ACK, FTP_NAK):
        return None
    error = FTP_ANSWERS.get(opcode, FTP_ERR_UNKNOWN_COMMAND)
    data = b"" if error is None else bytes([error])
    header = FTP_HEADER.pack((seq + 1) & 0xFFFF, session, FTP_ACK if error is None else FTP_NAK,
                             len(data), opcode, 0, 0, 0)
    payload = (header + data).ljust(FTP_PAYLOAD_BYTES, b"\x00")
    return FtpReply(list(payload), error is None, error)


# --- REQUEST_DATA_STREAM -----------------------------------------------------------------

#: MAV_DATA_STREAM groups (the deprecated REQUEST_DATA_STREAM) -> the plant's PX4 streams of
#: that kind; MAV_DATA_STREAM_ALL is their union. Groups the plant has nothing for (RC
#: channels, controller outputs, VFR_HUD) map to nothing.
DATA_STREAM_GROUPS: Final[Mapping[int, tuple[int, ...]]] = {
    M.MAV_DATA_STREAM_RAW_SENSORS: (M.MAVLINK_MSG_ID_HIGHRES_IMU,),
    M.MAV_DATA_STREAM_EXTENDED_STATUS: (M.MAVLINK_MSG_ID_SYS_STATUS,
                                        M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE),
    M.MAV_DATA_STREAM_POSITION: (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,),
    M.MAV_DATA_STREAM_EXTRA1: (M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION),
    M.MAV_DATA_STREAM_RC_CHANNELS: (),
    M.MAV_DATA_STREAM_RAW_CONTROLLER: (),
    M.MAV_DATA_STREAM_EXTRA2: (),
    M.MAV_DATA_STREAM_EXTRA3: (),
}


def data_stream_messages(stream_id: int) -> tuple[int, ...] | None:
    """Message ids of a MAV_DATA_STREAM group (None: not a group id).

    Parameters
    ----------
    stream_id : int
        A MAV_DATA_STREAM id of REQUEST_DATA_STREAM.

    Returns
    -------
    tuple of int or None
        The plant's message ids in that group (every group's for MAV_DATA_STREAM_ALL).
    """
    if stream_id == M.MAV_DATA_STREAM_ALL:
        return tuple(mid for group in DATA_STREAM_GROUPS.values() for mid in group)
    return DATA_STREAM_GROUPS.get(stream_id)


# --- SYS_STATUS --------------------------------------------------------------------------

#: every MAV_SYS_STATUS_SENSOR bit (less EXTENSION_USED, which flags the extended fields, not a
#: subsystem): the health field reports all of them healthy. A clear
#: health bit reads as a failure even for a subsystem that is not present (MAVProxy announces
#: "fence breach" for a clear MAV_SYS_STATUS_GEOFENCE health bit, and its warning module flags
#: clear MAG/AHRS/TERRAIN/LOGGING bits); the plant has nothing that fails.
SENSOR_HEALTH_ALL: Final = sum(
    bit for bit, entry in M.enums["MAV_SYS_STATUS_SENSOR"].items()
    if not entry.name.endswith("ENUM_END") and bit != M.MAV_SYS_STATUS_EXTENSION_USED)
