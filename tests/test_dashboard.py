"""The dashboard end to end: two synthetic vehicles publish over Zenoh (separate processes),
``tpf-dashboard`` serves the page, headless Chromium (Debian's ``chromium``, driven by
Playwright) shows it; the charts must receive samples, the 3D view (WebGL) must draw, the large
numbers must show the latest sample, the error axis is logarithmic, the top view has equal
scales, no label overlaps another, no console error. Screenshot: out/test-artifacts/."""

from __future__ import annotations

import base64
import io
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from playwright.sync_api import ConsoleMessage, Page, sync_playwright

pytestmark = pytest.mark.sitl  # real processes, sockets and a browser (no plant)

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
    for s in socks:  # and the lock file Zenoh's unix-socket listener leaves beside it
        for p in (s, s.with_name(s.name + ".lock")):
            p.unlink(missing_ok=True)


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


def _errors_to(errors: list[str]) -> tuple[object, object]:
    """Handlers that collect page errors and console errors (a failed resource load, an
    exception, console.error) into ``errors``."""
    def console(m: ConsoleMessage) -> None:
        if m.type == "error":
            errors.append(f"console: {m.text}")
    return (lambda e: errors.append(f"pageerror: {e}")), console


def canvas_pixels(page: Page, vehicle: str) -> dict[str, int]:
    """What the 3D canvas shows: pixels that are not background, distinct colours, pixels of
    the payload's blue (#1f77b4), the vehicle's red (#d62728) and the ground grid (#cccccc)."""
    # the canvas' own pixels (its WebGL context keeps its drawing buffer)
    url = page.evaluate(f"document.querySelector('#{vehicle}-3d canvas').toDataURL('image/png')")
    png = base64.b64decode(url.split(",", 1)[1])
    a = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    px = a.reshape(-1, 3)

    def near(rgb: tuple[int, int, int]) -> int:
        return int(np.sum(np.abs(px - np.array(rgb)).sum(axis=1) < 40))

    return {"drawn": int(np.sum(px.sum(axis=1) < 3 * 250)), "colours": len(np.unique(px, axis=0)),
            "payload": near((31, 119, 180)), "vehicle": near((214, 39, 40)),
            "grid": near((204, 204, 204)), "w": a.shape[1], "h": a.shape[0]}


LAYOUT_JS = """(v) => {
    const box = (el) => { if (!el) return null; const r = el.getBoundingClientRect();
        return r.width > 0 && r.height > 0 ? [r.left, r.top, r.right, r.bottom] : null; };
    const hit = (a, b) => a && b && a[0] < b[2] && b[0] < a[2] && a[1] < b[3] && b[1] < a[3];
    const out = { overlaps: [], charts: 0 };
    for (const gd of document.querySelectorAll(`#vehicle-${v} .js-plotly-plot`)) {
        out.charts += 1;
        const parts = { legend: box(gd.querySelector(".legend")),
                        title: box(gd.querySelector(".gtitle")),
                        xtitle: box(gd.querySelector(".g-xtitle")),
                        ytitle: box(gd.querySelector(".g-ytitle")),
                        plot: box(gd.querySelector(".nsewdrag")) };
        const names = Object.keys(parts);
        for (let i = 0; i < names.length; i++)
            for (let j = i + 1; j < names.length; j++)
                if (hit(parts[names[i]], parts[names[j]]))
                    out.overlaps.push(`${gd.id}: ${names[i]} / ${names[j]}`);
    }
    const top = document.getElementById(`${v}-top`)._fullLayout;
    const scale = (ax) => ax._length / (ax.range[1] - ax.range[0]);
    out.top_px_per_m = [scale(top.xaxis), scale(top.yaxis)];
    out.cross_axis = document.getElementById(`${v}-cross`)._fullLayout.yaxis.type;
    const sec = document.getElementById(`vehicle-${v}`);
    out.texts = { cross: sec.querySelector(".num.cross .value").textContent,
                  speed: sec.querySelector(".num.speed .value").textContent,
                  phase: sec.querySelector(".phase-num .value").textContent };
    out.numbers = window.tpf.vehicles[v].numbers;
    out.draws3d = window.tpfViews[v].view3d.draws;
    return out;
}"""


def page_layout(page: Page, vehicle: str) -> dict[str, object]:
    out: dict[str, object] = page.evaluate(LAYOUT_JS, vehicle)
    return out


