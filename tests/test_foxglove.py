"""Foxglove: the flight log's 3D channels decode against the protobuf schemas stored in the file,
the live server speaks the Foxglove WebSocket protocol to a real client (``websockets``), and
every channel is stamped on the vehicle clock."""

from __future__ import annotations

import asyncio
import dataclasses
import importlib.util
import json
import math
import subprocess
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.foxglove_client import FoxgloveClient, protobuf_class
from tpf_offboard.telemetry import foxglove as fx
from tpf_offboard.telemetry import keys, synthetic
from tpf_offboard.telemetry.flightlog import CLOCK_TOPIC, FlightLogWriter, iter_raw, read_log
from tpf_offboard.telemetry.schemas import SetpointMsg, TelemetryMsg, TransverseMsg

ROOT = Path(__file__).resolve().parent.parent
RATE_HZ = 100.0
DURATION_S = 4.0


def _flight() -> list[tuple[str, TelemetryMsg]]:
    out: list[tuple[str, TelemetryMsg]] = [(keys.MISSION, synthetic.mission())]
    for k in range(int(DURATION_S * RATE_HZ)):
        out.extend(synthetic.sample(10.0 + k / RATE_HZ).items())  # vehicle clock from 10 s
    return out


def _decoded(path: Path) -> dict[str, list[tuple[int, Any]]]:
    """{topic: [(log_time_ns, decoded protobuf message), ...]} of the log's protobuf channels,
    each decoded with a class built from the schema stored in the file."""
    classes: dict[str, Any] = {}
    out: dict[str, list[tuple[int, Any]]] = defaultdict(list)
    for r in iter_raw(path):
        if r.message_encoding != "protobuf":
            continue
        assert r.schema_encoding == "protobuf"
        cls = classes.get(r.schema_name)
        if cls is None:
            cls = classes[r.schema_name] = protobuf_class(r.schema_name, r.schema_data)
        out[r.topic].append((r.log_time_ns, cls.FromString(r.data)))
    return out


def _ns(t_s: float) -> int:
    return round(t_s * 1e9)


def _stamp_ns(ts: Any) -> int:
    return int(ts.seconds) * 1_000_000_000 + int(ts.nanos)


