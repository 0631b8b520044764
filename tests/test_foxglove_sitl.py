"""Foxglove live during a real SITL flight: ``tpf-offboard --foxglove`` and ``tpf-sim
--foxglove`` (lockstep, short circle) each serve a Foxglove WebSocket; a real client
(``websockets``, protocol foxglove.websocket.v1 / foxglove.sdk.v1) subscribes while the vehicle
flies and decodes the 3D scene against the schemas the server advertises."""

from __future__ import annotations

import asyncio
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.foxglove_client import FoxgloveClient, Received
from tests.sitl_helpers import Flight
from tests.test_foxglove import _decoded
from tpf_offboard.mission.schema import load_mission
from tpf_offboard.telemetry import foxglove as fx
from tpf_offboard.telemetry import keys

pytestmark = pytest.mark.sitl

CABLE_M = 0.4  # tests/data/short_circle.yaml
# generous: a loaded 2-core machine slows the lockstep flight, never its outcome
WAIT_S = 180.0
_URL = r"Foxglove WebSocket on (ws://127\.0\.0\.1:\d+)"


async def _collect(url: str, topics: list[str], want: dict[str, int]) -> tuple[
        FoxgloveClient, dict[str, list[Received]]]:
    got: dict[str, list[Received]] = {t: [] for t in topics}
    async with FoxgloveClient(url) as c:
        await c.wait_for_channels(topics, WAIT_S)
        await c.subscribe(topics)
        while any(len(got[t]) < n for t, n in want.items()):
            r = await c.next_message(WAIT_S)
            got[r.topic].append(r)
    return c, got


def _entities(scene: Any) -> dict[str, Any]:
    return {e.id: e for e in scene.entities}


def _p(v: Any) -> np.ndarray:
    return np.array([v.x, v.y, v.z])


def test_foxglove_live_during_a_sitl_flight(tmp_path: Path) -> None:
    with Flight(tmp_path, "short_circle", mission_overrides={"duration_s": 6},
                companion_args=["--foxglove", "127.0.0.1:0"],
                sim_args=["--foxglove", "127.0.0.1:0"]) as f:
        f.start()
        assert f.companion is not None and f.sim is not None
        comp_url = f.companion.wait_for(_URL, timeout=WAIT_S).group(1)
        sim_url = f.sim.wait_for(_URL, timeout=WAIT_S).group(1)
        f.companion.wait_for(r"phase: \w+ -> takeoff", timeout=WAIT_S)
        # the companion's feed while it flies (scene, path, poses and the JSON state) and the
        # plant's, both at once: one after the other, the second could find the flight over
        async def both() -> tuple[tuple[FoxgloveClient, dict[str, list[Received]]],
                                  tuple[FoxgloveClient, dict[str, list[Received]]]]:
            return await asyncio.gather(
                _collect(comp_url,
                         [fx.PATH_TOPIC, "3d/scene", "3d/tf", "3d/vehicle_pose", keys.STATE],
                         {"3d/scene": 100, fx.PATH_TOPIC: 1, "3d/tf": 20, keys.STATE: 100}),
                _collect(sim_url, [fx.PATH_TOPIC, "3d/truth/scene", keys.TRUTH],
                         {"3d/truth/scene": 50, fx.PATH_TOPIC: 1, keys.TRUTH: 50}))

        (client, got), (truth_client, truth) = asyncio.run(both())
        r = f.finish(timeout=WAIT_S * 2)
    assert r.companion_rc == 0, r.companion_log[-3000:]
    assert client.channels["3d/scene"]["schemaName"] == "foxglove.SceneUpdate"
    assert client.channels["3d/scene"]["encoding"] == "protobuf"
    assert client.server_info["name"] == "tpf-offboard"
    assert truth_client.server_info["name"] == "tpf-sim"

    # the path: the mission's 300 samples, as a line strip
    mission = load_mission(f.mission)
    want_path = mission.path.sample(300)
    for feed in (got, truth):
        (entity,) = feed[fx.PATH_TOPIC][0].message.entities
        pts = np.array([[p.x, p.y, p.z] for p in entity.lines[0].points])
        np.testing.assert_allclose(pts, want_path, rtol=0, atol=1e-12)

    # payload, vehicle and cable at each instant; the cable joins the vehicle to the payload
    taut_lengths = []
    for rec in got["3d/scene"]:
        ents = _entities(rec.message)
        assert set(ents) == {"payload/estimate", "vehicle/estimate", "cable/estimate"}
        load = _p(ents["payload/estimate"].spheres[0].pose.position)
        quad = _p(ents["vehicle/estimate"].cubes[0].pose.position)
        ends = [_p(p) for p in ents["cable/estimate"].lines[0].points]
        np.testing.assert_array_equal(ends[0], quad)
        np.testing.assert_array_equal(ends[1], load)
        if quad[2] - load[2] > 0.9 * CABLE_M:  # hanging (taut), not on the ground
            taut_lengths.append(float(np.linalg.norm(quad - load)))
    assert len(taut_lengths) >= 50
    # the estimate of a rigid 0.4 m cable (1 % perturbed in the plant)
    assert max(abs(d - CABLE_M) for d in taut_lengths) < 0.02, taut_lengths

    # the vehicle clock: the scene is stamped with the t_s of the state it was built from
    state_ns = {round(s.message["t_s"] * 1e9) for s in got[keys.STATE]}
    scene_ns = [s.log_time_ns for s in got["3d/scene"]]
    assert scene_ns == sorted(scene_ns)
    assert all(t < 1e12 for t in scene_ns)  # plant seconds, not the wall clock (~1.8e18 ns)
    assert len(set(scene_ns) & state_ns) >= 10
    for s in got[keys.STATE][:20]:
        assert s.log_time_ns == round(s.message["t_s"] * 1e9)
    # 50 Hz of vehicle time
    assert np.median(np.diff(scene_ns)) == pytest.approx(1e9 / fx.SCENE_RATE_HZ, abs=1e6)
    # the truth's scene from the plant
    for rec in truth["3d/truth/scene"]:
        assert set(_entities(rec.message)) == {"payload/truth", "vehicle/truth", "cable/truth"}
        assert rec.log_time_ns < 1e12

    # and the flight's log holds the same 3D channels, decodable, on the same clock
    assert r.log_path is not None
    logged = _decoded(r.log_path)
    assert {fx.PATH_TOPIC, "3d/scene", "3d/tf", "3d/vehicle_pose", "3d/payload_pose"} <= set(
        logged)
    live = {s.log_time_ns: s.message for s in got["3d/scene"]}
    same = [(ns, m) for ns, m in logged["3d/scene"] if ns in live]
    assert len(same) >= 10
    for ns, m in same:
        # the same scene, live and in the log
        assert m.SerializeToString(deterministic=True) == live[ns].SerializeToString(
            deterministic=True)
    print(f"\nfoxglove live: {len(got['3d/scene'])} scenes, {len(truth['3d/truth/scene'])} "
          f"truth scenes; cable {min(taut_lengths):.4f}..{max(taut_lengths):.4f} m; "
          f"subprotocol {client.subprotocol}; {r.wall_s:.1f} s wall")
    assert re.search(r"Foxglove", r.companion_log)
