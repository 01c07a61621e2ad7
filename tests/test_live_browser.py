"""srb-live driven in a real headless browser (the system's chromium under Playwright).

The page loads and draws; the heading keys turn the SRB; the push button changes its
velocity; the recording downloads as a rollout file; the controller menu switches the
clip (blended, in the same recording); a second tab is told it shares the character,
and closing it mid-run leaves the server stepping. All checks read the server's state;
every wait is bounded (in simulated time where the machine's speed matters, with a
wall-clock cap).
"""

from __future__ import annotations

import io
import math
import shutil
import threading
import time
from collections.abc import Callable

import numpy as np
import pytest

pytest.importorskip("viser", reason="srb-live needs viser: pip install -e '.[live]'")
pytest.importorskip("playwright", reason="the browser test needs playwright: '.[live]'")
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
if CHROMIUM is None:
    pytest.skip(
        "no system chromium (Debian: apt-get install chromium; .ci/run installs it)",
        allow_module_level=True,
    )

from playwright.sync_api import sync_playwright  # noqa: E402

from srb_live.app import LiveApp, LiveStats  # noqa: E402

#: Wall-clock cap of any wait (s); the machine may be shared and slow.
WALL_CAP_S = 40.0
VIEWPORT = {"width": 1000, "height": 640}


def wait_for(app: LiveApp, done: Callable[[LiveStats], bool], sim_s: float) -> LiveStats:
    """Poll the server until ``done`` holds, for at most ``sim_s`` simulated seconds
    (and ``WALL_CAP_S`` of wall time); returns the last figures either way."""
    start = app.stats().time_s
    wall_end = time.monotonic() + WALL_CAP_S
    while True:
        stats = app.stats()
        if done(stats) or stats.time_s - start > sim_s or time.monotonic() > wall_end:
            return stats
        time.sleep(0.05)


@pytest.fixture(scope="module")
def app():
    live = LiveApp(port=0).start()  # 127.0.0.1, a free port
    yield live
    live.stop()


@pytest.fixture(scope="module")
def browser():
    with sync_playwright() as playwright:
        chromium = playwright.chromium.launch(executable_path=CHROMIUM, headless=True)
        yield chromium
        chromium.close()


@pytest.fixture(scope="module")
def page(app, browser):
    tab = browser.new_page(viewport=VIEWPORT, accept_downloads=True)
    tab.goto(app.url)
    tab.get_by_text("Push (P, or click the body)").wait_for(timeout=60_000)
    yield tab
    tab.close()


def test_page_loads_and_draws_the_scene(app, page):
    from PIL import Image

    page.wait_for_selector("canvas")
    assert wait_for(app, lambda s: s.clients >= 1 and s.steps > 30, sim_s=5).clients >= 1
    shot = np.asarray(Image.open(io.BytesIO(page.screenshot(timeout=60_000))).convert("RGB"))
    canvas = page.locator("canvas").first.bounding_box()
    scene = shot[: int(canvas["height"]), : int(0.6 * canvas["width"])].astype(float)
    # not blank: the terrain, the body and the sky give several distinct colours
    assert scene.std() > 10.0
    assert len(np.unique(scene.reshape(-1, 3)[::97], axis=0)) > 20


def test_heading_keys_turn_the_srb(app, page):
    start = app.stats()
    assert start.steerable
    assert start.controller == "walk_steer"
    page.mouse.click(200, 500)  # focus the scene, not an input
    for _ in range(6):
        page.keyboard.press("ArrowLeft")  # +15 degrees each
    target = 90.0  # the slider's world heading, from 0
    # the presses reach the server one by one
    stats = wait_for(app, lambda s: s.command_deg is not None and s.command_deg > 89, sim_s=5)
    assert stats.command_deg == pytest.approx(90.0)

    def turned(s: LiveStats) -> bool:
        return abs(math.remainder(s.heading_deg - target, 360.0)) < 30.0

    stats = wait_for(app, turned, sim_s=6)
    assert turned(stats), (start.heading_deg, stats.heading_deg)