@pytest.mark.unit
def test_log_3d_channels_decode_against_their_schemas(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    written = _flight()
    with FlightLogWriter(path, vehicle="v1") as log:
        for topic, msg in written:
            log.write(topic, msg)
    got = _decoded(path)
    assert set(got) == set(fx.TOPICS)
    raw = {r.topic: r.schema_name for r in iter_raw(path) if r.message_encoding == "protobuf"}
    assert raw == fx.TOPICS  # foxglove.SceneUpdate, foxglove.FrameTransforms, foxglove.PoseInFrame

    states = [m for t, m in written if t == keys.STATE]
    truths = [m for t, m in written if t == keys.TRUTH]
    mission = synthetic.mission()
    # 50 Hz of vehicle time from 100 Hz telemetry: every other sample
    n = int(DURATION_S * fx.SCENE_RATE_HZ)
    for topic in (fx.ESTIMATE_STYLE.scene_topic, fx.TRUTH_STYLE.scene_topic, "3d/tf",
                  "3d/vehicle_pose", "3d/payload_pose", "3d/truth/payload_pose"):
        assert len(got[topic]) == n, topic

    # the path: a line strip through the mission's samples, every PATH_REPEAT_S
    paths = got[fx.PATH_TOPIC]
    assert len(paths) == math.ceil(DURATION_S / fx.PATH_REPEAT_S)
    (entity,) = paths[0][1].entities
    assert entity.id == "path" and entity.frame_id == fx.WORLD_FRAME
    (line,) = entity.lines
    assert line.type == 0  # LINE_STRIP
    pts = np.array([[p.x, p.y, p.z] for p in line.points])
    np.testing.assert_array_equal(pts, np.array(mission.path_points_m))

    # the scene at one instant: payload sphere, vehicle, cable from the vehicle to the payload
    k = 10  # the 11th 3D message: state sample 20
    log_ns, scene = got[fx.ESTIMATE_STYLE.scene_topic][k]
    st = states[2 * k]
    assert log_ns == _ns(st.t_s)
    ents = {e.id: e for e in scene.entities}
    assert set(ents) == {"payload/estimate", "vehicle/estimate", "cable/estimate"}
    for e in ents.values():
        assert e.frame_id == fx.WORLD_FRAME and _stamp_ns(e.timestamp) == _ns(st.t_s)
    (sphere,) = ents["payload/estimate"].spheres
    pos = sphere.pose.position
    np.testing.assert_allclose([pos.x, pos.y, pos.z], st.load_pos_m, rtol=0, atol=1e-12)
    body = ents["vehicle/estimate"].cubes[0].pose
    np.testing.assert_allclose([body.position.x, body.position.y, body.position.z],
                               st.quad_pos_m, rtol=0, atol=1e-12)
    q = body.orientation
    np.testing.assert_allclose([q.x, q.y, q.z, q.w], fx.quat_xyzw_of_euler(st.euler_rad),
                               rtol=0, atol=1e-12)
    (cable,) = ents["cable/estimate"].lines
    ends = np.array([[p.x, p.y, p.z] for p in cable.points])
    np.testing.assert_allclose(ends, [st.quad_pos_m, st.load_pos_m], rtol=0, atol=1e-12)

    # the vehicle's frame and the poses
    (tf,) = got["3d/tf"][k][1].transforms
    assert (tf.parent_frame_id, tf.child_frame_id) == (fx.WORLD_FRAME, "vehicle")
    np.testing.assert_allclose([tf.translation.x, tf.translation.y, tf.translation.z],
                               st.quad_pos_m, rtol=0, atol=1e-12)
    pp = got["3d/payload_pose"][k][1]
    assert pp.frame_id == fx.WORLD_FRAME and _stamp_ns(pp.timestamp) == _ns(st.t_s)
    tp = got["3d/truth/payload_pose"][k][1]
    np.testing.assert_allclose([tp.pose.position.x, tp.pose.position.y, tp.pose.position.z],
                               truths[2 * k].load_pos_m, rtol=0, atol=1e-12)


@pytest.mark.unit
def test_every_channel_on_the_vehicle_clock(tmp_path: Path) -> None:
    """log_time is the vehicle time everywhere, also on the mission (which has no t_s) and
    on the 3D channels; the wall clock is only in log/clock."""
    path = tmp_path / "flight.mcap"
    written = _flight()
    with FlightLogWriter(path, vehicle="v1") as log:
        for topic, msg in written[:50]:
            log.write(topic, msg)
        log.flush()
        log.write(keys.MISSION, synthetic.mission())  # a mission mid-flight
        for topic, msg in written[50:]:
            log.write(topic, msg)
    recs = list(iter_raw(path))
    t_first, t_last = _ns(10.0), _ns(10.0 + DURATION_S)
    by_topic: dict[str, list[int]] = defaultdict(list)
    for r in recs:
        by_topic[r.topic].append(r.log_time_ns)
    assert by_topic[keys.MISSION][0] == 0  # before any vehicle time
    # the second one is stamped with the newest vehicle time before it
    state_before = [m.t_s for t, m in written[:50] if t == keys.STATE][-1]
    assert by_topic[keys.MISSION][1] == _ns(state_before)
    for topic, times in by_topic.items():
        if topic in (keys.MISSION, CLOCK_TOPIC):
            continue
        assert all(t_first <= t <= t_last for t in times), topic
    wall = read_log(path)[CLOCK_TOPIC]
    assert len(wall) == 2 and all(w["wall_unix_ns"] > 1.7e18 for w in wall)


@pytest.mark.unit
@pytest.mark.parametrize(("text", "want"), [
    ("8765", ("127.0.0.1", 8765)), ("127.0.0.1:0", ("127.0.0.1", 0)),
    ("localhost:9000", ("localhost", 9000)), ("[::1]:8765", ("::1", 8765)),
])
def test_parse_address(text: str, want: tuple[str, int]) -> None:
    assert fx.parse_address(text) == want


@pytest.mark.unit
@pytest.mark.parametrize("text", ["", "abc", "127.0.0.1:x", "70000", "127.0.0.1:-1"])
def test_parse_address_refuses(text: str) -> None:
    with pytest.raises(ValueError, match=r"PORT|port"):
        fx.parse_address(text)


@pytest.mark.sitl  # runs the companion's command
def test_companion_refuses_a_bad_foxglove_address(tmp_path: Path) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "tpf_offboard.cli", "--connect", "udpin:127.0.0.1:0",
         "--mission", "missions/circle.yaml", "--no-log", "--no-zenoh", "--foxglove", "x:y"],
        capture_output=True, text=True, timeout=120, cwd=Path(__file__).resolve().parent.parent)
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().splitlines() == [
        "tpf-offboard: error: --foxglove: 'x:y': expected [HOST:]PORT, e.g. 8765 or "
        "127.0.0.1:8765"]


