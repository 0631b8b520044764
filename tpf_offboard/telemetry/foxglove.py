"""Foxglove: the flight in Foxglove's well-known 3D schemas, live and in the flight logs.

:class:`SceneBuilder` (pure, no I/O) turns the telemetry messages into Foxglove messages:

* ``3d/path`` (``foxglove.SceneUpdate``): the mission's path as a line strip, sent with the first
  pose and again every ``path_repeat_s`` (a late joiner, or a seek in a log, finds it);
* ``3d/scene`` (``foxglove.SceneUpdate``): the payload (a sphere), the vehicle (its body and
  two arms, oriented) and the cable (a line from the vehicle to the payload, coloured when
  slack);
* ``3d/tf`` (``foxglove.FrameTransforms``): world -> ``vehicle`` (body FLU);
* ``3d/vehicle_pose``, ``3d/payload_pose`` (``foxglove.PoseInFrame`` in ``world``).

The companion's estimate (``telemetry/state``) feeds these topics; the plant's truth
(``truth/state``) feeds the same names under ``3d/truth/`` (frame ``vehicle_truth``). The frame
``world`` is this project's world frame (ENU, z up), so Foxglove's 3D view shows it the right
way up. Every message is stamped on the vehicle clock: the ``t_s`` of the telemetry message it
comes from.

:class:`FoxgloveServer` serves the telemetry live over the Foxglove WebSocket protocol
(``foxglove-sdk``): the JSON channels as they are on Zenoh (schema encoding ``jsonschema``) and
the 3D topics above (protobuf, as the SDK encodes them), plus the vehicle clock as the server
time. Its :meth:`~FoxgloveServer.publish` only appends to a bounded queue (the oldest sample is
dropped when full, and counted): a worker thread converts and sends, so the control loop never
waits for it.
"""

from __future__ import annotations

import asyncio
import collections
import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Final

import foxglove
import numpy as np
from foxglove import channels
from foxglove.messages import (
    Color,
    CubePrimitive,
    FrameTransform,
    FrameTransforms,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    PoseInFrame,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    Timestamp,
    Vector3,
)
from foxglove.websocket import Capability

from tpf_offboard.core.rotations import euler_zyx_to_rotation, rotation_to_quat
from tpf_offboard.telemetry import keys
from tpf_offboard.telemetry.schemas import (
    MissionMsg,
    StateMsg,
    TelemetryMsg,
    TruthMsg,
    json_schema_text,
)

#: world frame of every 3D topic (this project's ENU, z up)
WORLD_FRAME: Final = "world"
#: 3D messages per second and source (the telemetry comes at the control rate, 200 Hz)
SCENE_RATE_HZ: Final = 50.0
#: the path is sent again after this much vehicle time [s]
PATH_REPEAT_S: Final = 2.0
#: below this tension [N] the cable is drawn as slack
SLACK_TENSION_N: Final = 0.05
#: default Foxglove WebSocket port (the Foxglove app's default connection string)
DEFAULT_PORT: Final = 8765
DEFAULT_HOST: Final = "127.0.0.1"

# vehicle drawing [m]: a flat body and two arms across it (an X quadrotor)
_BODY_SIZE_M: Final = (0.14, 0.14, 0.05)
_ARM_SIZE_M: Final = (0.45, 0.025, 0.015)
_ARM_YAWS_RAD: Final = (math.pi / 4, -math.pi / 4)
_PAYLOAD_DIAMETER_M: Final = 0.08
_CABLE_WIDTH_M: Final = 0.012
_PATH_WIDTH_PX: Final = 2.5

Rgba = tuple[float, float, float, float]


@dataclass(frozen=True)
class SceneStyle:
    """Topics, frame and colours of one source (the estimate or the truth)."""

    prefix: str
    vehicle_frame: str
    payload_rgba: Rgba
    vehicle_rgba: Rgba
    cable_rgba: Rgba
    slack_rgba: Rgba

    @property
    def scene_topic(self) -> str:
        """The Foxglove topic of this source's SceneUpdate (payload, vehicle, cable)."""
        return self.prefix + "scene"

    @property
    def tf_topic(self) -> str:
        """The Foxglove topic of this source's frame transform (world -> vehicle)."""
        return self.prefix + "tf"

    @property
    def vehicle_pose_topic(self) -> str:
        """The Foxglove topic of this source's vehicle PoseInFrame."""
        return self.prefix + "vehicle_pose"

    @property
    def payload_pose_topic(self) -> str:
        """The Foxglove topic of this source's payload PoseInFrame."""
        return self.prefix + "payload_pose"