def test_push_button_changes_the_velocity_on_the_server(app, page):
    # 200 N for 0.2 s to the left of the facing at the push (the character may still be
    # turning from an earlier command): 40 N s, 0.9 m/s over the SRB's mass along the
    # force, less what the contact QP takes back towards the target velocity, on top of
    # the gait's own change of velocity over the push, which at some gait phases is about
    # as large (the click lands at whatever phase the page is at): the median of five.
    # A push the character falls from restarts the episode and reports no change (the
    # velocities after it are another episode's): it is pushed again, eight times at most.
    along = []
    for _ in range(8):
        before = app.stats()
        page.get_by_role("button", name="Push (P, or click the body)").click()
        stats = wait_for(
            app,
            lambda s, last=before.push_dv_mps: s.push_dv_mps not in (None, last),
            sim_s=2,
        )
        assert stats.push_latency_ms is not None
        if stats.push_dv_mps in (None, before.push_dv_mps):
            continue  # a fall restarted the episode during the push
        dv, force = np.array(stats.push_dv_mps), np.array(stats.push_force_n)
        # to the left of the facing at the push, which lies between the facings read
        # before the click and after the push's effect (within 90 degrees of either)
        lefts = [
            np.array([-math.sin(math.radians(h)), math.cos(math.radians(h)), 0.0])
            for h in (before.heading_deg, stats.heading_deg)
        ]
        assert max(force @ left for left in lefts) > 0.0, (force, before.heading_deg)
        along.append(float(dv @ force / np.linalg.norm(force)))
        if len(along) == 5:
            break
    assert len(along) == 5, along
    assert np.median(along) > 0.2, along


def test_the_recording_downloads_as_a_rollout_file(app, page):
    from srb_env.rollout_file import load_rollout

    # The recording starts again with each episode (a fall, the time limit): wait until
    # the one in progress holds 30 steps, then pause so that it cannot restart or grow
    # during the download, which must then be exactly that recording.
    recorder = app.session.controller.env
    wait_for(app, lambda _: recorder.recorded_steps > 30, sim_s=12)
    app.settings.paused = True
    try:
        wait_for(app, lambda s, seen=[]: seen.append(s.steps) or seen.count(s.steps) > 2, 1)
        recorded = app.session.controller.env.recorded_steps
        with page.expect_download(timeout=60_000) as download:
            page.get_by_role("button", name="Download rollout (.npz)").click()
        rollout = load_rollout(download.value.path())
    finally:
        app.settings.paused = False
    assert rollout.meta["policy"] == app.stats().controller
    assert rollout.num_steps == recorded > 30
    assert np.isfinite(rollout.com_pos_m).all()


def test_controller_menu_switches_the_clip(app, page):
    before = app.stats()
    page.get_by_label("Controller").first.click()
    page.get_by_role("option", name="run", exact=True).click()
    # the blend (0.5 s of reference time) and its handover (up to a cycle of the run)
    stats = wait_for(app, lambda s: s.clip == "run", sim_s=5)
    assert stats.clip == "run"
    assert stats.controller == "run"
    assert stats.switches > before.switches  # (a fall restart also counts)
    # a blended switch (the page's default blend): the character went on in the same
    # recording, the weight rising to 1 (unless the run fell and restarted, said so)
    done, out = threading.Event(), {}

    def read() -> None:
        out["weight"] = app.session.controller.env.rollout().blend_weight
        done.set()

    app.request(read)
    assert done.wait(10.0)
    assert out["weight"].max() == 1.0 or stats.falls > before.falls


def test_second_tab_is_told_and_closing_it_keeps_the_server_running(app, browser):
    second = browser.new_page(viewport=VIEWPORT)
    second.goto(app.url)
    stats = wait_for(app, lambda s: s.clients == 2, sim_s=10)
    assert stats.clients == 2
    assert any("2 tabs" in m for m in stats.messages)
    steps = stats.steps
    second.close()  # mid-run, mid-step
    stats = wait_for(app, lambda s: s.clients == 1 and s.steps > steps + 30, sim_s=3)
    assert stats.clients == 1
    assert stats.steps > steps + 30


def test_bad_requests_get_a_message_and_the_server_goes_on(app):
    steps = app.stats().steps
    app.request(lambda: app.session.push(5000.0, 0.2, 0.0, (0, 0, 0)))
    app.request(lambda: app.session.switch("no_such_policy"))
    app.request(lambda: app.session.set_heading(float("nan")))
    app.request(lambda: app.session.set_blend(-1.0))
    app.request(lambda: app.session.set_blend(float("nan")))
    stats = wait_for(app, lambda s: s.steps > steps + 30, sim_s=2)
    text = " ".join(stats.messages)
    assert "blend -1.0 s" in text
    assert "blend nan s" in text
    assert "push force 5000" in text
    assert "no_such_policy" in text
    assert "heading nan" in text
    assert stats.steps > steps + 30
