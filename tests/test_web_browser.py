"""``rover web`` in a real browser: headless Chromium (Debian's), driven by Playwright.

One ``rover sitl --speedup 10`` and one ``rover web`` serve the whole module; each test
opens its own page (laptop or phone viewport) and waits on the page's own state (the
``data-`` attributes of ``<body>`` and ``window.rover``), never on a fixed sleep. Every
page fails its test on a JavaScript error or a console error. Screenshots of each
screen go to ``$WEB_SCREENSHOTS`` (default: the test's tmp dir) for a person to look at.

Chromium is Debian's package at /usr/bin/chromium (Playwright's own browser download
cannot reach its servers here); the module is skipped, saying so, when it is absent.
"""

from __future__ import annotations

import contextlib
import os
import re
import subprocess
import sys
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from sitl_process import Child, free_port, running_sitl

from autopilot.mission import MavCmd, Mission, MissionItem, home_item
from autopilot.mission_files import format_plan

CHROMIUM = Path("/usr/bin/chromium")
pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        not CHROMIUM.exists(), reason="no /usr/bin/chromium (apt-get install -y chromium)"
    ),
]
playwright_sync = pytest.importorskip("playwright.sync_api", reason="pip install playwright")

LAPTOP = {"width": 1280, "height": 800}
PHONE = {"width": 390, "height": 844}
READY_MS = 15_000
MISSION_MS = 90_000