ESTIMATE_STYLE: Final = SceneStyle("3d/", "vehicle", (0.12, 0.47, 0.71, 1.0),
                                   (0.84, 0.15, 0.16, 1.0), (0.35, 0.35, 0.35, 1.0),
                                   (1.0, 0.5, 0.05, 1.0))
TRUTH_STYLE: Final = SceneStyle("3d/truth/", "vehicle_truth", (0.17, 0.63, 0.17, 0.6),
                                (0.17, 0.63, 0.17, 0.4), (0.17, 0.63, 0.17, 0.5),
                                (1.0, 0.5, 0.05, 0.5))
PATH_TOPIC: Final = "3d/path"
_PATH_RGBA: Final = (0.1, 0.1, 0.1, 1.0)

#: the 3D topics and their Foxglove schema names
TOPICS: Final[dict[str, str]] = {
    PATH_TOPIC: "foxglove.SceneUpdate",
    **{s.scene_topic: "foxglove.SceneUpdate" for s in (ESTIMATE_STYLE, TRUTH_STYLE)},
    **{s.tf_topic: "foxglove.FrameTransforms" for s in (ESTIMATE_STYLE, TRUTH_STYLE)},
    **{s.vehicle_pose_topic: "foxglove.PoseInFrame" for s in (ESTIMATE_STYLE, TRUTH_STYLE)},
    **{s.payload_pose_topic: "foxglove.PoseInFrame" for s in (ESTIMATE_STYLE, TRUTH_STYLE)},
}
_STYLE_OF: Final = {keys.STATE: ESTIMATE_STYLE, keys.TRUTH: TRUTH_STYLE}


@dataclass(frozen=True)
class FoxgloveMessage:
    """One Foxglove message: its topic, vehicle-clock time [ns] and the ``foxglove.messages``
    object (``message.encode()`` is its protobuf encoding, ``type(message).get_schema()`` the
    schema)."""

    topic: str
    t_ns: int
    message: Any


def time_ns(t_s: float) -> int:
    """Vehicle time [s] as MCAP / Foxglove nanoseconds (negative or non-finite -> 0).

    Parameters
    ----------
    t_s : float
        Vehicle time [s].

    Returns
    -------
    int
        Nanoseconds, >= 0.
    """
    return round(t_s * 1e9) if math.isfinite(t_s) and t_s > 0 else 0


def quat_xyzw_of_euler(euler_rad: Sequence[float], yaw_offset_rad: float = 0.0,
                       ) -> tuple[float, float, float, float]:
    """Body FLU -> world ENU rotation of ZYX ``euler_rad`` (roll, pitch, yaw [rad]), turned by
    ``yaw_offset_rad`` about the body z axis first, as Foxglove's (x, y, z, w) quaternion.

    Parameters
    ----------
    euler_rad : sequence of float, length 3
        Roll, pitch, yaw [rad], ZYX, body FLU w.r.t. world ENU.
    yaw_offset_rad : float
        A turn about the body z axis [rad] applied first (a model's own heading).

    Returns
    -------
    tuple of 4 float
        The quaternion (x, y, z, w), body -> world.
    """
    r = euler_zyx_to_rotation(float(euler_rad[0]), float(euler_rad[1]), float(euler_rad[2]))
    if yaw_offset_rad:
        r = r @ euler_zyx_to_rotation(0.0, 0.0, yaw_offset_rad)
    w, x, y, z = (float(v) for v in rotation_to_quat(r))
    return (x, y, z, w)


