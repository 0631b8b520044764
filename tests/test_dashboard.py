"""The dashboard end to end: two synthetic vehicles publish over Zenoh (separate processes),
``tpf-dashboard`` serves the page, headless Chromium (Debian's ``chromium``, driven by
Playwright) shows it; the charts must receive samples. Screenshot: out/test-artifacts/."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from playwright.sync_api import Page, sync_playwright

ROOT = Path(__file__).resolve().parent.parent
ARTIFACTS = ROOT / "out" / "test-artifacts"
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--no-first-run"]


def _stop(proc: subprocess.Popen[str]) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            return proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
    return proc.wait()


@pytest.fixture
def endpoints() -> Iterator[list[str]]:
    socks = [Path("/tmp") / f"tpf-dash-{os.getpid()}-{i}.sock" for i in range(2)]
    yield [f"unixsock-stream/{s}" for s in socks]
    for s in socks:
        s.unlink(missing_ok=True)


@pytest.fixture
def vehicles(endpoints: list[str]) -> Iterator[list[subprocess.Popen[str]]]:
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "tpf_offboard.telemetry.synthetic", "--vehicle", name,
             "--listen", ep, "--rate", "100", "--duration", "120"],
            text=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        for name, ep in zip(("alpha", "bravo"), endpoints, strict=True)
    ]
    yield procs
    for p in procs:
        _stop(p)


@pytest.fixture
def dashboard(endpoints: list[str]) -> Iterator[tuple[str, subprocess.Popen[str]]]:
    args = [sys.executable, "-m", "tpf_offboard.dashboard.server", "--port", "0"]
    for ep in endpoints:
        args += ["--connect", ep]
    proc = subprocess.Popen(args, text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout is not None
    line = proc.stdout.readline()  # "tpf-dashboard: http://127.0.0.1:PORT/  (...)"
    assert line.startswith("tpf-dashboard: http://127.0.0.1:"), line
    yield line.split()[1], proc
    assert _stop(proc) == 0  # SIGTERM: a clean shutdown, session closed


def _counts(page: Page, vehicle: str) -> dict[str, int]:
    """Points in the page's Plotly traces (what the charts actually hold)."""
    counts: dict[str, int] = page.evaluate(
        """(v) => {
            const n = (id, i) => document.getElementById(`${v}-${id}`).data[i].x.length;
            return { top_payload: n("top", 1), top_vehicle: n("top", 2), path: n("top", 0),
                     side_payload: n("side", 1), cross: n("cross", 0), along: n("along", 0),
                     eta1: n("eta", 0), mu1: n("mu", 0), thrust: n("thrust", 0),
                     tau3: n("torque", 2), truth: n("top", 3) };
        }""",
        vehicle,
    )
    return counts


def test_dashboard_in_headless_chromium(
    vehicles: list[subprocess.Popen[str]], dashboard: tuple[str, subprocess.Popen[str]]
) -> None:
    url, _ = dashboard
    errors: list[str] = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1600, "height": 2000})
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(url)
            page.wait_for_function("window.tpf && window.tpf.connected", timeout=120_000)
            page.wait_for_function(
                """() => ['alpha', 'bravo'].every(v => window.tpf.vehicles[v]
                       && window.tpf.vehicles[v].rows.state > 10
                       && window.tpf.vehicles[v].phase === 'follow')""",
                timeout=30_000)
            page.wait_for_timeout(300)
            first = {v: _counts(page, v) for v in ("alpha", "bravo")}
            t0 = time.monotonic()
            page.wait_for_timeout(2000)
            second = {v: _counts(page, v) for v in ("alpha", "bravo")}
            dt = time.monotonic() - t0
            state = page.evaluate("window.tpf")
            limits = page.evaluate(
                "document.getElementById('alpha-thrust').layout.shapes.map(s => s.y0)")
            phase_text = page.inner_text("#vehicle-alpha .phase")
            ARTIFACTS.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(ARTIFACTS / "dashboard.png"), full_page=True)
        finally:
            browser.close()

    assert not errors, errors
    for v in ("alpha", "bravo"):
        a, b = first[v], second[v]
        assert a["path"] == 301 and b["path"] == 301  # the mission, from the queryable
        for trace in ("top_payload", "top_vehicle", "side_payload", "cross", "along", "eta1",
                      "mu1", "thrust", "tau3", "truth"):
            grown = b[trace] - a[trace]
            # the dashboard downsamples 100 Hz to 20 Hz: ~40 points in 2 s
            assert 15 <= grown <= 1.5 * 20 * dt + 5, (v, trace, a[trace], b[trace])
        assert state["vehicles"][v]["alive"] is True
        assert state["vehicles"][v]["failsafe"] is None
    assert limits == [16.0]
    assert phase_text == "follow"
    print(f"dashboard: {second['alpha']['top_payload'] - first['alpha']['top_payload']} points "
          f"in {dt:.2f} s per trace, {state['messages']} WebSocket messages")
