"""What the web station costs and how fresh its page is, measured on real processes.

Run: ``python -m webstation.measure [--pages 20] [--seconds 10] [--ardupilot]``.

- **Server CPU per page**: ``rover web`` against ``rover sitl`` (real time), its CPU
  time (``/proc``) over ``--seconds`` with no page, one page and ``--pages`` pages open
  (WebSocket clients reading every state); the cost of one page is the difference
  from none, in % of one core (issue 18's target: at most 3 %).
- **All pages updated**: the state rate each of the ``--pages`` sockets received
  (target: every one at 10 Hz or more).
- **Usable after**: in headless Chromium, from ``goto`` to the page's ``data-ready``
  (a vehicle shown; target 1 s on loopback).
- **Lag** (``--ardupilot``): position on the page against the vehicle's SYSTEM_TIME,
  measured in the browser (``window.rover.lagMs``), against ArduPilot Rover's SITL at
  real time, whose SYSTEM_TIME carries the wall clock (``rover sitl`` sends
  ``time_unix_usec`` 0, which cannot be compared; target 150 ms).

A benchmark, not a test: it prints numbers and gates nothing. It belongs in ``bench/``
(it is here while that package is being edited elsewhere).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

from webstation.screens import CHROMIUM, _child, _free_port

__all__ = ["main"]


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    ticks = int(fields[11]) + int(fields[12])  # utime, stime
    return ticks / os.sysconf("SC_CLK_TCK")


async def _pages(url: str, count: int, seconds: float) -> list[int]:
    import aiohttp

    received: list[int] = [0] * count
    origin = {"Origin": url.rstrip("/")}

    async def page(index: int, session: aiohttp.ClientSession) -> None:
        async with session.ws_connect(url + "ws", headers=origin) as ws:
            async for _ in ws:
                received[index] += 1

    async with aiohttp.ClientSession() as session:
        tasks = [asyncio.create_task(page(i, session)) for i in range(count)]
        await asyncio.sleep(seconds)
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
    return received


def _cpu_with_pages(pid: int, url: str, count: int, seconds: float) -> tuple[float, list[float]]:
    start = _cpu_s(pid)
    began = time.monotonic()
    received = asyncio.run(_pages(url, count, seconds)) if count else []
    if not count:
        time.sleep(seconds)
    elapsed = time.monotonic() - began
    rates = [r / elapsed for r in received]
    return 100 * (_cpu_s(pid) - start) / elapsed, rates


@contextlib.contextmanager
def _station(vehicle_url: str) -> Iterator[tuple[int, str]]:
    port = _free_port()
    argv = [sys.executable, "-m", "rover", "web", vehicle_url]
    with _child([*argv, "--listen", f"127.0.0.1:{port}", "--tiles", "none"]) as web:
        yield web.pid, f"http://127.0.0.1:{port}/"


def _browser_numbers(url: str, lag_s: float, which: str = "lagMs") -> tuple[float, list[float]]:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        try:
            page = browser.new_page()
            began = time.monotonic()
            page.goto(url)
            page.wait_for_function("() => document.body.dataset.ready === 'yes'", timeout=30_000)
            usable_s = time.monotonic() - began
            lags: list[float] = []
            if lag_s > 0:
                page.wait_for_timeout(lag_s * 1000)
                lags = page.evaluate(f"() => window.rover.{which}")
            return usable_s, lags
        finally:
            browser.close()


def _spread(values: list[float]) -> str:
    if not values:
        return "none measured"
    ordered = sorted(values)
    p95 = ordered[int(0.95 * (len(ordered) - 1))]
    return (
        f"median {statistics.median(values):4.0f} ms, 95th percentile {p95:4.0f} ms, "
        f"min {ordered[0]:4.0f} ms ({len(values)} positions)"
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m webstation.measure", description=__doc__)
    parser.add_argument("--pages", type=int, default=20)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--ardupilot", action="store_true", help="also the lag, on ArduPilot")
    args = parser.parse_args(argv)
    vehicle_port = _free_port()
    with (
        tempfile.TemporaryDirectory(prefix="webstation-measure-") as state,
        _child(
            [
                *(sys.executable, "-m", "rover", "sitl", "--no-default-links", "--no-web"),
                *("--state-dir", state, "--gcs", f"tcpin:127.0.0.1:{vehicle_port}"),
            ]
        ),
        _station(f"tcp:127.0.0.1:{vehicle_port}") as (pid, url),
    ):
        time.sleep(2.0)  # the vehicle heard and its streams asked for
        idle, _ = _cpu_with_pages(pid, url, 0, args.seconds)
        one, rate_one = _cpu_with_pages(pid, url, 1, args.seconds)
        many, rates = _cpu_with_pages(pid, url, args.pages, args.seconds)
        usable_s, ages = _browser_numbers(url, args.seconds, "ageMs")
    print(f"server CPU, no page:        {idle:5.1f} % of a core")
    print(f"server CPU, 1 page:         {one:5.1f} %  (one page costs {one - idle:4.1f} %)")
    per = (many - idle) / args.pages
    print(f"server CPU, {args.pages} pages:       {many:5.1f} %  ({per:4.2f} % a page)")
    print(f"states a second, 1 page:    {rate_one[0]:5.1f}")
    print(f"states a second, {args.pages} pages:  min {min(rates):4.1f}, max {max(rates):4.1f}")
    print(f"page usable after:          {usable_s:5.2f} s (Chromium, loopback)")
    print(f"position age on the page:   {_spread(ages)} (since it reached the server)")
    if args.ardupilot:
        from bench.conformance.peers import ardupilot

        with ardupilot(1, 82) as peer, _station(peer.url) as (_, ap_url):
            _, lags = _browser_numbers(ap_url, args.seconds)
        print(f"lag vs ArduPilot's SYSTEM_TIME: {_spread(lags)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
