"""MCAP flight logs: round trip, crash (kill -9) safety, truncated files; compressed (zstd, lz4)
and uncompressed logs (what the first versions wrote) alike."""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import os
import signal
import time
from pathlib import Path

import jsonschema
import orjson
import pytest
from mcap.reader import make_reader

from tpf_offboard.telemetry import keys, synthetic
from tpf_offboard.telemetry.flightlog import (
    CLOCK_TOPIC,
    Compression,
    FlightLogWriter,
    iter_log,
    iter_raw,
    read_log,
    read_log_metadata,
)
from tpf_offboard.telemetry.schemas import EventMsg, StateMsg, TelemetryMsg

pytestmark = pytest.mark.unit

ALL_TOPICS = {keys.STATE, keys.TRANSVERSE, keys.SETPOINT, keys.STATUS, keys.EVENT, keys.TRUTH,
              keys.MISSION}


def _flight(n: int) -> list[tuple[str, TelemetryMsg]]:
    out: list[tuple[str, TelemetryMsg]] = [(keys.MISSION, synthetic.mission())]
    for k in range(n):
        t = k * 0.005
        out.extend(synthetic.sample(t).items())
        if k % 40 == 0:
            out.append((keys.STATUS, synthetic.status(t, "v1", 0, k)))
        if k % 100 == 0:
            out.append((keys.EVENT, EventMsg(t, "phase", f"phase {k}")))
    return out


COMPRESSIONS = ["zstd", "lz4", "none"]


def _chunk_compressions(path: Path) -> set[str]:
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return {c.compression for c in summary.chunk_indexes}


@pytest.mark.parametrize("compression", COMPRESSIONS)
def test_round_trip_every_channel(tmp_path: Path, compression: Compression) -> None:
    path = tmp_path / "flight.mcap"
    written = _flight(400)
    with FlightLogWriter(path, vehicle="v1", metadata={"mission": "synthetic"},
                         compression=compression) as log:
        for topic, msg in written:
            log.write(topic, msg)
    got = read_log(path)
    assert set(got) == ALL_TOPICS | {CLOCK_TOPIC}
    assert 1 <= len(got[CLOCK_TOPIC]) <= 3  # one per flush (the last at close)
    for topic in ALL_TOPICS:
        want = [m.to_dict() for t, m in written if t == topic]
        assert got[topic] == want, topic
    assert len(got[keys.STATE]) == 400 and len(got[keys.STATUS]) == 10
    # decodes back into equal messages
    first = StateMsg.from_dict(got[keys.STATE][1])
    assert first == synthetic.sample(0.005)[keys.STATE]
    assert read_log_metadata(path) == {"vehicle": "v1", "mission": "synthetic",
                                       "created_unix_s": read_log_metadata(path)["created_unix_s"]}

    # a complete, indexed MCAP file: mcap's own seeking reader uses its summary
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        n_3d = sum(1 for r in iter_raw(path) if r.message_encoding == "protobuf")
        assert n_3d > 0  # the Foxglove 3D channels (tests/test_foxglove.py decodes them)
        assert summary.statistics.message_count == len(written) + len(got[CLOCK_TOPIC]) + n_3d
        for sch in summary.schemas.values():
            if sch.encoding == "protobuf":
                assert sch.name.startswith("foxglove.")
                continue
            assert sch.encoding == "jsonschema"
            schema = orjson.loads(sch.data)
            assert schema["title"] == sch.name
        for ch in summary.channels.values():
            assert ch.message_encoding == ("protobuf" if ch.topic.startswith("3d/") else "json")
        # each JSON message validates against its channel's JSON Schema
        n = 0
        for msg_schema, channel, record in reader.iter_messages():
            if channel.message_encoding != "json":
                continue
            if n % 50 == 0:
                assert msg_schema is not None
                jsonschema.validate(orjson.loads(record.data), orjson.loads(msg_schema.data))
            n += 1
        assert n == len(written) + len(got[CLOCK_TOPIC])
    assert _chunk_compressions(path) == {"" if compression == "none" else compression}
    recs = list(iter_log(path))
    assert recs[1].schema == "tpf.State"
    assert recs[1].publish_time_ns == 0  # t_s = 0.0
    assert recs[2].publish_time_ns == 0