@pytest.mark.unit
def test_live_server_serves_the_scene_to_a_websocket_client() -> None:
    """In-process: the server on a free port, synthetic telemetry published while a real
    Foxglove WebSocket client subscribes to the 3D scene and a JSON channel."""

    async def run() -> tuple[list[Any], list[Any], FoxgloveClient, fx.FoxgloveServer]:
        async with fx.FoxgloveServer("127.0.0.1", 0, name="test") as srv:
            stop = asyncio.Event()

            async def feed() -> None:
                srv.publish(keys.MISSION, synthetic.mission())
                k = 0
                while not stop.is_set():
                    for topic, msg in synthetic.sample(10.0 + k / RATE_HZ).items():
                        srv.publish(topic, msg)
                    k += 1
                    await asyncio.sleep(1.0 / RATE_HZ)

            task = asyncio.create_task(feed())
            try:
                async with FoxgloveClient(srv.url) as c:
                    await c.wait_for_channels([fx.PATH_TOPIC, "3d/scene", keys.STATE], 60)
                    await c.subscribe([fx.PATH_TOPIC, "3d/scene", keys.STATE])
                    scenes: list[Any] = []
                    states: list[Any] = []
                    paths: list[Any] = []
                    while len(scenes) < 5 or len(states) < 5 or not paths:
                        r = await c.next_message(60)
                        {"3d/scene": scenes, keys.STATE: states,
                         fx.PATH_TOPIC: paths}[r.topic].append(r)
            finally:
                stop.set()
                await task
        return scenes, states + paths, c, srv

    scenes, others, client, srv = asyncio.run(run())
    assert client.server_info["name"] == "test"
    assert client.channels["3d/scene"]["schemaName"] == "foxglove.SceneUpdate"
    assert client.channels[keys.STATE]["schemaName"] == "tpf.State"
    assert client.channels[keys.STATE]["schemaEncoding"] == "jsonschema"
    ids = {e.id for e in scenes[-1].message.entities}
    assert ids == {"payload/estimate", "vehicle/estimate", "cable/estimate"}
    # vehicle clock: 10 s + a few seconds, not the wall clock
    for r in scenes + others:
        assert _ns(10.0) <= r.log_time_ns < _ns(100.0), r
    state = next(r for r in others if r.topic == keys.STATE)
    assert state.log_time_ns == _ns(state.message["t_s"])
    path = next(r for r in others if r.topic == fx.PATH_TOPIC)
    assert len(path.message.entities[0].lines[0].points) == len(
        synthetic.mission().path_points_m)
    assert client.times_ns and all(_ns(10.0) <= t < _ns(100.0) for t in client.times_ns)
    assert srv.drops == 0


def _layout_module() -> Any:
    spec = importlib.util.spec_from_file_location("foxglove_layout", ROOT / "scripts" /
                                                  "foxglove_layout.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.unit
def test_layout_file_is_current_and_names_real_topics() -> None:
    """docs/foxglove-layout.json is scripts/foxglove_layout.py's output; its 3D panel shows the
    3D topics and its plots read fields that the telemetry schemas have."""
    text = (ROOT / "docs" / "foxglove-layout.json").read_text(encoding="utf-8")
    assert text == _layout_module().layout_json(), "run scripts/foxglove_layout.py"
    layout = json.loads(text)
    panels: list[dict[str, Any]] = []

    def walk(node: dict[str, Any]) -> None:
        if node.get("type") == "panel":
            panels.append(node)
        for item in node.get("items", []):
            walk(item["content"])

    walk(layout["content"])
    kinds = [p["panelType"] for p in panels]
    assert kinds.count("ThreeDee") == 1 and kinds.count("Plot") >= 4
    three_d = next(p for p in panels if p["panelType"] == "ThreeDee")["config"]
    assert set(three_d["topics"]) <= set(fx.TOPICS)
    assert {fx.PATH_TOPIC, "3d/scene"} <= set(three_d["topics"])
    assert three_d["fixedFrame"] == fx.WORLD_FRAME
    fields = {keys.TRANSVERSE: TransverseMsg, keys.SETPOINT: SetpointMsg}
    for p in panels:
        for series in p["config"].get("paths", []):
            topic, _, field = series["value"].partition(".")
            names = {f.name for f in dataclasses.fields(fields[topic])}
            assert field.split("[")[0] in names, series
