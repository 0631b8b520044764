"""Test tiers. Every test carries exactly one of the markers registered in pyproject.toml:

* ``unit``: in-process, no child processes (``scripts/test.sh --fast`` runs this tier);
* ``sitl``: the plant and the companion (or another of the project's commands) as real child
  processes over loopback, in lockstep (deterministic on any machine, only slower when loaded);
* ``realtime``: child processes on the wall clock (network faults, latency); bounds have the
  headroom a loaded 2-core machine needs;
* ``bench``: the benchmark scripts in their quick modes (they report, never assert speed).

A test without an explicit tier marker gets one from what its code calls: ``fly``/``Flight``
with ``lockstep=False`` -> realtime; ``fly``/``Flight``/``Proc``/``subprocess``/``run_cli``/
``_exe``, multiprocessing (in the test or in a function of its module that it calls) -> sitl;
otherwise unit. Mark a test explicitly where that guess would be wrong.
"""

from __future__ import annotations

import ast
import contextlib
import inspect
import os
import re
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parent.parent
MISSIONS = ROOT / "missions"
TIERS = ("unit", "sitl", "realtime", "bench")
#: what starts a child process in a test's code (names as calls, not as parts of other names)
_CHILD_PROCESS_RX = re.compile(
    r"(?<![\w.])(fly|Flight|Proc|run_cli|_exe|start_proxy|run_sim|run_companion|Popen"
    r"|LocalCluster)\(|subprocess\.|create_subprocess|\.Process\(|ProcessPoolExecutor\(")


_SPAWNERS: dict[str, frozenset[str]] = {}


def _module_spawners(module: Any) -> frozenset[str]:
    """Names of the module's functions that start child processes, directly or through
    another function of the module (a test that calls a helper that flies is not a unit
    test)."""
    name = getattr(module, "__name__", "")
    if name not in _SPAWNERS:
        try:
            tree = ast.parse(inspect.getsource(module))
        except (OSError, TypeError, SyntaxError):
            _SPAWNERS[name] = frozenset()
            return _SPAWNERS[name]
        calls: dict[str, set[str]] = {}
        direct: set[str] = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                seg = ast.unparse(node)
                if _CHILD_PROCESS_RX.search(seg):
                    direct.add(node.name)
                calls[node.name] = {c.func.id for c in ast.walk(node)
                                    if isinstance(c, ast.Call) and isinstance(c.func, ast.Name)}
        spawners = set(direct)
        grew = True
        while grew:
            grew = False
            for fn, called in calls.items():
                if fn not in spawners and called & spawners:
                    spawners.add(fn)
                    grew = True
        _SPAWNERS[name] = frozenset(spawners)
    return _SPAWNERS[name]


def _guess_tier(item: pytest.Function) -> str:
    try:
        src = inspect.getsource(item.function)
    except (OSError, TypeError):
        return "unit"
    if "lockstep=False" in src:
        return "realtime"
    if _CHILD_PROCESS_RX.search(src):
        return "sitl"
    if item.function.__name__ in _module_spawners(item.module):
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


#: niceness of a real-time test and the processes it starts (inherited): on a real companion
#: the flight processes run above the rest of the machine (nice, chrt), and a real-time flight
#: starved of the CPU by a neighbour for a few hundred milliseconds fails as a real one would
REALTIME_NICE = -15


@pytest.fixture(autouse=True)
def _realtime_priority(request: pytest.FixtureRequest) -> Any:
    """Real-time tests run at :data:`REALTIME_NICE` where the OS allows it (root or
    CAP_SYS_NICE), at the normal priority elsewhere; either way the test asserts the same."""
    if request.node.get_closest_marker("realtime") is None:
        yield
        return
    before = os.nice(0)
    raised = False
    with contextlib.suppress(PermissionError):
        os.nice(REALTIME_NICE - before)
        raised = True
    try:
        yield
    finally:
        if raised:
            os.nice(before - os.nice(0))  # back down: always allowed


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
