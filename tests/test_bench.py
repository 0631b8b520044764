"""The benchmark scripts run (their quick modes) and report what they claim: every section, with
finite figures, a nominal lockstep flight and Monte Carlo without failures. No assertion on
speed: the figures are measurements of the machine, written down in the README."""

from __future__ import annotations

import importlib.util
import json
import math
import subprocess
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

pytestmark = [pytest.mark.bench, pytest.mark.timeout(1800)]

ROOT = Path(__file__).resolve().parent.parent


def _bench_module() -> ModuleType:
    """scripts/bench.py as a module (its quick mode's sizes)."""
    spec = importlib.util.spec_from_file_location("bench", ROOT / "scripts" / "bench.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _run(*args: str, timeout: float = 1500) -> subprocess.CompletedProcess[str]:
    # a hang detector, not a speed bound: the quick bench takes about 1 min on an idle 2-core
    # machine and several times that beside other flights
    p = subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True,
                       timeout=timeout)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "Traceback" not in p.stderr
    return p


def _positive(d: dict[str, Any], *keys: str) -> None:
    for k in keys:
        v = d[k]
        assert isinstance(v, (int, float)) and math.isfinite(v) and v > 0, (k, v)


def test_bench_quick_writes_every_figure(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    p = _run("scripts/bench.py", "--quick", "--json", str(out))
    r = json.loads(out.read_text())
    assert set(r) >= {"machine", "reference", "law", "estimator", "plant", "simulate", "lockstep",
                      "zenoh", "montecarlo"}
    for k in ("rigid_fused", "rigid_step_by_step", "paper"):
        _positive(r["plant"][k], "median_us", "p99_us")
    for k in ("law_casadi_call", "law_compiled", "controller_step_compiled",
              "controller_step_casadi"):
        _positive(r["law"][k], "median_us", "p99_us")
    _positive(r["law"], "ratio_casadi_over_compiled")
    _positive(r["reference"]["udp_pingpong_us"], "median_us", "p99_us")
    _positive(r["reference"]["python_loop_10k_us"], "median_us", "p99_us")
    _positive(r["estimator"]["add"], "median_us", "p99_us")
    _positive(r["simulate"], "rtf")
    ls = r["lockstep"]
    assert ls["companion_exit"] == 0 and ls["phase"] == "done", ls
    _positive(ls, "rtf", "plant_time_s", "plant_cpu_us_per_period",
              "companion_cpu_us_per_period", "e2e_p50_ms", "e2e_p99_ms")
    assert ls["plant_time_s"] > 5.0  # take-off, lift, damping, 5 s of following, landing
    assert ls["e2e_p50_ms"] <= ls["e2e_p99_ms"] <= ls["e2e_max_ms"]
    _positive(ls, "period_over_pingpong", "companion_cpu_over_python_loop")
    z = r["zenoh"]
    assert z["on_5_subscribers"]["received_min"] > 0 and z["on_5_subscribers"]["drops"] == 0
    mc = r["montecarlo"]
    assert mc["runs"] == _bench_module().QUICK_MC_RUNS and mc["failed"] == 0
    # the table names each target
    for label in ("control law, compiled C", "plant physics step", "lockstep SITL real-time factor",
                  "ping-pong",
                  "offline simulate real-time factor", "Monte Carlo"):
        assert label in p.stdout


def test_micro_benchmarks_run() -> None:
    codec = _run("scripts/bench_codec.py", "--repeat", "200")
    assert "pymavlink" in codec.stdout and "codec" in codec.stdout
    est = _run("scripts/bench_estimator.py", "1")
    assert est.stdout.count("latency") == 2
