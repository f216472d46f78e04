"""Time ``voke-align serve --demo``'s first start on an empty cache, as a new user meets it.

    MUJOCO_GL=egl .venv/bin/python tools/demo_first_start.py --out .cache/demo-first-start

Starts the demo server with an empty cache (stdout to a pipe, so the server prints one line per
stage and epoch), and measures, in seconds after the start: when http://127.0.0.1:PORT first
answers, every line the preparation prints, and when the model is ready. During the training it
opens the page in headless Chromium and saves a screenshot (``demo-first-start.png``); once the
model is ready it presses **Start live estimation**, watches the live view for ``--live-seconds``
and reads the tip error against the ground truth that the live view shows (its mean over the
last seconds), and saves ``live.png``. Writes ``timeline.md`` to ``--out`` and prints it. Needs
Debian's chromium (``/usr/bin/chromium``) and the Python package playwright.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import signal
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
LIVE_ERROR = re.compile(r"Tip error against the ground truth: mean ([0-9.]+) mm, max ([0-9.]+) mm")


class ServerLog:
    """The server's output lines, each with its time after the start (seconds)."""

    def __init__(self, process: subprocess.Popen, t0: float) -> None:
        self.lines: list[tuple[float, str]] = []
        self._t0 = t0
        self._lock = threading.Lock()
        threading.Thread(target=self._read, args=(process,), daemon=True).start()

    def _read(self, process: subprocess.Popen) -> None:
        for line in process.stdout:
            t = time.perf_counter() - self._t0
            with self._lock:
                self.lines.append((t, line.rstrip()))
            print(f"[{t:7.1f} s] {line.rstrip()}", flush=True)

    def wait_for(self, pattern: str, timeout_s: float) -> float:
        """The time of the first line matching ``pattern``; raises TimeoutError."""
        deadline = time.perf_counter() + timeout_s
        while time.perf_counter() < deadline:
            with self._lock:
                for t, line in self.lines:
                    if re.search(pattern, line):
                        return t
            time.sleep(0.2)
        raise TimeoutError(f"no server line matching {pattern!r} within {timeout_s:.0f} s")


def wait_for_page(url: str, t0: float, timeout_s: float) -> float:
    """Seconds after ``t0`` at which ``url`` first answered."""
    deadline = time.perf_counter() + timeout_s
    while time.perf_counter() < deadline:
        try:
            with urllib.request.urlopen(url, timeout=2):
                return time.perf_counter() - t0
        except OSError:
            time.sleep(0.2)
    raise TimeoutError(f"{url} did not answer within {timeout_s:.0f} s")


@contextlib.contextmanager
def browser_page(url: str):
    """A page of headless Chromium (1280 x 800) showing ``url``; closed on exit."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(
            executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS
        )
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.set_default_timeout(120_000)
        page.goto(url)
        try:
            yield page
        finally:
            browser.close()


def screenshot_training(url: str, path: Path) -> None:
    """The realign view while the model trains (the progress line shows an epoch)."""
    with browser_page(url) as page:
        page.get_by_text(re.compile(r"validation tip error [0-9.]+ mm")).first.wait_for()
        time.sleep(3)  # let the 3D view draw
        page.screenshot(path=str(path))


def watch_live_view(url: str, seconds: float, path: Path) -> tuple[float, float, str]:
    """Press Start live estimation, watch for ``seconds``; (mean, max tip error mm, its text)."""
    with browser_page(url) as page:
        page.get_by_role("button", name="Start live estimation").click()
        page.get_by_role("button", name="Back to realign").wait_for()
        time.sleep(seconds)
        text = page.get_by_text(LIVE_ERROR).first.inner_text()
        page.screenshot(path=str(path))
    match = LIVE_ERROR.search(text)
    return float(match[1]), float(match[2]), text


def timeline_markdown(page_s: float, ready_s: float, lines, live: tuple | None) -> str:
    """The measured first start as a Markdown table."""
    rows = ["| time after start | |", "| --- | --- |", f"| {page_s:.1f} s | the page answers |"]
    for t, line in lines:
        if line.startswith("demo:"):
            rows.append(f"| {t:.0f} s | {line.removeprefix('demo: ')} |")
    rows.append(f"| **{ready_s:.0f} s ({ready_s / 60:.1f} min)** | the model is ready |")
    if live is not None:
        rows.append(f"| | live view: {live[2]} |")
    return "\n".join(rows) + "\n"


def main() -> int:
    """Run one measured first start; exit status 0 when it got to the live view."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path(".cache/demo-first-start"))
    parser.add_argument("--port", type=int, default=8080)
    parser.add_argument("--live-seconds", type=float, default=12.0)
    parser.add_argument("--timeout-min", type=float, default=20.0)
    parser.add_argument("--demo-frames", type=int, help="a smaller demo dataset (a quick trial)")
    args = parser.parse_args()
    cache = args.out / "cache"
    if cache.exists() and any(cache.iterdir()):
        parser.error(f"{cache} is not empty: the first start needs an empty cache")
    args.out.mkdir(parents=True, exist_ok=True)
    url = f"http://127.0.0.1:{args.port}"
    command = [
        str(Path(sys.executable).with_name("voke-align")),
        *("serve", "--demo", "--cache", str(cache), "--port", str(args.port)),
        *(("--demo-frames", str(args.demo_frames)) if args.demo_frames else ()),
    ]
    t0 = time.perf_counter()
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    server = subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env
    )
    log = ServerLog(server, t0)
    try:
        page_s = wait_for_page(url, t0, 120)
        log.wait_for(r"^demo: epoch 2 of about", args.timeout_min * 60)
        screenshot_training(url, args.out / "demo-first-start.png")
        ready_s = log.wait_for(r"^demo: ready", args.timeout_min * 60)
        live = watch_live_view(url, args.live_seconds, args.out / "live.png")
    finally:
        server.send_signal(signal.SIGTERM)  # a background job ignores SIGINT
        server.wait(60)
    text = timeline_markdown(page_s, ready_s, log.lines, live)
    (args.out / "timeline.md").write_text(text)
    print(text, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
