"""The viewer in a real browser: headless Chromium (Debian's package) driven by Playwright
replays a recorded lockstep trial. The page connects, the panel gives the trial's status and
robot count, the 3D canvas shows the robots (their mode colour) and the object (its strain
colour), the replay scrubs and plays, and a screenshot is saved once the data is in. Live, a
viewer started before any router waits, then follows two `cohesive up` trials one after the
other in one browser session.

Chromium missing is a failure, not a skip: CI installs it (``.ci/run``).
"""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from playwright.sync_api import Page, expect, sync_playwright

from cohesive.viewer.frame import Options, compose
from cohesive.viewer.playback import Playback
from cohesive.viewer.replay import Replay
from tests.runtime import free_endpoint
from tests.viewing import CHROMIUM_ARGS, TIMEOUT, WAIT_MS, chromium, record_lockstep, viewer

PAPER = "scenarios/paper.toml"
ARTIFACTS = Path(__file__).resolve().parent / "artifacts"


def canvas_pixels(page: Page) -> np.ndarray:
    """The 3D canvas as an h × w × 3 RGB array."""
    png = page.locator("canvas").first.screenshot()
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)


def greenish(pixels: np.ndarray) -> int:
    """Pixels of a lit running robot: green well above red and blue."""
    r, g, b = pixels[..., 0], pixels[..., 1], pixels[..., 2]
    return int(np.sum((g > r + 30) & (g > b + 15)))


def near(pixels: np.ndarray, colours: np.ndarray, tolerance: int = 20) -> int:
    """Pixels within ``tolerance`` per channel of any of ``colours`` (k × 3)."""
    close = np.abs(pixels[:, :, None, :] - colours[None, None].astype(int)) <= tolerance
    return int(np.sum(close.all(axis=-1).any(axis=-1)))


def final_spring_colours(recording: Path) -> np.ndarray:
    """The strain colour of each spring at the end of the recording, as the viewer draws it."""
    with Replay(recording) as replay:
        playback = Playback(replay.span, playing=False)
        playback.seek(replay.span[1])
        fleet = replay.new_fleet()
        now = replay.pump(fleet, playback)
        return compose(fleet, now, Options()).segment_colours[:, 0]


@pytest.mark.slow
def test_a_replay_in_chromium_shows_robots_object_status_and_plots(tmp_path: Path) -> None:
    executable = chromium()
    recording = tmp_path / "trial.mcap"
    steps = record_lockstep(PAPER, recording, "browser", 3.0)
    with viewer("--replay", str(recording)) as child, sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=executable, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 1000})
            page.goto(child.url)
            status = page.get_by_text("phase ", exact=False).first
            expect(page.get_by_text("4 robots")).to_be_visible(timeout=WAIT_MS)
            expect(page.get_by_text(f"step {steps} ")).to_be_visible(timeout=WAIT_MS)
            expect(status).to_contain_text("phase done", timeout=WAIT_MS)
            expect(page.get_by_text("paused at 1×")).to_be_visible(timeout=WAIT_MS)
            expect(page.get_by_text("4 running, 0 stopped, 0 fault, 0 lost")).to_be_visible()

            page.get_by_role("slider").first.focus()  # scrub to the start with the keyboard
            page.keyboard.press("Home")
            expect(page.get_by_text("step 0 ")).to_be_visible(timeout=WAIT_MS)
            page.get_by_role("button", name="Play").click()  # plays from there to the end
            expect(page.get_by_text(f"step {steps} ")).to_be_visible(timeout=WAIT_MS)
            expect(page.get_by_text("paused at 1×")).to_be_visible(timeout=WAIT_MS)
            expect(page.get_by_text("deformation D(t)")).to_be_visible()
            expect(page.get_by_text("robot forces")).to_be_visible()
            assert page.locator(".uplot").count() == 2
            for close in page.locator(".mantine-Notification-closeButton").all():
                close.click()  # the "software WebGL" notice, out of the screenshot
            expect(page.get_by_text("Software WebGL rendering detected")).to_be_hidden()

            ARTIFACTS.mkdir(exist_ok=True)
            shot = ARTIFACTS / "viewer-replay.png"
            page.screenshot(path=str(shot))
            print(f"screenshot: {shot}")
            pixels = canvas_pixels(page)
            assert greenish(pixels) > 500, "no robot (running green) drawn"
            springs = near(pixels, final_spring_colours(recording))
            assert springs > 200, "the object (springs in their strain colour) is not drawn"
        finally:
            browser.close()


def _up(endpoint: str, fleet: str, duration: float) -> int:
    """A lockstep `cohesive up` of the paper on ``endpoint``, every robot virtual (only the twin
    to start: quick); the steps it measured."""
    done = subprocess.run(
        [sys.executable, "-m", "cohesive.cli", "up", PAPER, "--clock", "lockstep", "--duration",
         str(duration), "--agents", "none", "--listen", endpoint, "--fleet", fleet, "--json"],
        capture_output=True, text=True, timeout=4 * TIMEOUT,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    steps: int = json.loads(done.stdout)["steps"]
    return steps


@pytest.mark.slow
def test_a_viewer_started_first_follows_two_trials_in_one_browser_session() -> None:
    executable = chromium()
    endpoint, fleet = free_endpoint(), "watched-twice"
    with (
        viewer("--connect", endpoint, "--fleet", fleet, "--scenario", PAPER) as child,
        sync_playwright() as playwright,
    ):
        child.wait_said("waiting for fleet")
        browser = playwright.chromium.launch(executable_path=executable, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 900, "height": 700})  # less to draw
            page.goto(child.url)
            status = page.get_by_text("phase ", exact=False).first
            waiting = f"waiting for fleet '{fleet}' on {endpoint} …"
            expect(status).to_contain_text(waiting, timeout=WAIT_MS)
            expect(status).to_contain_text("phase not heard yet")

            assert _up(endpoint, fleet, 3.0) == 100
            expect(status).to_contain_text("trial 1 · phase done · step 100 ", timeout=WAIT_MS)
            expect(page.get_by_text("4 robots")).to_be_visible()
            expect(status).to_contain_text(waiting, timeout=WAIT_MS)  # that trial's router left

            assert _up(endpoint, fleet, 1.5) == 50  # its steps count from 0 again
            expect(status).to_contain_text("trial 2 · phase done · step 50 ", timeout=WAIT_MS)
            expect(page.get_by_text("4 robots")).to_be_visible()
            assert child.process.poll() is None
            ARTIFACTS.mkdir(exist_ok=True)
            page.screenshot(path=str(ARTIFACTS / "viewer-two-trials.png"))
        finally:
            browser.close()
    said = [line for line in child.errors if "trial" in line]
    # The twin's first status the viewer hears is "ready", or "running" on a loaded machine.
    assert [line.rsplit(" ", 1)[0] for line in said] == [
        f"cohesive view: trial {number} of fleet '{fleet}': 4 robots, twin" for number in (1, 2)
    ], said
    assert {line.rsplit(" ", 1)[1] for line in said} <= {"ready", "running"}, said
