"""Screenshots and a short screen recording of srb-live for docs/live.md, taken by the
system chromium under Playwright (headless, software WebGL).

    python scripts/live_media.py --out docs/img [--frames 24] [--blend-only]

Writes live_walk_steer.png (turning on flat ground), live_heightfield.png (the run on
the height field, after a push), live_recording.gif (the steered walk turning left,
pushed from the side, one screenshot every simulated 0.25 s) and live_blend.png
(walk_steer blending into run_steer, mid-blend; ``--blend-only`` writes just this one).
"""

from __future__ import annotations

import argparse
import io
import shutil
import sys
import time
from pathlib import Path

import imageio.v2 as imageio
import numpy as np
from PIL import Image

from srb_live.app import STATUS_PERIOD_S, LiveApp

VIEWPORT = {"width": 1100, "height": 680}
#: Simulated seconds between the recording's frames.
FRAME_STEP_S = 0.25


def wait_sim(app: LiveApp, seconds: float, wall_cap_s: float = 60.0) -> None:
    """Wait until ``seconds`` of simulated time have passed (at most ``wall_cap_s``)."""
    start, end = app.stats().time_s, time.monotonic() + wall_cap_s
    while app.stats().time_s - start < seconds and time.monotonic() < end:
        time.sleep(0.02)


def shot(page) -> np.ndarray:
    """The page as an (H, W, 3) image."""
    return np.asarray(Image.open(io.BytesIO(page.screenshot(timeout=120_000))).convert("RGB"))


def record(app: LiveApp, page, frames: int) -> list[np.ndarray]:
    """Frames of the walk turning left then pushed; the simulation is paused while each
    screenshot is taken, so the frames are evenly spaced in simulated time."""
    images = []
    for i in range(frames):
        if i == 2:
            for _ in range(4):
                page.keyboard.press("ArrowLeft")
        if i == frames // 2:
            page.get_by_role("button", name="Push (P, or click the body)").click()
        app.settings.paused = False
        wait_sim(app, FRAME_STEP_S)
        app.settings.paused = True
        time.sleep(0.3)  # the last updates reach the tab
        images.append(shot(page))
    app.settings.paused = False
    return images


def blend_shot(app: LiveApp, page) -> np.ndarray:
    """The page mid-blend: walk_steer into run_steer over 1 s, paused at about half."""
    app.set_blend(1.0)
    time.sleep(0.2)  # the control's update reaches the simulation thread first
    app.switch("run_steer")
    end = time.monotonic() + 60.0
    while (app.session.blend_weight or 0.0) < 0.4 and time.monotonic() < end:
        time.sleep(0.01)
    app.settings.paused = True
    time.sleep(4 * STATUS_PERIOD_S)  # the status and plots reach the tab
    image = shot(page)
    app.settings.paused = False
    return image


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("docs/img"))
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--blend-only", action="store_true", help="only live_blend.png")
    args = parser.parse_args()
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        print("live_media: no system chromium (apt-get install chromium)", file=sys.stderr)
        return 2
    from playwright.sync_api import sync_playwright

    args.out.mkdir(parents=True, exist_ok=True)
    app = LiveApp(port=0).start()
    try:
        with sync_playwright() as playwright:
            browser = playwright.chromium.launch(executable_path=chromium, headless=True)
            page = browser.new_page(viewport=VIEWPORT)
            page.goto(app.url)
            page.get_by_text("Push (P, or click the body)").wait_for(timeout=120_000)
            page.mouse.click(300, 600)
            wait_sim(app, 2.0)
            imageio.imwrite(args.out / "live_blend.png", blend_shot(app, page))
            if args.blend_only:
                return 0
            app.set_blend(0.0)
            time.sleep(0.2)
            app.switch("walk_steer")  # a hard switch: the recording starts from its clip
            wait_sim(app, 1.0)
            frames = record(app, page, args.frames)
            small = [f[::2, ::2] for f in frames]
            imageio.mimsave(
                args.out / "live_recording.gif", small, duration=FRAME_STEP_S * 1000, loop=0
            )
            imageio.imwrite(args.out / "live_walk_steer.png", frames[-1])
            app.switch("run")
            app.set_terrain("heightfield")
            wait_sim(app, 2.0)
            page.get_by_role("button", name="Push (P, or click the body)").click()
            wait_sim(app, 0.15)
            app.settings.paused = True
            time.sleep(0.5)
            imageio.imwrite(args.out / "live_heightfield.png", shot(page))
            browser.close()
    finally:
        app.stop()
    print(
        f"wrote {args.out}/live_blend.png, live_walk_steer.png, live_heightfield.png, "
        "live_recording.gif"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