@contextlib.contextmanager
def running_web(*args: str) -> Iterator[Child]:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    process = subprocess.Popen(
        [sys.executable, "-m", "rover", "web", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        text=True,
        bufsize=1,
        env=env,
    )
    child = Child(process, "rover web")
    try:
        child.expect(r"^ready$", 30)
        yield child
    finally:
        child.stop()


@pytest.fixture(scope="module")
def vehicle_port(tmp_path_factory: pytest.TempPathFactory) -> Iterator[int]:
    port = free_port(kind=1)  # SOCK_STREAM
    state = tmp_path_factory.mktemp("web-sitl")
    with running_sitl(state, "--gcs", f"tcpin:127.0.0.1:{port}", "--speedup", "20"):
        yield port


@pytest.fixture(scope="module")
def web_url(vehicle_port: int) -> Iterator[str]:
    port = free_port(kind=1)
    with running_web(
        f"tcp:127.0.0.1:{vehicle_port}", "--listen", f"127.0.0.1:{port}", "--web-tiles", "none"
    ):
        yield f"http://127.0.0.1:{port}/"


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    with playwright_sync.sync_playwright() as p:
        chromium = p.chromium.launch(executable_path=str(CHROMIUM), args=["--no-sandbox"])
        try:
            yield chromium
        finally:
            chromium.close()


@pytest.fixture(scope="module")
def shots(tmp_path_factory: pytest.TempPathFactory) -> Path:
    where = os.environ.get("WEB_SCREENSHOTS")
    out = Path(where) if where else tmp_path_factory.mktemp("web-screens")
    out.mkdir(parents=True, exist_ok=True)
    return out


class Page:
    """A page with its console watched: errors fail the test at the end."""

    def __init__(self, browser: Any, url: str, viewport: dict[str, int]) -> None:
        self.context = browser.new_context(
            viewport=viewport, has_touch=viewport is PHONE, is_mobile=viewport is PHONE
        )
        self.page = self.context.new_page()
        self.errors: list[str] = []
        self.page.on(
            "console",
            lambda m: (
                self.errors.append(f"console {m.type}: {m.text}") if m.type == "error" else None
            ),
        )
        self.page.on("pageerror", lambda e: self.errors.append(f"page error: {e}"))
        self.page.goto(url)
        self.wait("() => document.body.dataset.ready === 'yes'", READY_MS)

    def wait(self, expression: str, timeout_ms: float = 10_000, arg: Any = None) -> Any:
        return self.page.wait_for_function(expression, arg=arg, timeout=timeout_ms)

    def close(self) -> None:
        self.context.close()


@pytest.fixture
def open_page(browser: Any, web_url: str) -> Iterator[Any]:
    pages: list[Page] = []

    def opener(viewport: dict[str, int] = LAPTOP) -> Page:
        page = Page(browser, web_url, viewport)
        pages.append(page)
        return page

    yield opener
    errors = [e for page in pages for e in page.errors]
    for page in pages:
        page.close()
    assert not errors, errors


def plan_status(page: Page, pattern: str) -> None:
    """Wait until the Plan tab's status line matches ``pattern`` (a JS regex)."""
    page.wait(f"() => /{pattern}/.test(document.getElementById('plan-status').textContent)")


def confirm(page: Page) -> None:
    page.page.locator("#confirm-ok").click()


def reset_vehicle(page: Page) -> None:
    """HOLD and disarmed, whatever an earlier test left."""
    page.page.locator("#hold-btn").click()
    page.wait("() => document.body.dataset.mode === 'HOLD'")
    if page.page.evaluate("() => document.body.dataset.armed") == "yes":
        page.page.locator("#arm-btn").click()
        confirm(page)
        page.wait("() => document.body.dataset.armed === 'no'")


def tap_map(page: Page, offsets: list[tuple[int, int]], *, at_rover: bool = False) -> None:
    """Tap the map at each (dx, dy) pixels from its centre: a touch on a phone's page, a
    click on a laptop's. ``at_rover``: first centre on the rover at zoom 19 (about
    0.23 m a pixel: 70 px is 16 m)."""
    p = page.page
    if at_rover:
        p.evaluate(
            "() => window.rover.map.setView(window.rover.vehicleMarker.getLatLng(), 19,"
            " {animate: false})"
        )
    box = p.locator("#map").bounding_box()
    assert box is not None
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    for dx, dy in offsets:
        if p.viewport_size == PHONE:
            p.touchscreen.tap(cx + dx, cy + dy)
        else:
            p.mouse.click(cx + dx, cy + dy)


SQUARE = [(70, -70), (70, 70), (-70, 70)]  # three waypoints, legs of about 16 m


def fly_mission(page: Page, shots: Path, name: str) -> None:
    """Three waypoints tapped on the map, uploaded, armed, started, seen complete."""
    reset_vehicle(page)
    p = page.page
    p.locator(".tab[data-tab=plan]").click()
    p.locator("#clear-btn").click()
    tap_map(page, SQUARE, at_rover=True)
    page.wait("() => window.rover.rows.length === 3")
    assert p.locator("#plan-list li").count() == 3
    p.locator("#upload-btn").click()
    plan_status(page, "^Uploaded 3 items")
    p.screenshot(path=str(shots / f"{name}-plan.png"))
    p.locator("#arm-btn").click()
    confirm(page)
    page.wait("() => document.body.dataset.armed === 'yes'")
    p.locator("#start-btn").click()
    confirm(page)
    page.wait("() => document.body.dataset.missionState === 'active'")
    page.wait(
        "() => document.body.dataset.missionState === 'complete'"
        " && document.body.dataset.missionSeq === '3'",
        MISSION_MS,
    )
    p.locator(".tab[data-tab=status]").click()
    # Hidden while the Plan tab was shown, the Status tab shows the latest state at once.
    assert p.locator("#st-mission").inner_text().startswith("complete")
    p.screenshot(path=str(shots / f"{name}-status.png"))
    p.locator(".tab[data-tab=log]").click()
    assert "Mission Complete" in p.locator("#log-list").inner_text()
    p.screenshot(path=str(shots / f"{name}-log.png"))


def test_mission_by_taps_laptop(open_page: Any, shots: Path) -> None:
    page = open_page(LAPTOP)
    fly_mission(page, shots, "laptop")
    p = page.page
    p.locator("#mode-select").select_option(label="MANUAL")  # the mode list
    page.wait("() => document.body.dataset.mode === 'MANUAL'")
    p.locator("#goto-btn").click()  # go here: a tap on the map, confirmed, is GUIDED
    tap_map(page, [(60, 0)])
    confirm(page)
    page.wait("() => document.body.dataset.mode === 'GUIDED'")
    page.wait("() => window.rover.state.speed_mps > 0.2")  # and it drives there
    reset_vehicle(page)


def test_mission_by_taps_phone(open_page: Any, shots: Path) -> None:
    page = open_page(PHONE)
    fly_mission(page, shots, "phone")
    reset_vehicle(page)


def test_station_embedded_in_rover_sitl(
    browser: Any, shots: Path, tmp_path_factory: pytest.TempPathFactory
) -> None:
    """The station ``rover sitl`` serves itself (``--web`` on a free port, the grid only):
    the page sees the vehicle, flies a tapped mission to its end, asks for no tile and
    logs no console error."""
    state = tmp_path_factory.mktemp("web-embedded")
    gcs = f"tcpin:127.0.0.1:{free_port(kind=1)}"  # a link it must have; nobody on it
    args = ("--gcs", gcs, "--web", "127.0.0.1:0", "--web-tiles", "none", "--speedup", "20")
    with running_sitl(state, *args) as sitl:
        found = [re.search(r"^\s*web:\s+(http://\S+)", line) for line in sitl.lines]
        urls = [m.group(1) for m in found if m]
        assert len(urls) == 1, sitl.lines
        page = Page(browser, urls[0], LAPTOP)
        try:
            page.wait("() => !!window.rover.vehicleMarker")
            assert page.page.evaluate("() => document.body.dataset.tiles") == "none"
            fly_mission(page, shots, "embedded")
            reset_vehicle(page)
            asked = page.page.evaluate(
                "() => performance.getEntriesByType('resource').map((e) => e.name)"
            )
            assert asked and all(url.startswith(urls[0]) for url in asked), asked  # no tiles
            assert not page.errors, page.errors
        finally:
            page.close()


MSG = "document.querySelector('.param[data-name=WP_SPEED] .msg').textContent"


def test_parameter_edited_and_read_back(open_page: Any, shots: Path) -> None:
    page = open_page(LAPTOP)
    p = page.page
    p.locator(".tab[data-tab=params]").click()
    page.wait("() => Number(document.body.dataset.params) > 100", 20_000)
    p.locator("#param-search").fill("WP_SPEED")
    row = p.locator(".param[data-name=WP_SPEED]")
    assert "m/s" in row.inner_text()  # the project's metadata: units, range, description
    row.locator("input").fill("1.7")
    row.locator("button", has_text="Set").click()
    page.wait(f"() => /set to 1.7$/.test({MSG})")
    row.locator("input").fill("0")
    row.locator("button", has_text="Read").click()
    page.wait(f"() => /read 1.7$/.test({MSG})")
    assert row.locator("input").input_value() == "1.7"
    row.locator("input").fill("1000")
    row.locator("button", has_text="Set").click()
    page.wait(
        "() => document.querySelector('.param[data-name=WP_SPEED] .msg').classList.contains('bad')"
    )
    assert "kept 1.7" in row.locator(".msg").inner_text()
    assert "out of range" in row.locator(".msg").inner_text()  # the vehicle's own reason
    p.screenshot(path=str(shots / "laptop-params.png"))


def test_plan_file_opened_and_uploaded(open_page: Any, shots: Path, tmp_path: Path) -> None:
    page = open_page(PHONE)
    home = page.page.evaluate("() => window.rover.state.home")
    lat, lon = home["lat"], home["lon"]
    mission = Mission.from_items(
        [
            home_item(lat, lon, home["alt_m"]),
            MissionItem(command=MavCmd.NAV_WAYPOINT, x=lat + 0.0002, y=lon),
            MissionItem(command=MavCmd.NAV_WAYPOINT, x=lat + 0.0002, y=lon + 0.0002, param1=2),
            MissionItem(command=MavCmd.NAV_RETURN_TO_LAUNCH),
        ]
    )
    plan = tmp_path / "square.plan"
    plan.write_text(format_plan(mission))
    p = page.page
    p.locator(".tab[data-tab=plan]").click()
    p.locator("#open-file").set_input_files(str(plan))
    # Not rows.length: the vehicle's own mission (3 rows) may be shown first.
    plan_status(page, "^Opened square.plan: 3 rows")
    p.locator("#upload-btn").click()
    plan_status(page, "^Uploaded 3 items")
    p.locator("#clear-btn").click()
    p.locator("#download-btn").click()
    plan_status(page, "^Downloaded 3 rows")
    rows = p.evaluate("() => window.rover.rows")
    assert [r["kind"] for r in rows] == ["waypoint", "waypoint", "rtl"]
    assert rows[1]["hold_s"] == 2
    p.screenshot(path=str(shots / "phone-plan-file.png"))
    # A fence (an inclusion polygon round the rover) and a rally point, tapped and sent.
    p.locator("#plan-kind .btn[data-plan='1']").click()
    p.locator("#clear-btn").click()
    tap_map(page, [(0, -120), (120, 100), (-120, 100)])
    page.wait("() => window.rover.fence.length === 3")
    p.locator("#upload-btn").click()
    plan_status(page, "^Uploaded 3 items \\(fence\\)")
    p.locator("#plan-kind .btn[data-plan='2']").click()
    p.locator("#clear-btn").click()
    tap_map(page, [(40, 40)])
    page.wait("() => window.rover.rally.length === 1")
    p.locator("#upload-btn").click()
    plan_status(page, "^Uploaded 1 item \\(rally\\)")
    p.screenshot(path=str(shots / "phone-fence-rally.png"))
    p.locator("#plan-kind .btn[data-plan='1']").click()
    p.locator("#clear-btn").click()
    p.locator("#download-btn").click()
    plan_status(page, "^Downloaded 3 rows")
    assert [r["kind"] for r in p.evaluate("() => window.rover.fence")] == ["vertex"] * 3
    p.locator("#clear-btn").click()  # no fence left for the tests after this one
    p.locator("#upload-btn").click()
    plan_status(page, "^Uploaded 0 items \\(fence\\)")


def test_log_downloaded(open_page: Any, shots: Path, tmp_path: Path) -> None:
    """The vehicle's logs listed over MAVLink's log protocol, and the smallest one
    downloaded through the page: what the browser saves is a telemetry log of the run."""
    page = open_page(LAPTOP)
    reset_vehicle(page)  # logs are served disarmed
    p = page.page
    p.locator(".tab[data-tab=logs]").click()
    page.wait("() => Number(document.body.dataset.logs) >= 2", 20_000)
    rows = p.locator("#logs-table tr")
    smallest = min(
        range(rows.count()),
        key=lambda i: _bytes(rows.nth(i).locator("td.size").inner_text()),
    )
    with p.expect_download(timeout=60_000) as download:
        rows.nth(smallest).locator("button").click()
    saved = tmp_path / download.value.suggested_filename
    download.value.save_as(saved)
    page.wait("() => /^Downloaded log/.test(document.getElementById('logs-status').textContent)")
    data = saved.read_bytes()
    assert len(data) > 1000
    p.screenshot(path=str(shots / "laptop-logs.png"))


def _bytes(text: str) -> float:
    number, unit = text.split()
    return float(number) * {"B": 1, "kB": 1024, "MB": 1048576}[unit]


def test_wrong_token_refused_and_server_lost(browser: Any, vehicle_port: int) -> None:
    """Off loopback: a wrong token is refused, the right one becomes an HttpOnly
    SameSite cookie; then the server goes away (the page says so) and comes back (the
    page reconnects by itself)."""
    port = free_port(kind=1)
    token = "correct-horse-battery"
    args = [f"tcp:127.0.0.1:{vehicle_port}", "--listen", f"0.0.0.0:{port}", "--web-token", token]
    args += ["--web-tiles", "none"]
    base = f"http://127.0.0.1:{port}/"
    context = browser.new_context()
    try:
        with running_web(*args) as web:
            assert any(token in line for line in web.lines)
            with pytest.raises(urllib.error.HTTPError) as refused:
                urllib.request.urlopen(base + "api/config")
            assert refused.value.code == 401
            page = context.new_page()
            response = page.goto(base + "?token=wrong-token-here")
            assert response is not None and response.status == 401
            assert "Token required" in page.inner_text("h1")
            response = page.goto(base + f"?token={token}")
            assert response is not None and response.status == 200
            assert page.url == base  # the token left the address bar for a cookie
            page.wait_for_function("() => document.body.dataset.ready === 'yes'", timeout=READY_MS)
            cookies = context.cookies()
            assert cookies and cookies[0]["httpOnly"] and cookies[0]["sameSite"] == "Strict"
        page.wait_for_function("() => document.body.dataset.server === 'lost'", timeout=10_000)
        assert page.locator("#server-banner").is_visible()
        with running_web(*args):
            page.wait_for_function("() => document.body.dataset.server === 'open'", timeout=20_000)
            assert not page.locator("#server-banner").is_visible()
    finally:
        context.close()


def test_ardupilot_sitl(browser: Any, shots: Path) -> None:
    """The same page and server for ArduPilot Rover's own SITL: its 1,200 parameters
    without descriptions, a tapped mission uploaded, armed (once its EKF lets it),
    started, and ArduPilot's "Mission Complete" in the log."""
    from bench.conformance.peers import ardupilot, ardupilot_binary

    if ardupilot_binary() is None:
        pytest.skip("no ArduPilot Rover SITL binary (bench.conformance.peers)")
    port = free_port(kind=1)
    with (
        ardupilot(10, 81) as peer,
        running_web(peer.url, "--listen", f"127.0.0.1:{port}", "--web-tiles", "none"),
    ):
        page = Page(browser, f"http://127.0.0.1:{port}/", LAPTOP)
        try:
            p = page.page
            page.wait("() => window.rover.state.position !== undefined", READY_MS)
            p.locator(".tab[data-tab=params]").click()
            page.wait("() => Number(document.body.dataset.params) > 1000", 30_000)
            assert "no descriptions for this vehicle" in p.locator("#param-status").inner_text()
            p.locator(".tab[data-tab=plan]").click()
            p.locator("#clear-btn").click()
            tap_map(page, SQUARE, at_rover=True)
            p.locator("#upload-btn").click()
            plan_status(page, "^Uploaded 3 items")
            for _ in range(20):  # ArduPilot refuses to arm until its EKF has settled
                p.locator("#arm-btn").click()
                confirm(page)
                with contextlib.suppress(playwright_sync.TimeoutError):
                    page.wait("() => document.body.dataset.armed === 'yes'", 2_000)
                    break
            assert p.evaluate("() => document.body.dataset.armed") == "yes"
            for _ in range(5):  # and AUTO, the same way, in its first seconds armed
                p.locator("#start-btn").click()
                confirm(page)
                with contextlib.suppress(playwright_sync.TimeoutError):
                    page.wait("() => document.body.dataset.mode === 'AUTO'", 5_000)
                    break
            assert p.evaluate("() => document.body.dataset.mode") == "AUTO"
            page.wait(
                "() => /Mission Complete/.test(document.getElementById('log-list').textContent)",
                MISSION_MS,
            )
            p.locator(".tab[data-tab=log]").click()
            p.screenshot(path=str(shots / "laptop-ardupilot.png"))
            assert not page.errors, page.errors
        finally:
            page.close()
