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
import atexit
import contextlib
import faulthandler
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


# --- hangs that no Python-level timeout breaks ------------------------------------------------
#: seconds beyond a test's pytest-timeout after which the C-level watchdog gives up on it
#: (``TPF_HANG_WATCHDOG_MARGIN_S`` sets it: tests/test_harness.py's short hang)
HANG_WATCHDOG_MARGIN_S = float(os.environ.get("TPF_HANG_WATCHDOG_MARGIN_S", "120"))
#: seconds a worker may take to exit after its last test (a library thread that never ends;
#: ``TPF_EXIT_WATCHDOG_S`` sets it)
EXIT_WATCHDOG_S = float(os.environ.get("TPF_EXIT_WATCHDOG_S", "120"))
_HANG_FILE: Any = None


def _hang_file() -> Any:
    """This process's hang report: ``$TPF_HANG_DIR/<pid>.txt`` (scripts/test.sh prints what
    is left there), the test's node id at its top; removed when the process ends normally."""
    global _HANG_FILE
    if _HANG_FILE is None:
        folder = Path(os.environ.get("TPF_HANG_DIR") or ROOT / "out" / "hangs")
        folder.mkdir(parents=True, exist_ok=True)
        _HANG_FILE = (folder / f"{os.getpid()}.txt").open("w+", encoding="utf-8")
    return _HANG_FILE


def _test_timeout_s(item: pytest.Item) -> float:
    """The test's pytest-timeout [s]: its marker, else ``--timeout``, else the ini's (0: none)."""
    marker = item.get_closest_marker("timeout")
    if marker is not None and marker.args:
        return float(marker.args[0])
    given = item.config.getoption("timeout", None)
    return float(given if given is not None else item.config.getini("timeout") or 0)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Any:
    """pytest-timeout interrupts a test from a Python signal handler, which never runs while
    the main thread is stuck in native code (a library call holding the GIL), nor once a
    timed-out test's teardown waits on something stuck: faulthandler's watchdog, a C thread,
    then writes every thread's stack to the hang report and ends this process, so that the
    run goes on (pytest-xdist reports the test as crashed) and says where it hung."""
    timeout_s = _test_timeout_s(item)
    if timeout_s <= 0:  # no timeout asked for (a debugging session): no watchdog either
        yield
        return
    f = _hang_file()
    f.seek(0)
    f.truncate()
    f.write(f"hung in {item.nodeid} (pid {os.getpid()}), every thread's stack:\n")
    f.flush()
    faulthandler.dump_traceback_later(timeout_s + HANG_WATCHDOG_MARGIN_S, exit=True, file=f)
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()


def pytest_sessionfinish(session: pytest.Session) -> None:
    """After the last test the process must still exit: a watchdog for its interpreter's end
    (a Zenoh session left open with a callback subscriber hangs it); the report is removed
    at exit."""
    f = _hang_file()
    f.seek(0)
    f.truncate()
    f.write(f"process {os.getpid()} did not exit {EXIT_WATCHDOG_S:g} s after its last test:\n")
    f.flush()
    faulthandler.dump_traceback_later(EXIT_WATCHDOG_S, exit=True, file=f)
    atexit.register(_remove_hang_file)


def _remove_hang_file() -> None:
    # the watchdog stays armed: a hang later in the interpreter's end still ends the process
    # (its report then goes to the removed file)
    if _HANG_FILE is not None:
        with contextlib.suppress(OSError):
            os.unlink(_HANG_FILE.name)