def test_default_is_zstd_and_much_smaller(tmp_path: Path) -> None:
    written = _flight(2000)
    sizes = {}
    for compression in ("zstd", "none"):
        path = tmp_path / f"{compression}.mcap"
        with FlightLogWriter(path, compression=compression) as log:
            for topic, msg in written:
                log.write(topic, msg)
        sizes[compression] = path.stat().st_size
        assert ([(r.topic, r.data) for r in iter_log(path) if r.topic != CLOCK_TOPIC]
                == [(t, m.to_dict()) for t, m in written])
    assert FlightLogWriter(tmp_path / "x.mcap").compression == "zstd"
    assert sizes["zstd"] < sizes["none"] / 3, sizes


@pytest.mark.parametrize("compression", COMPRESSIONS)
def test_truncated_file_reads_a_prefix(tmp_path: Path, compression: Compression) -> None:
    path = tmp_path / "flight.mcap"
    written = _flight(300)
    with FlightLogWriter(path, flush_interval_s=0.05, compression=compression) as log:
        for i, (topic, msg) in enumerate(written):
            log.write(topic, msg)
            if i % 200 == 0:
                log.flush()  # several chunks
    data = path.read_bytes()
    full = [(r.topic, r.data) for r in iter_log(path)]
    assert len([r for r in full if r[0] != CLOCK_TOPIC]) == len(written)
    counts = []
    fracs = sorted({0.0, 0.1, 0.33, 0.5, 0.77, 0.9, 0.99, 1.0, *(k / 97 for k in range(97))})
    for frac in fracs:
        cut = tmp_path / f"cut{frac}.mcap"
        cut.write_bytes(data[: int(len(data) * frac)])
        part = [(r.topic, r.data) for r in iter_log(cut)]
        assert part == full[: len(part)]
        counts.append(len(part))
    assert counts == sorted(counts) and counts[0] == 0 and counts[-1] == len(full)
    assert 0 < counts[3] < len(full)


def _write_until_killed(path: str, started: mp.synchronize.Event,
                        compression: Compression) -> None:
    """Spawned child: logs a state sample every 5 ms, t_s = wall clock, forever."""
    with FlightLogWriter(path, vehicle="crash", compression=compression) as log:
        base = synthetic.sample(0.0)[keys.STATE]
        assert isinstance(base, StateMsg)
        k = 0
        while True:
            now = time.time()
            log.write(keys.STATE, dataclasses.replace(base, t_s=now, pos_std_m=float(k)))
            if k == 0:
                started.set()
            k += 1
            time.sleep(0.005)


@pytest.mark.parametrize("compression", ["zstd", "none"])
def test_kill_minus_9_loses_at_most_the_last_second(tmp_path: Path,
                                                    compression: Compression) -> None:
    path = tmp_path / "crash.mcap"
    ctx = mp.get_context("spawn")
    started = ctx.Event()
    proc = ctx.Process(target=_write_until_killed, args=(str(path), started, compression),
                       daemon=True)
    proc.start()
    try:
        assert started.wait(30)
        time.sleep(2.5)
        assert proc.pid is not None
        t_kill = time.time()
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.join(10)
    assert proc.exitcode == -signal.SIGKILL
    got = read_log(path)
    states = got[keys.STATE]
    assert len(states) > 200  # ~2.5 s at up to 200 Hz
    # contiguous: nothing missing before the cut (pos_std_m carries the sample counter)
    assert [s["pos_std_m"] for s in states] == [float(k) for k in range(len(states))]
    lost_s = t_kill - states[-1]["t_s"]
    print(f"kill -9: {len(states)} samples read, last {lost_s * 1e3:.0f} ms lost")
    assert 0.0 <= lost_s < 1.0, f"lost the last {lost_s:.2f} s"
    assert read_log_metadata(path)["vehicle"] == "crash"
