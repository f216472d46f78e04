"""The web app in a real headless Chromium (Debian's chromium, driven by Playwright).

One app, started as ``make demo`` starts it (``voke-align serve --demo``, with a tiny first
start), serves the simulated rig: rendered, tags detected, poses measured and compared for real,
a reference saved on first start and a model trained in the background on first start (here
waited for; tests/test_demo_browser.py follows the page while it trains). The tests click
through it as an operator would; each saves a screenshot in its temporary folder.
"""

from __future__ import annotations

import contextlib

with contextlib.suppress(ImportError):
    # see test_train.py: triton must be loaded before any fixture renders
    import triton  # noqa: F401

import re
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.browser

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-gpu-sandbox",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
WAIT_MS = 60_000


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """``voke-align serve --demo`` as ``make demo`` runs it, with a first start made tiny: 20
    simulated frames and one epoch (the live view only has to show key points and a rate, not
    good ones), the cameras at 5 Hz, any free port."""
    import argparse

    from voke_align.cli.serve import add_serve_arguments, build_app

    parser = argparse.ArgumentParser()
    add_serve_arguments(parser)
    cache = tmp_path_factory.mktemp("app-browser-demo")
    args = parser.parse_args(
        ["--demo", "--cache", str(cache), "--demo-frames", "20", "--demo-minutes", "0.001",
         "--rate", "5", "--image-rate", "2", "--port", "0", "--backend", "torch"]
    )  # fmt: skip
    app = build_app(args).start()
    assert (cache / "reference.yaml").is_file()
    assert app.preparation.wait(WAIT_MS / 1000 * 5) and app.preparation.state.ready
    assert (cache / "run" / "best.pt").is_file()
    yield app
    app.stop()


@pytest.fixture(scope="module")
def browser():
    if not CHROMIUM.is_file():
        pytest.skip(f"{CHROMIUM} is missing (Debian package 'chromium'): no browser tests")
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    with sync_api.sync_playwright() as playwright:
        browser = playwright.chromium.launch(
            executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS
        )
        yield browser
        browser.close()


@pytest.fixture(scope="module")
def page(browser, served):
    page = browser.new_page(viewport={"width": 1024, "height": 700})
    page.set_default_timeout(WAIT_MS)
    page.goto(served.url)
    yield page
    page.close()


def shot(page, tmp_path: Path, name: str) -> Path:
    path = tmp_path / f"{name}.png"
    page.screenshot(path=str(path))
    assert path.stat().st_size > 10_000
    return path


def status(page, camera: str, state: str):
    """The camera's status line, e.g. ``cam0: not aligned`` (exact text)."""
    return page.get_by_text(f"{camera}: {state}", exact=True)


def button_in_group(page, group_label: str, option: str):
    """The ``option`` button of the button group labelled ``group_label``."""
    label = page.get_by_text(group_label, exact=True)
    row = page.locator("div").filter(has=label).filter(has=page.get_by_role("button", name=option))
    return row.last.get_by_role("button", name=option, exact=True)


GUIDANCE = re.compile(r"^Move ([0-9.]+) mm (right|left|up|down|forward|back)\.$")


def test_page_loads_with_both_cameras_status_panels(page, tmp_path):
    for camera in ("cam0", "cam1"):
        page.get_by_text(f"Camera {camera}", exact=True).wait_for()
        status(page, camera, "aligned").wait_for()
    page.get_by_role("button", name="Save reference").wait_for()
    page.get_by_role("button", name="Start live estimation").wait_for()
    shot(page, tmp_path, "loaded")


def test_nudging_a_camera_away_turns_it_not_aligned_with_guidance(page, served, tmp_path):
    status(page, "cam0", "aligned").wait_for()
    button_in_group(page, "Move cam0", "left").click()
    status(page, "cam0", "not aligned").wait_for()
    guidance = page.get_by_text(GUIDANCE)
    guidance.wait_for()
    assert GUIDANCE.match(guidance.inner_text()).group(2) == "right"
    assert page.get_by_role("button", name="Start live estimation").is_disabled()
    shot(page, tmp_path, "nudged")


def test_following_the_guidance_turns_it_aligned_again(page, served, tmp_path):
    if served.monitor.statuses()["cam0"].state == "aligned":  # run on its own: move it first
        button_in_group(page, "Move cam0", "up").click()
        status(page, "cam0", "not aligned").wait_for()
    guidance = page.get_by_text(GUIDANCE)
    guidance.wait_for()
    amount, direction = GUIDANCE.match(guidance.inner_text()).groups()
    assert float(amount) == pytest.approx(2.0, abs=0.3)  # the practice step is 2 mm
    button_in_group(page, "Move cam0", direction).click()
    status(page, "cam0", "aligned").wait_for()
    status(page, "cam1", "aligned").wait_for()
    shot(page, tmp_path, "realigned")


