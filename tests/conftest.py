"""Test tiers. Every test carries exactly one of the markers registered in pyproject.toml:

* ``unit``: in-process, no child processes (``scripts/test.sh --fast`` runs this tier);
* ``sitl``: the plant and the companion (or another of the project's commands) as real child
  processes over loopback, in lockstep (deterministic on any machine, only slower when loaded);
* ``realtime``: child processes on the wall clock (network faults, latency); bounds have the
  headroom a loaded 2-core machine needs;
* ``bench``: the benchmark scripts in their quick modes (they report, never assert speed).

A test without an explicit tier marker gets one from what its code calls: ``fly``/``Flight``
with ``lockstep=False`` -> realtime; ``fly``/``Flight``/``Proc``/``subprocess``/``run_cli``/
``_exe`` -> sitl; otherwise unit. Mark a test explicitly where that guess would be wrong.
"""

from __future__ import annotations

import inspect
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parent.parent
MISSIONS = ROOT / "missions"
TIERS = ("unit", "sitl", "realtime", "bench")
_CHILD_PROCESS_NAMES = ("fly(", "Flight(", "Proc(", "subprocess.", "run_cli(", "_exe(",
                        "start_proxy(", "run_sim(", "run_companion(")


def _guess_tier(item: pytest.Function) -> str:
    try:
        src = inspect.getsource(item.function)
    except (OSError, TypeError):
        return "unit"
    if "lockstep=False" in src:
        return "realtime"
    if any(name in src for name in _CHILD_PROCESS_NAMES):
        return "sitl"
    return "unit"


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        tiers = [t for t in TIERS if item.get_closest_marker(t) is not None]
        if len(tiers) > 1:
            raise pytest.UsageError(f"{item.nodeid}: more than one tier marker {tiers}")
        if not tiers and isinstance(item, pytest.Function):
            item.add_marker(getattr(pytest.mark, _guess_tier(item)))


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item: pytest.Item) -> None:
    from tests import sitl_helpers

    sitl_helpers.FLIGHTS.clear()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Any:
    """A failing test that flew shows both processes' last log lines."""
    outcome = yield
    rep = outcome.get_result()
    if rep.when == "call" and rep.failed:
        from tests import sitl_helpers

        for flight in sitl_helpers.FLIGHTS:
            for title, text in flight.log_tails():
                rep.sections.append((title, text))


@pytest.fixture
def missions_dir() -> Path:
    return MISSIONS
