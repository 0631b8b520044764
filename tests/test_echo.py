"""``tpf-echo``: the compact view, --fields, --precision, --rate and --json, first as pure
functions, then against a real Zenoh session (a publisher in a spawned process, ``tpf-echo``
in a subprocess, unix-socket endpoint in /tmp, scouting off)."""

from __future__ import annotations

import itertools
import multiprocessing as mp
import os
import re
import subprocess
import sys
import time
from collections.abc import Iterator
from multiprocessing.synchronize import Event as MpEvent
from pathlib import Path
from typing import Any

import orjson
import pytest

from tests.test_telemetry import RATE_HZ, publisher_main
from tpf_offboard.telemetry import keys, synthetic
from tpf_offboard.telemetry.schemas import StatusMsg
from tpf_offboard.telemetry.zenoh_io import Received
from tpf_offboard.tools.echo import (
    EchoFormat,
    EchoUsageError,
    RateLimiter,
    format_float,
    format_value,
    parse_fields,
    round_floats,
    select,
    wrap,
)

#: a float token of the compact view: digits, a point, an exponent
FLOAT = re.compile(r"(?<![\w.])-?\d+\.\d+(?:e[-+]\d+)?")


def received(suffix: str, msg: Any, vehicle: str = "v1") -> Received:
    return Received(f"tpf/{vehicle}/{suffix}", msg.SCHEMA, msg.to_json(), "put", 0.0)


def significant_digits(token: str) -> int:
    mantissa = token.lstrip("-").split("e")[0].replace(".", "").lstrip("0")
    return len(mantissa.rstrip("0")) if "." in token else len(mantissa)


# --- pure functions ----------------------------------------------------------------------


@pytest.mark.unit
def test_parse_fields_and_select() -> None:
    assert parse_fields("t_s, counters.steps,load_pos_m.2") == (
        ("t_s",), ("counters", "steps"), ("load_pos_m", 2))
    for bad in ("a,,b", "b..c", "", "a."):
        with pytest.raises(EchoUsageError, match="empty field name"):
            parse_fields(bad)
    data = {"t_s": 1.5, "counters": {"steps": 3}, "load_pos_m": [1.0, 2.0, 3.0]}
    assert select(data, parse_fields("t_s,counters.steps,load_pos_m.2,nope,load_pos_m.9")) \
        == {"t_s": 1.5, "counters.steps": 3, "load_pos_m.2": 3.0}


@pytest.mark.unit
def test_floats_to_significant_digits() -> None:
    assert format_value(15.385000000000002, 4) == "15.39"
    assert format_value(0.000123456, 4) == "0.0001235"
    assert format_value(-2.0, 4) == "-2"
    assert format_float(12345.6, 4) == "12346"  # no exponent for large magnitudes
    assert format_float(1.0e-7, 4) == "1e-07"
    assert format_value(float("nan"), 4) == "nan"
    assert format_value(15.385000000000002, 2) == "15"
    assert round_floats({"a": [15.385000000000002, 7], "b": float("inf")}, 3) == {
        "a": [15.4, 7], "b": float("inf")}


@pytest.mark.unit
def test_values_compact() -> None:
    assert format_value(None, 4) == "null" and format_value(True, 4) == "true"
    assert format_value("follow", 4) == "follow"
    assert format_value("tick 3", 4) == '"tick 3"'  # a space: quoted
    assert format_value([1.23456, 2], 3) == "[1.23,2]"
    assert format_value(list(range(301)), 4) == "[0,1,2,...298 more]"


@pytest.mark.unit
def test_wrap_never_exceeds_the_width() -> None:
    pieces = [f"field_{i}={i * 1.5}" for i in range(40)] + ["x" * 250]
    for width in (20, 60, 80, 133):
        lines = wrap("tpf/v1/telemetry/status [tpf.Status]", pieces, width)
        assert all(len(line) <= width for line in lines), width
        joined = " ".join(line.strip() for line in lines)
        assert all(p[:10] in joined for p in pieces[:40])
    assert len(wrap("head", pieces, None)) == 1