def test_saving_a_reference_writes_the_file_and_keeps_a_backup(page, served, tmp_path):
    path = served.reference_path
    before = path.read_text()
    backups = set(path.parent.glob("reference.*.bak.yaml"))
    time.sleep(1.1)  # the new reference's time stamp differs from the old one's
    page.get_by_role("button", name="Save reference").click()
    page.get_by_text("Save the current camera poses as the reference?").wait_for()
    shot(page, tmp_path, "confirm")
    page.get_by_role("button", name="Save", exact=True).click()
    page.get_by_text(re.compile(r"^Saved the reference to ")).wait_for()
    after = path.read_text()
    assert after != before and "voke-reference/1" in after
    new_backups = set(path.parent.glob("reference.*.bak.yaml")) - backups
    assert len(new_backups) == 1 and new_backups.pop().read_text() == before
    shot(page, tmp_path, "saved")


def test_start_live_estimation_shows_key_points_and_a_frame_rate(page, served, tmp_path):
    for camera in ("cam0", "cam1"):
        status(page, camera, "aligned").wait_for()
    start = page.get_by_role("button", name="Start live estimation")
    deadline = time.monotonic() + WAIT_MS / 1000
    while start.is_disabled() and time.monotonic() < deadline:
        time.sleep(0.1)
    start.click()
    page.get_by_role("button", name="Back to realign").wait_for()
    rates = page.get_by_text(re.compile(r"[0-9.]+ fps"))
    deadline = time.monotonic() + WAIT_MS / 1000
    fps = 0.0
    while fps <= 0 and time.monotonic() < deadline:
        fps = float(re.search(r"([0-9.]+) fps", rates.first.inner_text()).group(1))
        time.sleep(0.2)
    assert fps > 0
    assert served.mode == "live" and served.sink.drawn > 0
    assert served.scene.estimate_points.visible
    assert served.scene.estimate_points.points.shape == (3, 3)  # p1, p2, p3
    page.get_by_text("cam0: image and mask", exact=True).wait_for()
    shot(page, tmp_path, "live")


def test_the_live_view_warns_when_a_camera_drifts(page, served, tmp_path):
    import numpy as np

    if served.mode != "live":
        served.start_live(override=True)
    page.get_by_text(re.compile("every camera is on its saved pose")).wait_for()
    served.nudge("cam1", np.array([0.004, 0.0, 0.0]), np.zeros(3))  # 4 mm right
    try:
        page.get_by_text(re.compile(r"cam1 has drifted")).wait_for()
        shot(page, tmp_path, "drifted")
    finally:
        served.nudge("cam1", np.array([-0.004, 0.0, 0.0]), np.zeros(3))
    page.get_by_text(re.compile("every camera is on its saved pose")).wait_for()


def test_a_second_tab_sees_the_same_app_and_can_go_back(page, browser, served, tmp_path):
    if served.mode != "live":
        served.start_live(override=True)
    second = browser.new_page(viewport={"width": 800, "height": 600})
    try:
        second.set_default_timeout(WAIT_MS)
        second.goto(served.url)
        second.get_by_role("button", name="Back to realign").click()
        second.get_by_role("button", name="Save reference").wait_for()
        assert served.mode == "realign"
        shot(second, tmp_path, "second-tab")
        page.bring_to_front()  # a tab in the background renders rarely
        status(page, "cam0", "aligned").wait_for()  # the first tab follows
    finally:
        second.close()


def test_serve_live_opens_in_the_live_view(served):
    """``voke-align serve --demo --live`` (the demo's files are prepared by now): no browser."""
    import argparse

    from voke_align.cli.serve import add_serve_arguments, build_app

    parser = argparse.ArgumentParser()
    add_serve_arguments(parser)
    cache = served.reference_path.parent
    args = parser.parse_args(
        ["--demo", "--cache", str(cache), "--live", "--rate", "5", "--port", "0", "--backend",
         "torch"]
    )  # fmt: skip
    app = build_app(args).start()
    try:
        assert app.url != served.url
        deadline = time.monotonic() + WAIT_MS / 1000  # live once the cached model has loaded
        while app.mode != "live" and time.monotonic() < deadline:
            time.sleep(0.1)
        assert app.mode == "live"
        assert app.pipeline.wait_for_estimates(2, timeout=WAIT_MS / 1000)
        assert app.pipeline.stats().estimates >= 2 and not app.pipeline.errors
    finally:
        app.stop()
