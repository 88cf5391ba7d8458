"""Screenshots of every screen of the web station, laptop and phone, for a person to look at.

Run: ``python -m webstation.screens OUT_DIR [--speedup 20]``. It starts ``rover sitl``
(its own state directory, a free TCP port) and ``rover web`` on a free loopback port,
opens the page in headless Chromium (Debian's ``/usr/bin/chromium``, through
Playwright: ``pip install playwright``, no browser download) at a laptop's and a
phone's size, plans three waypoints by tapping the map, uploads them, arms, starts the
mission, and saves ``{laptop,phone}-{status,plan,driving,params,log}.png``. Everything
it started is stopped at the end, whatever happens.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import socket
import subprocess
import sys
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

__all__ = ["CHROMIUM", "VIEWPORTS", "capture", "main"]

CHROMIUM = "/usr/bin/chromium"
VIEWPORTS: dict[str, Any] = {
    "laptop": {"width": 1280, "height": 800},
    "phone": {"width": 390, "height": 844},
}
_READY_S = 60.0


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port: int = probe.getsockname()[1]
        return port


@contextlib.contextmanager
def _child(argv: list[str]) -> Iterator[subprocess.Popen[str]]:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    process = subprocess.Popen(
        argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env
    )
    try:
        assert process.stdout is not None
        for line in process.stdout:
            if line.strip() == "ready":
                break
        else:
            raise RuntimeError(f"{' '.join(argv[2:4])} ended before it was ready")
        yield process
    finally:
        process.terminate()
        try:
            process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def capture(page: Any, out: Path, name: str) -> list[Path]:
    """Every screen of an open, ready page; the files written."""
    written: list[Path] = []

    def shot(screen: str) -> None:
        path = out / f"{name}-{screen}.png"
        page.screenshot(path=str(path))
        written.append(path)

    def wait(expression: str, timeout_ms: float = 30_000) -> None:
        page.wait_for_function(expression, timeout=timeout_ms)

    page.locator("#hold-btn").click()
    wait("() => document.body.dataset.mode === 'HOLD'")
    if page.evaluate("() => document.body.dataset.armed") == "yes":
        page.locator("#arm-btn").click()
        page.locator("#confirm-ok").click()
        wait("() => document.body.dataset.armed === 'no'")
    shot("status")
    page.locator(".tab[data-tab=plan]").click()
    page.locator("#clear-btn").click()
    page.evaluate(
        "() => window.rover.map.setView(window.rover.vehicleMarker.getLatLng(), 19,"
        " {animate: false})"
    )
    box = page.locator("#map").bounding_box()
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    for dx, dy in ((70, -90), (110, 40), (-60, 90)):
        page.mouse.click(cx + dx, cy + dy)
    wait("() => window.rover.rows.length === 3")
    page.locator("#plan-list li").nth(1).locator("input[data-key=speed_mps]").fill("1.5")
    page.locator("#plan-list li").nth(1).locator("input[data-key=speed_mps]").dispatch_event(
        "change"
    )
    page.locator("#upload-btn").click()
    wait("() => /^Uploaded/.test(document.getElementById('plan-status').textContent)")
    shot("plan")
    page.locator("#arm-btn").click()
    page.locator("#confirm-ok").click()
    wait("() => document.body.dataset.armed === 'yes'")
    page.locator("#start-btn").click()
    page.locator("#confirm-ok").click()
    wait("() => document.body.dataset.missionState === 'active'")
    wait("() => document.body.dataset.missionSeq === '3'", 60_000)  # the last leg
    page.locator(".tab[data-tab=status]").click()
    shot("driving")
    wait("() => document.body.dataset.missionState === 'complete'", 90_000)
    page.locator("#hold-btn").click()
    page.locator(".tab[data-tab=params]").click()
    wait("() => Number(document.body.dataset.params) > 0", 30_000)
    page.locator("#param-search").fill("SPEED")
    shot("params")
    page.locator(".tab[data-tab=log]").click()
    shot("log")
    page.locator("#arm-btn").click()
    page.locator("#confirm-ok").click()
    wait("() => document.body.dataset.armed === 'no'")
    return written


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m webstation.screens", description=__doc__)
    parser.add_argument("out", type=Path, metavar="OUT_DIR")
    parser.add_argument("--speedup", default="20", help="the simulation's speed-up (default 20)")
    args = parser.parse_args(argv)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    from playwright.sync_api import sync_playwright

    vehicle_port, web_port = _free_port(), _free_port()
    python = sys.executable
    with (
        tempfile.TemporaryDirectory(prefix="webstation-screens-") as state,
        _child(
            [
                *(python, "-m", "rover", "sitl", "--no-default-links", "--no-web"),
                *("--state-dir", state, "--gcs", f"tcpin:127.0.0.1:{vehicle_port}"),
                *("--speedup", args.speedup),
            ]
        ),
        _child(
            [
                *(python, "-m", "rover", "web", f"tcp:127.0.0.1:{vehicle_port}"),
                *("--listen", f"127.0.0.1:{web_port}", "--web-tiles", "none"),
            ]
        ),
        sync_playwright() as p,
    ):
        browser = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        try:
            for name, viewport in VIEWPORTS.items():
                context = browser.new_context(viewport=viewport)
                try:
                    page = context.new_page()
                    page.goto(f"http://127.0.0.1:{web_port}/")
                    page.wait_for_function(
                        "() => document.body.dataset.ready === 'yes'", timeout=_READY_S * 1000
                    )
                    for path in capture(page, out, name):
                        print(path)
                finally:
                    context.close()
        finally:
            browser.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