class SceneBuilder:
    """Telemetry messages in, Foxglove 3D messages out (see the module docstring).

    ``feed(suffix, msg)`` takes every message (the key suffix as on Zenoh and in the log) and
    returns the Foxglove messages it makes, possibly none: poses are decimated to ``rate_hz``
    per source on the vehicle clock; the path needs the mission first.

    Parameters
    ----------
    rate_hz : float
        The poses' rate per source [Hz, vehicle clock].
    path_repeat_s : float
        The path is sent again after this much vehicle time [s] (late joiners, seeks).
    """

    def __init__(self, rate_hz: float = SCENE_RATE_HZ,
                 path_repeat_s: float = PATH_REPEAT_S) -> None:
        self.period_s = 1.0 / rate_hz
        self.path_repeat_s = path_repeat_s
        self._path_m: np.ndarray | None = None
        self._next_s: dict[str, float] = {}
        self._path_next_s = -math.inf

    def feed(self, suffix: str, msg: TelemetryMsg) -> list[FoxgloveMessage]:
        """Take one telemetry message; return the Foxglove messages it makes.

        Parameters
        ----------
        suffix : str
            The message's key suffix (:mod:`tpf_offboard.telemetry.keys`).
        msg : TelemetryMsg
            The message: a mission (keeps its path), a state or a truth (poses); others are ignored.

        Returns
        -------
        list of FoxgloveMessage
            Topic, vehicle time [ns] and message of each; empty when nothing is due.
        """
        if isinstance(msg, MissionMsg):
            self._path_m = np.asarray(msg.path_points_m, dtype=float).reshape(-1, 3)
            self._path_next_s = -math.inf  # a new path goes out with the next pose
            return []
        style = _STYLE_OF.get(suffix)
        if style is None or not isinstance(msg, StateMsg | TruthMsg):
            return []
        t_s = float(msg.t_s)
        if not math.isfinite(t_s) or t_s + 1e-9 < self._next_s.get(suffix, -math.inf):
            return []
        self._next_s[suffix] = t_s + self.period_s
        out: list[FoxgloveMessage] = []
        if self._path_m is not None and t_s >= self._path_next_s:
            self._path_next_s = t_s + self.path_repeat_s
            out.append(FoxgloveMessage(PATH_TOPIC, time_ns(t_s), path_scene(self._path_m, t_s)))
        if not (_finite(msg.load_pos_m) and _finite(msg.quad_pos_m) and _finite(msg.euler_rad)):
            return out  # nothing to draw (an estimate not yet converged); the path still goes
        taut = msg.taut if isinstance(msg, TruthMsg) else msg.tension_n > SLACK_TENSION_N
        out += pose_messages(style, t_s, msg.load_pos_m, msg.quad_pos_m, msg.euler_rad, taut)
        return out


def _finite(v: Sequence[float]) -> bool:
    return all(math.isfinite(x) for x in v)


def _ts(t_s: float) -> Any:

    ns = time_ns(t_s)
    return Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def _vec(v: Sequence[float]) -> Any:

    return Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _color(c: Rgba) -> Any:

    return Color(r=c[0], g=c[1], b=c[2], a=c[3])


def _quat(q: tuple[float, float, float, float]) -> Any:

    return Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])


