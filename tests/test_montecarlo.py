"""Monte Carlo: independent seeds, the distribution, failures with their seeds; local spawn
workers and a local Dask cluster."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tpf_offboard.analysis.montecarlo import (
    MonteCarloOptions,
    RunOutcome,
    figure_stats,
    format_table,
    run_montecarlo,
)
from tpf_offboard.cli import main

ROOT = Path(__file__).resolve().parents[1]
SINE = (ROOT / "missions" / "sine.yaml").read_text()


def test_local_workers_give_one_outcome_per_seed() -> None:
    res = run_montecarlo(SINE, MonteCarloOptions(n=4, seed0=10, duration_s=1.0, workers=2,
                                                 progress=False), "sine")
    assert [r.seed for r in res.runs] == [10, 11, 12, 13]
    assert all(r.summary["seed"] == r.seed for r in res.runs)
    assert all(r.summary["simulated_s"] == pytest.approx(1.0) for r in res.runs)
    # independent perturbations and noise: the runs differ
    assert len({r.summary["cross_track_final_m"] for r in res.runs}) == 4
    # 1 s is too short to converge from 10 m off the path: all fail, each with its seed
    assert [s for s, _ in res.failures] == [10, 11, 12, 13]
    assert res.stats["max_thrust_n"].n == 4
    d = res.to_dict()
    json.dumps(d)
    assert d["n_failed"] == 4
    assert "seed 12" in format_table(res)


def test_same_seed_same_result_serial_and_parallel() -> None:
    a = run_montecarlo(SINE, MonteCarloOptions(n=2, duration_s=0.5, workers=1, progress=False))
    b = run_montecarlo(SINE, MonteCarloOptions(n=2, duration_s=0.5, workers=2, progress=False))
    for ra, rb in zip(a.runs, b.runs, strict=True):
        assert ra.summary == rb.summary


def test_figure_stats() -> None:
    runs = [RunOutcome(s, {"x": float(s % 5)}, 0.0, False) for s in range(100)]
    runs.append(RunOutcome(100, {"x": None}, 0.0, True, "boom"))
    st = figure_stats(runs, "x")
    assert st.n == 100
    assert st.median == 2.0
    assert st.worst == 4.0
    assert st.worst_seed == 4
    assert st.p95 == pytest.approx(4.0)


def test_a_crashing_run_is_a_failure_not_a_crash() -> None:
    from tpf_offboard.analysis.montecarlo import run_one

    out = run_one("not: a: mission", 3)
    assert out.failed and out.seed == 3 and out.reason is not None


def test_dask_local_cluster() -> None:
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(processes=True, n_workers=2, threads_per_worker=1,
                                  dashboard_address=None) as cluster:
        res = run_montecarlo(SINE, MonteCarloOptions(n=3, seed0=5, duration_s=0.5,
                                                     dask_address=cluster.scheduler_address,
                                                     progress=False))
    ref = run_montecarlo(SINE, MonteCarloOptions(n=3, seed0=5, duration_s=0.5, workers=1,
                                                 progress=False))
    assert [r.seed for r in res.runs] == [5, 6, 7]
    assert [r.summary for r in res.runs] == [r.summary for r in ref.runs]


def test_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "mc.json"
    status = main(["montecarlo", str(ROOT / "missions" / "sine.yaml"), "-n", "2", "--workers",
                   "1", "--duration", "0.5", "--seed0", "7", "--json", str(out),
                   "--no-progress"])
    assert status == 1  # 0.5 s: not converged
    data = json.loads(out.read_text())
    assert [r["seed"] for r in data["runs"]] == [7, 8]
    assert "| cross_track_final_m |" in capsys.readouterr().out
    assert main(["montecarlo", str(ROOT / "missions" / "sine.yaml"), "-n", "0"]) == 2


@pytest.mark.unit
def test_disturbances_reach_every_run() -> None:
    from tpf_offboard.dynamics.disturbance import Push

    opts = MonteCarloOptions(n=2, duration_s=3.0, workers=1, progress=False, plant="rigid",
                             pushes=(Push("load", 1.0, 0.5, (0.05, 0.0, 0.0)),),
                             wind_enu_m_s=(0.5, 0.0, 0.0), delay_ms=10.0, compensate=True)
    res = run_montecarlo((ROOT / "missions" / "circle.yaml").read_text(), opts, "circle")
    for r in res.runs:
        assert r.summary["pushes"] == ["load:1:0.5:0.05,0,0"]
        assert r.summary["wind_enu_m_s"] == [0.5, 0.0, 0.0]
        assert r.summary["delay_ms"] == 10.0 and r.summary["compensated"] is True
        assert r.summary["disturbance_s"] == [1.0, 1.5]
    assert res.to_dict()["options"]["delay_ms"] == 10.0
