"""The dashboard during a real SITL flight: ``tpf-sim`` (truth over Zenoh as a client) and
``tpf-offboard`` (the Zenoh hub) fly the short circle in lockstep; ``tpf-dashboard`` serves the
page; headless Chromium (Debian's ``chromium`` via Playwright) must show the flight's samples:
the charts grow, the large numbers change as the payload flies, the 3D view draws, no console
error. Screenshot: out/test-artifacts/dashboard-sitl.png."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from playwright.sync_api import TimeoutError as PlaywrightTimeout
from playwright.sync_api import sync_playwright

from tests.sitl_helpers import Flight
from tests.test_dashboard import (
    ARTIFACTS,
    CHROMIUM,
    CHROMIUM_ARGS,
    _counts,
    _errors_to,
    _stop,
    canvas_pixels,
    page_layout,
)

pytestmark = pytest.mark.sitl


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
        with Flight(tmp_path, "short_circle", zenoh=True, mission_overrides={"duration_s": 30},
                    companion_args=["--vehicle", "sitl", "--zenoh-listen", endpoint],
                    sim_args=["--zenoh", "--zenoh-config", str(zc), "--vehicle-name", "sitl"]
                    ) as f:
            # the dashboard and the page first (a lockstep flight cannot outrun a slow browser
            # start; the dashboard retries until the companion's session is up), then the
            # companion (it hosts the Zenoh session), then the plant once it listens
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
                    on_error, on_console = _errors_to(errors)
                    page.on("pageerror", on_error)
                    page.on("console", on_console)
                    page.goto(url)
                    page.wait_for_function("window.tpf && window.tpf.connected",
                                           timeout=120_000)
                    companion = f.start_companion()
                    companion.wait_for(r"telemetry on tpf/sitl", timeout=120)
                    f.start_sim()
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
                    # the first transverse sample on the page: the numbers have a value
                    page.wait_for_function(
                        "() => window.tpf.vehicles.sitl.numbers.cross_cm !== null",
                        timeout=120_000)
                    first = _counts(page, "sitl")
                    look_1 = page_layout(page, "sitl")
                    state_1 = page.evaluate("window.tpf")
                    t0 = time.monotonic()
                    page.wait_for_timeout(3000)
                    second = _counts(page, "sitl")
                    while (time.monotonic() - t0 < 120 and
                           min(second[k] - first[k] for k in second if k != "path") < 10):
                        page.wait_for_timeout(500)  # a loaded machine: give it time
                        second = _counts(page, "sitl")
                    dt = time.monotonic() - t0
                    look_2 = page_layout(page, "sitl")
                    pixels = canvas_pixels(page, "sitl")
                    state = page.evaluate("window.tpf")
                    ARTIFACTS.mkdir(parents=True, exist_ok=True)
                    page.screenshot(path=str(ARTIFACTS / "dashboard-sitl.png"), full_page=True)
                finally:
                    browser.close()
            r = f.finish(timeout=240)
    finally:
        if dash is not None:
            _stop(dash)
        for p in (sock, sock.with_name(sock.name + ".lock")):  # Zenoh's lock file too
            p.unlink(missing_ok=True)
    assert not errors, errors
    assert r.companion_rc == 0, r.companion_log[-2000:]
    assert first["path"] == 300  # the mission (300 samples), from the companion's queryable
    for trace in ("top_payload", "top_vehicle", "cross", "eta1", "mu1", "thrust", "tau3",
                  "truth"):
        assert second[trace] - first[trace] >= 10, (trace, first, second, dt)
    # (read while following: on a loaded machine the page may see the landing by now)
    assert state_1["vehicles"]["sitl"]["alive"] is True, state_1["vehicles"]["sitl"]
    assert state["vehicles"]["sitl"]["failsafe"] is None
    # the large numbers follow the flight: two readings seconds apart differ, and they are what
    # the page shows
    n1, n2 = look_1["numbers"], look_2["numbers"]
    assert isinstance(n1, dict) and isinstance(n2, dict)
    assert n1["phase"] == "follow" and n2["phase"] in ("follow", "lower", "land", "done")
    assert isinstance(n1["cross_cm"], float) and isinstance(n2["cross_cm"], float), (n1, n2)
    assert n1["cross_cm"] != n2["cross_cm"] and n1["speed"] != n2["speed"], (n1, n2)
    assert 0.0 <= n2["cross_cm"] < 50.0 and -0.5 < n2["speed"] < 1.5, n2
    texts = look_2["texts"]
    assert isinstance(texts, dict) and texts["cross"] == f"{n2['cross_cm']:.2f}"
    assert look_2["overlaps"] == [] and look_2["cross_axis"] == "log", look_2
    # the 3D view drew (and redrew) the path, the payload and the vehicle
    assert isinstance(look_1["draws3d"], int) and isinstance(look_2["draws3d"], int)
    assert look_2["draws3d"] > look_1["draws3d"] >= 1
    assert pixels["drawn"] > 1000 and pixels["payload"] > 10 and pixels["vehicle"] > 10, pixels
    print(f"\ndashboard (SITL): numbers {n1} -> {n2}; 3D draws {look_1['draws3d']} -> "
          f"{look_2['draws3d']}; canvas {pixels}")