@pytest.mark.unit
def test_rate_limiter_per_key_on_the_sample_clock() -> None:
    lim = RateLimiter(2.0)  # one sample per 0.5 s per key
    ts = [k * 0.05 for k in range(41)]  # 20 Hz for 2 s
    passed = [t for t in ts if lim.accept("a", t)]
    assert passed == pytest.approx([0.0, 0.5, 1.0, 1.5, 2.0], abs=1e-9)
    assert lim.accept("b", 0.1)  # another key has its own window
    assert lim.accept("a", 0.2)  # the clock went back (a restarted plant): starts over
    assert not lim.accept("a", 0.3)


@pytest.mark.unit
def test_compact_lines_of_every_channel_fit_80_columns() -> None:
    msgs: dict[str, Any] = dict(synthetic.sample(3.2, "v1"))
    msgs[keys.STATUS] = synthetic.status(15.385000000000002, "v1", drops=0, ticks=7)
    msgs[keys.MISSION] = synthetic.mission()
    fmt = EchoFormat(width=80)
    for suffix, msg in msgs.items():
        lines = fmt.lines(received(suffix, msg))
        assert lines[0].startswith(f"tpf/v1/{suffix} [{msg.SCHEMA}]")
        assert all(len(line) <= 80 for line in lines), lines
        text = " ".join(lines)
        for token in FLOAT.findall(text):
            assert significant_digits(token) <= 4 or f"t_s={token}" in text, token
    status = fmt.lines(received(keys.STATUS, msgs[keys.STATUS]))
    assert "t_s=15.385" in status[0] and "phase=follow" in status[0]
    assert "    counters: ticks=7" in status  # a nested object on its own line


@pytest.mark.unit
def test_nested_objects_get_a_line_each() -> None:
    r = Received("tpf/v1/x", "tpf.X", orjson.dumps(
        {"t_s": 1.0, "a": {"b": {"c": 1}, "d": 2.123456}, "e": {}, "f": "ok"}), "put", 0.0)
    assert EchoFormat(width=80).lines(r) == [
        "tpf/v1/x [tpf.X] t_s=1.000 e={} f=ok", "    a: b.c=1 d=2.123"]
    long = Received("tpf/v1/x", "tpf.X", orjson.dumps(
        {"counters": {f"counter_{i}": i for i in range(30)}}), "put", 0.0)
    lines = EchoFormat(width=60).lines(long)
    assert lines[0] == "tpf/v1/x [tpf.X]" and lines[1].startswith("    counters: counter_0=0")
    assert all(ln.startswith("      counter_") for ln in lines[2:]) and len(lines) > 3
    assert all(len(ln) <= 60 for ln in lines)


@pytest.mark.unit
def test_fields_precision_and_json_views() -> None:
    st = received(keys.STATUS, synthetic.status(15.385000000000002, "v1", drops=0, ticks=7))
    f = parse_fields("phase,counters.ticks,loop.period_p99_ms")
    assert EchoFormat(fields=f, width=100).lines(st) == [
        "tpf/v1/telemetry/status [tpf.Status] phase=follow counters.ticks=7 "
        "loop.period_p99_ms=5.4"]
    assert EchoFormat(fields=parse_fields("nothing.here")).lines(st) == []
    (line,) = EchoFormat(as_json=True).lines(st)
    assert line == "tpf/v1/telemetry/status [tpf.Status] " + st.payload.decode()  # verbatim
    (line,) = EchoFormat(as_json=True, precision=3, fields=parse_fields("t_s,vehicle")).lines(st)
    assert orjson.loads(line.split("] ", 1)[1]) == {"t_s": 15.4, "vehicle": "v1"}
    gone = Received("tpf/v1/alive", None, b"", "gone", 0.0)
    assert EchoFormat(fields=f).lines(gone) == ["tpf/v1/alive [gone]"]
    junk = Received("tpf/v1/telemetry/state", None, b"\xff\x00 not json", "put", 0.0)
    assert EchoFormat(width=80).lines(junk)[0].startswith("tpf/v1/telemetry/state [-] (not JSON)")


# --- a real Zenoh session ----------------------------------------------------------------