def path_scene(path_m: np.ndarray, t_s: float) -> Any:
    """``foxglove.SceneUpdate`` with entity ``path``: the path's samples ``path_m`` (N, 3) [m,
    world ENU] as a line strip.

    Parameters
    ----------
    path_m : numpy.ndarray, shape (N, 3)
        The path's points [m], world ENU.
    t_s : float
        Vehicle time [s] of the update.

    Returns
    -------
    foxglove.SceneUpdate
        The update with the one entity ``path``.
    """
    pts = [Point3(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in path_m]
    line = LinePrimitive(type=LinePrimitiveLineType.LineStrip, thickness=_PATH_WIDTH_PX,
                         scale_invariant=True, points=pts, color=_color(_PATH_RGBA))
    entity = SceneEntity(timestamp=_ts(t_s), frame_id=WORLD_FRAME, id="path", lines=[line])
    return SceneUpdate(entities=[entity])


def pose_messages(style: SceneStyle, t_s: float, load_pos_m: Sequence[float],
                  quad_pos_m: Sequence[float], euler_rad: Sequence[float],
                  taut: bool) -> list[FoxgloveMessage]:
    """The scene, the vehicle's frame transform and the two poses at one instant.

    Parameters
    ----------
    style : SceneStyle
        Which source (topics, frame, colours): estimate or truth.
    t_s : float
        Vehicle time [s].
    load_pos_m, quad_pos_m : sequence of float, shape (3,)
        Payload and vehicle positions [m], world ENU.
    euler_rad : sequence of float, shape (3,)
        Vehicle roll, pitch, yaw [rad], ZYX, body FLU w.r.t. world ENU.
    taut : bool
        Whether the cable is taut (slack is drawn in another colour).

    Returns
    -------
    list of FoxgloveMessage
        ``(topic, message, log_time_ns)``: the SceneUpdate, the FrameTransform and the vehicle's
        and payload's PoseInFrame.
    """
    ts, ns = _ts(t_s), time_ns(t_s)
    q_body = quat_xyzw_of_euler(euler_rad)
    vehicle_pose = Pose(position=_vec(quad_pos_m), orientation=_quat(q_body))
    payload_pose = Pose(position=_vec(load_pos_m), orientation=_quat((0.0, 0.0, 0.0, 1.0)))
    src = "truth" if style is TRUTH_STYLE else "estimate"
    cubes = [CubePrimitive(pose=vehicle_pose, size=_vec(_BODY_SIZE_M),
                           color=_color(style.vehicle_rgba))]
    for yaw in _ARM_YAWS_RAD:
        arm = Pose(position=_vec(quad_pos_m), orientation=_quat(quat_xyzw_of_euler(euler_rad, yaw)))
        cubes.append(CubePrimitive(pose=arm, size=_vec(_ARM_SIZE_M),
                                   color=_color(style.vehicle_rgba)))
    d = _PAYLOAD_DIAMETER_M
    entities = [
        SceneEntity(timestamp=ts, frame_id=WORLD_FRAME, id=f"payload/{src}",
                    spheres=[SpherePrimitive(pose=payload_pose, size=_vec((d, d, d)),
                                             color=_color(style.payload_rgba))]),
        SceneEntity(timestamp=ts, frame_id=WORLD_FRAME, id=f"vehicle/{src}", cubes=cubes),
        SceneEntity(timestamp=ts, frame_id=WORLD_FRAME, id=f"cable/{src}", lines=[LinePrimitive(
            type=LinePrimitiveLineType.LineStrip, thickness=_CABLE_WIDTH_M, scale_invariant=False,
            points=[Point3(x=float(p[0]), y=float(p[1]), z=float(p[2]))
                    for p in (quad_pos_m, load_pos_m)],
            color=_color(style.cable_rgba if taut else style.slack_rgba))]),
    ]
    tf = FrameTransform(timestamp=ts, parent_frame_id=WORLD_FRAME,
                        child_frame_id=style.vehicle_frame, translation=_vec(quad_pos_m),
                        rotation=_quat(q_body))
    return [
        FoxgloveMessage(style.scene_topic, ns, SceneUpdate(entities=entities)),
        FoxgloveMessage(style.tf_topic, ns, FrameTransforms(transforms=[tf])),
        FoxgloveMessage(style.vehicle_pose_topic, ns,
                        PoseInFrame(timestamp=ts, frame_id=WORLD_FRAME, pose=vehicle_pose)),
        FoxgloveMessage(style.payload_pose_topic, ns,
                        PoseInFrame(timestamp=ts, frame_id=WORLD_FRAME, pose=payload_pose)),
    ]


# ---------------------------------------------------------------------------------------------
# live: the Foxglove WebSocket server


def parse_address(text: str) -> tuple[str, int]:
    """``"[HOST:]PORT"`` -> ``(host, port)``; the host defaults to 127.0.0.1, port 0 picks a
    free one. Raises ``ValueError`` with a one-line reason.

    Parameters
    ----------
    text : str
        ``PORT``, ``HOST:PORT`` or ``[IPV6]:PORT``.

    Returns
    -------
    tuple of (str, int)
        Host and port.
    """
    host, sep, port_text = text.rpartition(":")
    if not sep:
        host = DEFAULT_HOST
    host = host.strip("[]") or DEFAULT_HOST
    try:
        port = int(port_text)
    except ValueError:
        raise ValueError(f"{text!r}: expected [HOST:]PORT, e.g. 8765 or 127.0.0.1:8765") from None
    if not 0 <= port <= 65535:
        raise ValueError(f"{text!r}: port {port} is not in 0..65535")
    return host, port


class FoxgloveStartError(Exception):
    """The server could not start (address in use, unknown host): one line saying why."""


class FoxgloveServer:
    """A Foxglove WebSocket server for one program's telemetry.

    ``async with FoxgloveServer("127.0.0.1", 8765, name="tpf-offboard") as fx: fx.publish(
    keys.STATE, msg)``; ``port=0`` picks a free port (``fx.port`` tells which). ``publish`` has
    the signature of every telemetry sink and never blocks (see the module docstring); ``drops``
    counts the samples dropped because the queue was full.

    Parameters
    ----------
    host : str
        The address to listen on (loopback by default).
    port : int
        The TCP port; 0 picks a free one.
    name : str
        The server name shown in Foxglove.
    queue_size : int
        Messages held for the worker thread; the oldest is dropped beyond it.
    builder : SceneBuilder, optional
        The telemetry -> Foxglove conversion (default: a new :class:`SceneBuilder`).
    """

    def __init__(self, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, *,
                 name: str = "tpf-offboard", queue_size: int = 1024,
                 builder: SceneBuilder | None = None) -> None:
        self.host = host
        self.port = port
        self.name = name
        self.queue_size = queue_size
        self.builder = builder if builder is not None else SceneBuilder()
        self.drops = 0
        self.sent = 0
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._queue: collections.deque[tuple[str, TelemetryMsg]] = collections.deque()
        self._thread: threading.Thread | None = None
        self._server: Any = None
        self._context: Any = None
        self._channels: dict[str, Any] = {}
        self._last_time_ns = -1

    @property
    def url(self) -> str:
        """The WebSocket URL clients connect to (``ws://host:port``)."""
        return f"ws://{self.host}:{self.port}"

    async def __aenter__(self) -> FoxgloveServer:
        await asyncio.to_thread(self._start)
        self._thread = threading.Thread(target=self._worker, name="tpf-foxglove", daemon=True)
        self._thread.start()
        return self

    async def __aexit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                        tb: TracebackType | None) -> None:
        await asyncio.to_thread(self._close)

    def _start(self) -> None:
        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(name=self.name, host=self.host, port=self.port,
                                                 capabilities=[Capability.Time],
                                                 context=self._context)
        except RuntimeError as exc:  # the SDK's FoxgloveError
            reason = str(exc).removeprefix("FoxgloveError: ")
            raise FoxgloveStartError(f"cannot serve on {self.host}:{self.port}: {reason}") from None
        self.port = int(self._server.port)

    def _close(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        if self._server is not None:
            self._server.stop()
            self._server = None

    def publish(self, suffix: str, msg: TelemetryMsg) -> None:
        """Queues ``msg`` (key suffix ``suffix``) for the clients; drops the oldest if full.

        Parameters
        ----------
        suffix : str
            The key suffix (:mod:`tpf_offboard.telemetry.keys`).
        msg : TelemetryMsg
            The message.
        """
        with self._lock:
            if len(self._queue) >= self.queue_size:
                self._queue.popleft()
                self.drops += 1
            self._queue.append((suffix, msg))
        self._wake.set()

    def _worker(self) -> None:
        while not self._stop.is_set():
            self._wake.wait()
            self._wake.clear()
            while True:
                with self._lock:
                    if not self._queue:
                        break
                    batch = list(self._queue)
                    self._queue.clear()
                for suffix, msg in batch:
                    self._send(suffix, msg)

    def _send(self, suffix: str, msg: TelemetryMsg) -> None:
        t_s = getattr(msg, "t_s", None)
        ns = time_ns(t_s) if isinstance(t_s, int | float) else max(self._last_time_ns, 0)
        self._json_channel(suffix, msg).log(msg.to_json(), log_time=ns)
        for fm in self.builder.feed(suffix, msg):
            self._typed_channel(fm).log(fm.message, log_time=fm.t_ns)
            if fm.t_ns > self._last_time_ns:
                self._last_time_ns = fm.t_ns
                self._server.broadcast_time(fm.t_ns)
        self.sent += 1

    def _json_channel(self, suffix: str, msg: TelemetryMsg) -> Any:
        ch = self._channels.get(suffix)
        if ch is None:
            schema = foxglove.Schema(name=msg.SCHEMA, encoding="jsonschema",
                                     data=json_schema_text(type(msg)))
            ch = self._channels[suffix] = foxglove.Channel(
                suffix, schema=schema, message_encoding="json", context=self._context)
        return ch

    def _typed_channel(self, fm: FoxgloveMessage) -> Any:
        ch = self._channels.get(fm.topic)
        if ch is None:
            cls = getattr(channels, type(fm.message).__name__ + "Channel")
            ch = self._channels[fm.topic] = cls(fm.topic, context=self._context)
        return ch
