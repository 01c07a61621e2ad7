"""srb-live's rates with one headless tab: full-body and SRB-only frames/s with the
simulation at real time, click-to-effect latency of a push, the server's CPU.

    python benchmarks/live_rate.py [--seconds 10] [--clicks 10] [--json out.json]

The server runs in this process (its CPU is this process's CPU time over wall time; the
browser and Playwright's driver are other processes); the tab is the system chromium
under Playwright. Baseline, measured in the same run: the same server with no tab. The
latency is from just before Playwright clicks the push button to the end of the first
simulation step the push acts in, its scene update sent (both on this process's clock).
Targets (issue 16): 30 full-body frames/s at real time, 60 SRB frames/s, latency under
100 ms, CPU under one core.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import time
from pathlib import Path

from srb_live.app import LiveApp

#: Counts the tab's own frames over 2 s (requestAnimationFrame).
_BROWSER_FPS_JS = """() => new Promise(done => {
  let n = 0; const t0 = performance.now();
  const tick = () => { n++; if (performance.now() - t0 < 2000) requestAnimationFrame(tick);
                       else done(n / ((performance.now() - t0) / 1000)); };
  requestAnimationFrame(tick);
})"""


def measure(app: LiveApp, seconds: float, full_body: bool) -> dict[str, float]:
    """Rates over ``seconds`` of wall time with the full body on or off."""
    app.settings.full_body = full_body
    time.sleep(1.5)  # let the rate windows fill with this setting
    cpu0, wall0, sim0 = time.process_time(), time.perf_counter(), app.stats().time_s
    srb, body = [], []
    while time.perf_counter() - wall0 < seconds:
        time.sleep(0.5)
        stats = app.stats()
        srb.append(stats.srb_fps)
        body.append(stats.body_fps)
    wall = time.perf_counter() - wall0
    sim_s = app.stats().time_s - sim0
    cpu_s = time.process_time() - cpu0
    return {
        # the server's compute per simulated second: what real time needs of a free core
        "server_cpu_s_per_sim_s": cpu_s / max(sim_s, 1e-9),
        "srb_fps": statistics.mean(srb),
        "body_fps": statistics.mean(body) if full_body else 0.0,
        "realtime_factor": sim_s / wall,
        "server_cpu_cores": cpu_s / wall,
    }


#: Notes the wall-clock time (ms since the epoch) of each click the page receives.
_CLICK_CLOCK_JS = """() => { window.__clicks = [];
  document.addEventListener('click',
    e => window.__clicks.push(performance.timeOrigin + e.timeStamp), true); }"""


def click_latency(app: LiveApp, page, clicks: int) -> dict[str, list[float]]:
    """Milliseconds to the end of the push's first drawn step: from the browser's click
    event (its own timestamp, wall clock) and from the moment Playwright was asked to
    click (which includes Playwright's actionability checks in a slow tab)."""
    button = page.get_by_role("button", name="Push (P, or click the body)")
    page.evaluate(_CLICK_CLOCK_JS)
    out: dict[str, list[float]] = {"from_click_event": [], "from_click_request": []}
    for i in range(clicks):
        before = app.stats().push_effect_s
        asked = time.perf_counter()
        button.click(force=True)
        end = time.monotonic() + 10.0
        while app.stats().push_effect_s == before and time.monotonic() < end:
            time.sleep(0.002)
        stats = app.stats()
        if stats.push_effect_s != before:
            out["from_click_request"].append(1000.0 * (stats.push_effect_s - asked))
            event_ms = page.evaluate(f"() => window.__clicks[{i}]")
            out["from_click_event"].append(1000.0 * stats.push_effect_epoch_s - event_ms)
        time.sleep(0.6)
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="per measurement (10)")
    parser.add_argument("--clicks", type=int, default=10, help="push clicks timed (10)")
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args()
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        print("live_rate: no system chromium (apt-get install chromium)", file=sys.stderr)
        return 2
    from playwright.sync_api import sync_playwright

    app = LiveApp(port=0).start()
    figures: dict[str, object] = {"load_average": os.getloadavg(), "cpus": os.cpu_count()}
    try:
        figures["no_tab_full_body"] = measure(app, args.seconds, True)
        with sync_playwright() as playwright:
            browser = playwright.chromium.launch(executable_path=chromium, headless=True)
            page = browser.new_page(viewport={"width": 1000, "height": 640})
            page.goto(app.url)
            page.get_by_text("Push (P, or click the body)").wait_for(timeout=120_000)
            figures["tab_full_body"] = measure(app, args.seconds, True)
            figures["browser_fps_full_body"] = page.evaluate(_BROWSER_FPS_JS)
            figures["tab_srb_only"] = measure(app, args.seconds, False)
            figures["browser_fps_srb_only"] = page.evaluate(_BROWSER_FPS_JS)
            app.settings.full_body = True
            latency = click_latency(app, page, args.clicks)
            browser.close()
    finally:
        app.stop()
    figures["click_to_effect_ms"] = {
        name: {"median": statistics.median(v), "max": max(v), "clicks": len(v)}
        for name, v in latency.items()
        if v
    }
    base, tab = figures["no_tab_full_body"], figures["tab_full_body"]
    figures["tab_over_no_tab_body_fps"] = tab["body_fps"] / max(base["body_fps"], 1e-9)
    text = json.dumps(figures, indent=1)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