@pytest.fixture
def endpoint() -> Iterator[str]:
    short = Path("/tmp") / f"tpf-echo-{os.getpid()}-{time.monotonic_ns() % 10**9}.sock"
    yield f"unixsock-stream/{short}"
    short.unlink(missing_ok=True)


@pytest.fixture
def publisher(endpoint: str) -> Iterator[None]:
    ctx = mp.get_context("spawn")
    stop: MpEvent = ctx.Event()
    proc = ctx.Process(target=publisher_main, args=(endpoint, "e1", stop), daemon=True)
    proc.start()
    yield
    stop.set()
    proc.join(10)
    if proc.is_alive():
        proc.kill()
        proc.join()


def run_echo(endpoint: str, *args: str, columns: int = 80) -> list[str]:
    out = subprocess.run(
        [sys.executable, "-m", "tpf_offboard.tools.echo", *args, "--connect", endpoint],
        capture_output=True, text=True, timeout=120, check=True,
        env=dict(os.environ, COLUMNS=str(columns)))
    return out.stdout.splitlines()


@pytest.mark.sitl
def test_echo_compact_default_fits_the_terminal(endpoint: str, publisher: None) -> None:
    lines = run_echo(endpoint, "tpf/e1/**", "--count", "30", columns=80)
    assert lines and all(len(line) <= 80 for line in lines), max(lines, key=len)
    heads = [ln for ln in lines if not ln.startswith(" ")]
    assert len(heads) == 30  # one sample, one head line (+ continuations)
    seen = {ln.split(" ", 1)[0] for ln in heads}
    assert {"tpf/e1/telemetry/state", "tpf/e1/telemetry/status"} <= seen, seen
    text = "\n".join(ln for ln in lines if not ln.startswith("tpf/e1/mission"))
    for token in FLOAT.findall(text):
        assert significant_digits(token) <= 4 or f"t_s={token}" in text, token
    assert '{"' not in text  # no JSON objects in the compact view


@pytest.mark.sitl
def test_echo_fields_rate_and_json(endpoint: str, publisher: None) -> None:
    lines = run_echo(endpoint, "tpf/e1/telemetry/status", "--fields", "t_s,phase,counters.ticks",
                     "--rate", "2", "--count", "4")
    assert len(lines) == 4, lines
    ts = []
    for line in lines:
        m = re.fullmatch(r"tpf/e1/telemetry/status \[tpf\.Status\] t_s=(\d+\.\d{3}) "
                         r"phase=(\w+) counters\.ticks=(\d+)", line)
        assert m is not None, line
        ts.append(float(m.group(1)))
        assert round(float(m.group(1)) * RATE_HZ) == int(m.group(3))  # the publisher's tick
    gaps = [b - a for a, b in itertools.pairwise(ts)]
    assert all(g >= 0.5 - 1e-9 for g in gaps), gaps  # at most 2 Hz on the samples' clock
    lines = run_echo(endpoint, "tpf/e1/telemetry/state", "--json", "--precision", "3",
                     "--count", "2", columns=40)
    assert len(lines) == 2
    for line in lines:
        key, payload = line.split(" [tpf.State] ", 1)
        data = orjson.loads(payload)  # one line, however long, in --json
        assert key == "tpf/e1/telemetry/state" and len(line) > 40
        for v in data["load_pos_m"]:
            assert significant_digits(repr(v)) <= 3
    status = run_echo(endpoint, "tpf/e1/telemetry/status", "--json", "--count", "1")
    assert StatusMsg.from_json(status[0].split("] ", 1)[1]).vehicle == "e1"  # verbatim JSON


@pytest.mark.sitl
def test_bad_options_one_line() -> None:
    for args, what in ((["--fields", "a,,b"], "empty field name"),
                       (["--precision", "0"], "--precision 0"),
                       (["--rate", "-1"], "--rate -1"),
                       (["--width", "-5"], "--width -5")):
        r = subprocess.run([sys.executable, "-m", "tpf_offboard.tools.echo", *args],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 2
        last = r.stderr.strip().splitlines()[-1]
        assert what in last and "Traceback" not in r.stderr, r.stderr
