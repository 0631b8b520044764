"""The test harness itself: a test stuck in native code, where pytest-timeout's signal handler
never runs, is ended by tests/conftest.py's watchdog with every thread's stack in the hang
report, and the run goes on; a process that cannot exit after its last test is ended too (real
pytest runs in child processes: two xdist workers, and one process as the realtime tier)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _pytest(test_source: str, tmp_path: Path, env: dict[str, str],
            *args: str) -> tuple[subprocess.CompletedProcess[str], list[str]]:
    """pytest with the project's configuration and conftest on ``test_source`` written outside
    tests/, its hang reports in ``tmp_path / "hangs"``: the run, and the reports' texts."""
    test_file = tmp_path / "test_child.py"
    test_file.write_text(test_source, encoding="utf-8")
    hang_dir = tmp_path / "hangs"
    p = subprocess.run([sys.executable, "-m", "pytest", "-q", "-c", str(ROOT / "pyproject.toml"),
                        "-p", "tests.conftest", "-p", "no:cacheprovider", *args, str(test_file)],
                       cwd=ROOT, env={**os.environ, "TPF_HANG_DIR": str(hang_dir),
                                      "PYTEST_ADDOPTS": "", **env},
                       capture_output=True, text=True, timeout=600)
    return p, [f.read_text(encoding="utf-8") for f in hang_dir.glob("*.txt")]


HANGING = '''
import ctypes

import pytest


@pytest.mark.unit
@pytest.mark.timeout(2)
def test_stuck_in_native_code():
    # a mutex locked twice by one thread, the GIL held (PyDLL): no Python code runs again
    libc = ctypes.PyDLL("libc.so.6")
    mutex = ctypes.create_string_buffer(64)  # zeroed: PTHREAD_MUTEX_INITIALIZER
    libc.pthread_mutex_lock(mutex)
    libc.pthread_mutex_lock(mutex)


@pytest.mark.unit
def test_after_it():
    assert True
'''


@pytest.mark.sitl
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's pthread mutex")
def test_a_test_stuck_in_native_code_is_ended_with_its_stacks(tmp_path: Path) -> None:
    p, reports = _pytest(HANGING, tmp_path, {"TPF_HANG_WATCHDOG_MARGIN_S": "3"}, "-n", "2")
    out = p.stdout + p.stderr
    assert p.returncode == 1, out
    assert "crashed while running" in out and "test_stuck_in_native_code" in out, out
    assert "1 failed, 1 passed" in out, out
    stuck = [r for r in reports if "test_stuck_in_native_code (pid" in r]
    assert len(stuck) == 1, reports
    # every thread's stack, the stuck one at the line that locks the second time
    lines = HANGING.splitlines()
    second_lock = len(lines) - lines[::-1].index("    libc.pthread_mutex_lock(mutex)")
    assert "Thread 0x" in stuck[0], stuck[0]
    assert f'test_child.py", line {second_lock} in test_stuck_in_native_code' in stuck[0], \
        stuck[0]


LINGERING = '''
import threading

import pytest


@pytest.mark.unit
def test_leaves_a_thread_that_never_ends():
    # as a Zenoh session left open with a callback subscriber does: the interpreter's exit
    # waits for it forever
    threading.Thread(target=threading.Event().wait, name="never-ends").start()


@pytest.mark.unit
def test_other():
    assert True
'''


@pytest.mark.sitl
def test_a_run_that_cannot_exit_is_ended_with_its_stacks(tmp_path: Path) -> None:
    """One process, as the realtime tier runs (pytest-xdist ends a lingering worker itself,
    after about 10 s): the tests pass, the interpreter's exit waits on the thread, and the
    watchdog ends the process with status 1 and the report."""
    p, reports = _pytest(LINGERING, tmp_path, {"TPF_EXIT_WATCHDOG_S": "3"})
    out = p.stdout + p.stderr
    assert "2 passed" in out and p.returncode == 1, out
    stuck = [r for r in reports if "did not exit 3 s after its last test" in r]
    assert len(stuck) == 1, reports
    assert "in _shutdown" in stuck[0], stuck[0]  # threading's wait for the thread at exit
