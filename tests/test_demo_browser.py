"""The demo's first start on an empty cache, in a real headless Chromium (Debian's chromium,
driven by Playwright): the page answers before the model exists, with the realign view and its
practice buttons working; "Start live estimation" says why it waits; it enables itself, with a
notification, when the model is ready.

The first start is tiny (20 rendered frame pairs, one epoch) but real. So that the page is
seen at each stage whatever the machine's speed, two preparation listeners hold the worker (at
the second rendered frame, after the first epoch) until the test has looked.
"""

from __future__ import annotations

import contextlib

with contextlib.suppress(ImportError):
    # see test_train.py: triton must be loaded before any fixture renders
    import triton  # noqa: F401

import re
import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest
from test_app_browser import CHROMIUM, CHROMIUM_ARGS, GUIDANCE, button_in_group, shot, status
from test_app_scene import _view_coordinates

pytestmark = pytest.mark.browser

WAIT_MS = 120_000
FRAMES = 20


class Hold:
    """A preparation listener that holds the worker at the first state ``when`` accepts, until
    :meth:`release` (or a timeout)."""

    def __init__(self, when) -> None:
        self.when = when
        self.reached = threading.Event()
        self._released = threading.Event()

    def __call__(self, state) -> None:
        if not self.reached.is_set() and self.when(state):
            self.reached.set()
            self._released.wait(WAIT_MS / 1000)

    def release(self) -> None:
        self._released.set()


@pytest.fixture(scope="module")
def first_start(tmp_path_factory):
    """``voke-align serve --demo`` on an empty cache: 20 frames, one epoch, any free port."""
    import argparse

    from voke_align.cli.serve import add_serve_arguments, build_app

    parser = argparse.ArgumentParser()
    add_serve_arguments(parser)
    cache = tmp_path_factory.mktemp("demo-first-start") / "cache"
    args = parser.parse_args(
        ["--demo", "--cache", str(cache), "--demo-frames", str(FRAMES), "--demo-minutes",
         "0.001", "--rate", "5", "--image-rate", "2", "--port", "0", "--backend", "torch"]
    )  # fmt: skip
    app = build_app(args)
    rendering = Hold(lambda s: s.stage == "rendering" and s.frames_done >= 2)
    trained = Hold(lambda s: s.stage == "training" and s.epochs_done >= 1)
    app.preparation.add_listener(rendering)
    app.preparation.add_listener(trained)
    app.start()
    try:
        yield SimpleNamespace(app=app, cache=cache, rendering=rendering, trained=trained)
    finally:
        rendering.release()
        trained.release()
        app.stop()


@pytest.fixture(scope="module")
def page(first_start):
    if not CHROMIUM.is_file():
        pytest.skip(f"{CHROMIUM} is missing (Debian package 'chromium'): no browser tests")
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    with sync_api.sync_playwright() as playwright:
        browser = playwright.chromium.launch(
            executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS
        )
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.set_default_timeout(WAIT_MS)
        yield page
        browser.close()


def start_button(page):
    return page.get_by_role("button", name="Start live estimation")


def wait_note(page, pattern: str):
    """The note under the start button, ``Waiting: <pattern>``."""
    return page.get_by_text(re.compile(r"^Waiting: " + pattern)).first


def test_the_page_answers_while_the_demo_dataset_renders(first_start, page, tmp_path):
    assert first_start.rendering.reached.wait(WAIT_MS / 1000)
    cache = first_start.cache
    assert not (cache / "sim-dataset").exists() and not (cache / "run").exists()
    page.goto(first_start.app.url)
    for camera in ("cam0", "cam1"):
        status(page, camera, "aligned").wait_for()  # the reference needs no model
    page.get_by_text(re.compile(r"^Preparing the demo model")).wait_for()
    wait_note(page, rf"the demo dataset is being rendered: \d+ of {FRAMES} frame pairs").wait_for()
    assert start_button(page).is_disabled()
    # the practice buttons work meanwhile
    button_in_group(page, "Move cam0", "left").click()
    status(page, "cam0", "not aligned").wait_for()
    guidance = page.get_by_text(GUIDANCE)
    assert GUIDANCE.match(guidance.inner_text()).group(2) == "right"
    button_in_group(page, "Move cam0", "right").click()
    status(page, "cam0", "aligned").wait_for()
    assert not (cache / "run").exists()
    shot(page, tmp_path, "rendering")


def test_the_3d_view_opens_framed_on_the_rig(first_start, page):
    """The tab's camera, as the browser reports it, sees the board, the robot and both
    frustums filling the view."""
    app = first_start.app
    if page.url != app.url + "/":
        page.goto(app.url)
    points = app.scene.framing_points(app.framed_camera_poses())
    deadline = time.monotonic() + WAIT_MS / 1000
    extent = 0.0
    while time.monotonic() < deadline:  # the browser reports its camera after moving it
        cameras = [client.camera for client in app.server.get_clients().values()]
        if cameras and cameras[0].image_height > 0:
            camera = cameras[0]
            uv = _view_coordinates(
                points, camera.position, camera.look_at, camera.fov, camera.aspect
            )
            extent = float(np.abs(uv).max())
            if 0.85 < extent <= 1.0:
                break
        time.sleep(0.1)
    assert 0.85 < extent <= 1.0, f"the rig reaches {extent:.2f} of the view's half-size"


def test_start_live_estimation_says_the_model_is_training(first_start, page, tmp_path):
    first_start.rendering.release()
    assert first_start.trained.reached.wait(WAIT_MS / 1000)
    if page.url != first_start.app.url + "/":
        page.goto(first_start.app.url)
    wait_note(page, r"the demo model is training: epoch 1 of about 1").wait_for()
    assert start_button(page).is_disabled()
    page.get_by_text(re.compile(r"validation tip error [0-9.]+ mm")).first.wait_for()
    assert not (first_start.cache / "run").exists()  # trained into run.partial so far
    shot(page, tmp_path, "training")


def test_start_live_estimation_enables_itself_when_the_model_is_ready(first_start, page, tmp_path):
    from playwright.sync_api import expect

    first_start.rendering.release()
    first_start.trained.release()
    if page.url != first_start.app.url + "/":
        page.goto(first_start.app.url)
    page.get_by_text("The model is ready", exact=True).wait_for()
    expect(start_button(page)).to_be_enabled(timeout=WAIT_MS)
    assert (first_start.cache / "run" / "best.pt").is_file()
    page.get_by_text(re.compile(r"^Demo model: ready: trained 1 epoch")).wait_for()
    start_button(page).click()
    page.get_by_role("button", name="Back to realign").wait_for()
    page.get_by_text("Tip error against the ground truth", exact=True).wait_for()
    assert first_start.app.mode == "live"
    shot(page, tmp_path, "live")
