"""The dashboard during a real SITL flight: ``tpf-sim`` (truth over Zenoh as a client) and
``tpf-offboard`` (the Zenoh hub) fly the short circle in lockstep; ``tpf-dashboard`` serves the
page; headless Chromium (Debian's ``chromium`` via Playwright) must show the flight's samples.
Screenshot: out/test-artifacts/dashboard-sitl.png."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from playwright.sync_api import TimeoutError as PlaywrightTimeout
from playwright.sync_api import sync_playwright

from tests.sitl_helpers import Flight
from tests.test_dashboard import ARTIFACTS, CHROMIUM, CHROMIUM_ARGS, _counts, _stop


def test_dashboard_follows_a_sitl_flight(tmp_path: Path) -> None:
    sock = Path("/tmp") / f"tpf-dash-sitl-{os.getpid()}.sock"
    endpoint = f"unixsock-stream/{sock}"
    zc = tmp_path / "plant-zenoh.json5"
    # the plant joins as a client of the companion's session; it retries until that is up
    zc.write_text(f'{{ mode: "client", connect: {{ endpoints: ["{endpoint}"], timeout_ms: 5000 }}, '
                  'scouting: { multicast: { enabled: false }, gossip: { enabled: false } } }')
    dash: subprocess.Popen[str] | None = None
    errors: list[str] = []
    try:
        with Flight(tmp_path, "short_circle", zenoh=True, mission_overrides={"duration_s": 20},
                    companion_args=["--vehicle", "sitl", "--zenoh-listen", endpoint],
                    sim_args=["--zenoh", "--zenoh-config", str(zc), "--vehicle-name", "sitl"]
                    ) as f:
            # the companion first (it hosts the Zenoh session), the plant once it listens
            companion = f.start_companion()
            companion.wait_for(r"telemetry on tpf/sitl", timeout=60)
            f.start_sim()
            dash = subprocess.Popen(
                [sys.executable, "-m", "tpf_offboard.dashboard.server", "--port", "0",
                 "--connect", endpoint], text=True, stdout=subprocess.PIPE,
                stderr=subprocess.PIPE)
            assert dash.stdout is not None
            url = dash.stdout.readline().split()[1]
            with sync_playwright() as pw:
                browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
                try:
                    page = browser.new_page(viewport={"width": 1600, "height": 1200})
                    page.on("pageerror", lambda e: errors.append(str(e)))
                    page.goto(url)
                    page.wait_for_function("window.tpf && window.tpf.connected",
                                           timeout=120_000)
                    try:
                        page.wait_for_function(
                            "() => window.tpf.vehicles.sitl && window.tpf.vehicles.sitl.phase "
                            "=== 'follow'", timeout=180_000)  # a loaded machine slows lockstep
                    except PlaywrightTimeout:
                        assert f.companion is not None and f.sim is not None
                        raise AssertionError(
                            f"no follow phase on the page: {page.evaluate('window.tpf')}\n"
                            f"--- companion ---\n{f.companion.tail()}\n--- sim ---\n"
                            f"{f.sim.tail()}") from None
                    first = _counts(page, "sitl")
                    t0 = time.monotonic()
                    page.wait_for_timeout(3000)
                    second = _counts(page, "sitl")
                    dt = time.monotonic() - t0
                    state = page.evaluate("window.tpf")
                    ARTIFACTS.mkdir(parents=True, exist_ok=True)
                    page.screenshot(path=str(ARTIFACTS / "dashboard-sitl.png"), full_page=True)
                finally:
                    browser.close()
            r = f.finish(timeout=240)
    finally:
        if dash is not None:
            _stop(dash)
        sock.unlink(missing_ok=True)
    assert not errors, errors
    assert r.companion_rc == 0, r.companion_log[-2000:]
    assert first["path"] == 300  # the mission (300 samples), from the companion's queryable
    for trace in ("top_payload", "top_vehicle", "cross", "eta1", "mu1", "thrust", "tau3",
                  "truth"):
        assert second[trace] - first[trace] >= 10, (trace, first, second, dt)
    assert state["vehicles"]["sitl"]["alive"] is True
    assert state["vehicles"]["sitl"]["failsafe"] is None