def test_dashboard_in_headless_chromium(
    vehicles: list[subprocess.Popen[str]], dashboard: tuple[str, subprocess.Popen[str]]
) -> None:
    url, _ = dashboard
    errors: list[str] = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1600, "height": 2000})
            on_error, on_console = _errors_to(errors)
            page.on("pageerror", on_error)
            page.on("console", on_console)
            page.goto(url)
            # generous: a loaded 2-core machine is slow to start a browser and three processes
            page.wait_for_function("window.tpf && window.tpf.connected", timeout=120_000)
            page.wait_for_function(
                """() => ['alpha', 'bravo'].every(v => window.tpf.vehicles[v]
                       && window.tpf.vehicles[v].rows.state > 10
                       && window.tpf.vehicles[v].phase === 'follow')""",
                timeout=120_000)
            page.wait_for_timeout(300)
            first = {v: _counts(page, v) for v in ("alpha", "bravo")}
            t0 = time.monotonic()
            page.wait_for_timeout(2000)
            # at least 2 s, longer on a loaded machine: until every trace has grown by 15
            second = {v: _counts(page, v) for v in ("alpha", "bravo")}
            while (time.monotonic() - t0 < 120 and
                   min(second[v][k] - first[v][k] for v in second for k in second[v]
                       if k != "path") < 15):
                page.wait_for_timeout(500)
                second = {v: _counts(page, v) for v in ("alpha", "bravo")}
            dt = time.monotonic() - t0
            state = page.evaluate("window.tpf")
            spacing = {v: page.evaluate(
                """(v) => { const x = document.getElementById(`${v}-cross`).data[0].x;
                            const d = x.slice(1).map((t, i) => t - x[i]).sort((a, b) => a - b);
                            return d[Math.floor(d.length / 2)]; }""", v)
                for v in ("alpha", "bravo")}
            limits = page.evaluate(
                "document.getElementById('alpha-thrust').layout.shapes.map(s => s.y0)")
            phase_text = page.inner_text("#vehicle-alpha .phase")
            looks = {v: page_layout(page, v) for v in ("alpha", "bravo")}
            pixels = {v: canvas_pixels(page, v) for v in ("alpha", "bravo")}
            ARTIFACTS.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(ARTIFACTS / "dashboard.png"), full_page=True,
                            timeout=120_000)
        finally:
            browser.close()

    assert not errors, errors
    for v in ("alpha", "bravo"):
        a, b = first[v], second[v]
        assert a["path"] == 301 and b["path"] == 301  # the mission, from the queryable
        for trace in ("top_payload", "top_vehicle", "side_payload", "cross", "along", "eta1",
                      "mu1", "thrust", "tau3", "truth"):
            grown = b[trace] - a[trace]
            assert grown >= 15, (v, trace, a[trace], b[trace], dt)
        # the dashboard downsamples 100 Hz to 20 Hz: on the sender's clock the points of a
        # trace are >= 50 ms apart (a loaded machine only spreads them further)
        assert spacing[v] >= 0.04, (v, spacing[v])
        assert state["vehicles"][v]["alive"] is True
        assert state["vehicles"][v]["failsafe"] is None
    assert limits == [16.0]
    assert phase_text == "follow"
    for v in ("alpha", "bravo"):
        lk = looks[v]
        assert lk["charts"] == 8 and lk["overlaps"] == [], lk
        px_x, px_y = lk["top_px_per_m"]  # type: ignore[misc]
        assert abs(px_x / px_y - 1.0) < 0.01, lk  # equal scales in the top view
        assert lk["cross_axis"] == "log"
        nums = lk["numbers"]
        texts = lk["texts"]
        assert isinstance(nums, dict) and isinstance(texts, dict)
        # the synthetic payload circles at 0.4 m/s on a 1 m circle, ~0 cm off after 20 s
        assert 0.0 <= nums["cross_cm"] < 60.0 and abs(nums["speed"] - 0.4) < 0.25, nums
        assert texts["cross"] == f"{nums['cross_cm']:.2f}" and texts["phase"] == "follow"
        assert texts["speed"] == f"{nums['speed']:.3f}"
        # the 3D view drew the path, the payload, the vehicle and the grid
        p = pixels[v]
        assert lk["draws3d"] >= 1
        assert p["drawn"] > 1000 and p["colours"] > 10, p
        assert p["payload"] > 30 and p["vehicle"] > 10 and p["grid"] > 100, p
    print(f"dashboard: {second['alpha']['top_payload'] - first['alpha']['top_payload']} points "
          f"in {dt:.2f} s per trace, {state['messages']} WebSocket messages")
