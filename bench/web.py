"""The web ground station of ``rover sitl``, measured on real processes and real pages.

Run: ``python -m bench.web [--cost-seconds 60] [--rounds 5] [--round-seconds 10]
[--seconds 20] [--pages 20] [--opens 3] [--sections 1234] [--against DIR] [--ardupilot]
[--browser-cpu N]``.

Prints what the station costs the vehicle (CPU and control loop, web off, no page, one
page; the loop with one page again over short rounds beside a second vehicle without the
web), how far the page lags the vehicle, how soon a new page is usable, and many pages at
once with what they cost the browser, with the machine's load; it gates nothing.

See docs/benches.md, "python -m bench.web", and docs/web.md.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import shutil
import socket
import statistics
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench.mavlink_common import Child, free_port, running_child, stop_child

__all__ = ["main"]

CHROMIUM = "/usr/bin/chromium"
#: What a Chromium process's command line starts with (the launcher script execs the
#: binary beside its libraries).
CHROMIUM_FILES = (b"/usr/lib/chromium/", CHROMIUM.encode())
SETTLE_S = 3.0
READY_S = 60.0
LAPTOP = {"width": 1280, "height": 800}
LOOP_HZ = 50.0
#: The station's streams stop this long after its last page closes (webstation.gcs's
#: IDLE_AFTER_S), plus a margin: a page opened after it finds them stopped.
COLD_S = 6.5
#: Section 1's window: the CPU counters tick at 10 ms, and the machine's other work comes
#: and goes; over a minute the station's share moves by about 0.2 % of a core.
COST_S = 60.0
_READY = "() => document.body.dataset.ready === 'yes' && !!window.rover.vehicleMarker"


def _load() -> str:
    return "load average " + " ".join(f"{x:.2f}" for x in os.getloadavg())


def _stat(pid: int | str) -> list[str]:
    """``/proc/PID/stat``'s fields after the command's name (the parent's pid first)."""
    return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()


def _stat_cpu_s(fields: list[str]) -> float:
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime


def _cpu_s(pid: int) -> float:
    return _stat_cpu_s(_stat(pid))


def _browser_cpu_s() -> float:
    """CPU seconds of every Chromium process this bench started (its browser, GPU,
    network and renderer processes: the descendants of this process run from Debian's
    Chromium files)."""
    children: dict[int, list[int]] = {}
    cpu: dict[int, float] = {}
    chromium: set[int] = set()
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = _stat(entry.name)
            command = (entry / "cmdline").read_bytes()
        except OSError:  # gone meanwhile
            continue
        pid = int(entry.name)
        children.setdefault(int(fields[1]), []).append(pid)
        cpu[pid] = _stat_cpu_s(fields)
        if command.startswith(CHROMIUM_FILES):
            chromium.add(pid)
    total, stack = 0.0, [os.getpid()]
    while stack:
        for pid in children.get(stack.pop(), []):
            total += cpu[pid] if pid in chromium else 0.0
            stack.append(pid)
    return total


@dataclass(slots=True)
class Vehicle:
    """One ``rover sitl`` child, its page address (None: --no-web) and loop stats file."""

    label: str
    child: Child
    url: str | None
    stats_path: Path
    cpu0: tuple[float, float] = (0.0, 0.0)
    cpu_share: float = float("nan")

    @property
    def pid(self) -> int:
        return self.child.process.pid

    def start_window(self) -> None:
        self.cpu0 = (time.monotonic(), _cpu_s(self.pid))

    def end_window(self) -> None:
        wall, cpu = time.monotonic(), _cpu_s(self.pid)
        self.cpu_share = (cpu - self.cpu0[1]) / (wall - self.cpu0[0])

    def stop(self) -> dict[str, float]:
        """Stop it as Ctrl-C does; its --loop-stats."""
        stop_child(self.child.process)
        self.child.output()
        data: dict[str, float] = json.loads(self.stats_path.read_text())
        return data


@contextlib.contextmanager
def vehicles(
    tmp: Path, specs: Sequence[tuple[str, bool]], root: Path | None = None
) -> Iterator[list[Vehicle]]:
    """``rover sitl`` at 1x for each (label, web on) spec, all started before any is used
    (each runs until stopped); from the checkout at ``root`` when given."""
    with contextlib.ExitStack() as stack:
        found: list[Vehicle] = []
        for i, (label, web) in enumerate(specs):
            state = tmp / f"state-{i}"
            stats = tmp / f"loop-{i}.json"
            port = free_port(socket.SOCK_STREAM)
            web_args = ["--web", f"127.0.0.1:{port}"] if web else ["--no-web"]
            # -P: the checkout at root, not the one in the working directory.
            python = (
                (sys.executable,)
                if root is None
                else ("env", f"PYTHONPATH={root}", sys.executable, "-P")
            )
            command = [
                *python,
                *("-m", "rover", "sitl", "--no-default-links", "--no-tlog"),
                *("--no-board-log", "--state-dir", str(state), "--loop-stats", str(stats)),
                *("--gcs", f"tcpin:127.0.0.1:{free_port(socket.SOCK_STREAM)}"),
                *web_args,
            ]
            child = stack.enter_context(running_child(command))
            url = None
            for line in child.banner:
                match = re.search(r"web:\s+(http://\S+)", line)
                if match:
                    url = match.group(1)
            if web and url is None:
                raise RuntimeError(f"rover sitl served no page: {child.banner}")
            found.append(Vehicle(label, child, url, stats))
        yield found


def _spread(values: Sequence[float], unit: str = "ms") -> str:
    if not values:
        return "none measured"
    ordered = sorted(values)
    middle = f"95th percentile {ordered[int(0.95 * (len(ordered) - 1))]:5.0f}"
    if len(ordered) < 20:
        middle = f"min {ordered[0]:5.0f}"
    return (
        f"median {statistics.median(ordered):5.0f} {unit}, {middle} {unit}, "
        f"max {ordered[-1]:5.0f} {unit} ({len(ordered)} values)"
    )


def _loop_table(rows: Sequence[tuple[Vehicle, dict[str, float]]]) -> list[str]:
    head = (
        f"  {'vehicle':<24}{'CPU':>7}{'rate':>10}{'vs 50 Hz':>10}{'p50':>8}{'p99':>8}"
        f"{'max':>9}{'overruns':>9}{'min 1 s':>9}"
    )
    lines = [head]
    for v, s in rows:
        lines.append(
            f"  {v.label:<24}{100 * v.cpu_share:>6.2f}%{s['rate_hz']:>7.2f} Hz"
            f"{s['rate_hz'] / LOOP_HZ - 1:>+9.2%} {s['lateness_p50_ms']:>6.2f}ms"
            f"{s['lateness_p99_ms']:>6.2f}ms{s['lateness_max_ms']:>7.2f}ms"
            f"{s['overruns']:>9.0f}{s['min_rate_1s_hz']:>6.1f} Hz"
        )
    return lines


#: The page's own marks (ms since its navigation began), in order.
MARKS = ("html", "config", "socket", "state", "ready", "vehicle")
_marks: list[dict[str, float]] = []


def _loop_ratio(label: str, web: dict[str, float], off: dict[str, float]) -> str:
    p99 = web["lateness_p99_ms"] / off["lateness_p99_ms"]
    return (
        f"  loop with {label} / web off: rate x{web['rate_hz'] / off['rate_hz']:.4f}, "
        f"p99 x{p99:.2f}, overruns {web['overruns']:.0f} vs {off['overruns']:.0f}"
    )


def _open(browser: Any, url: str, marks: list[dict[str, float]] | None = None) -> tuple[Any, float]:
    """A new page at ``url`` (in its own context when ``browser`` is the browser; in the
    context's, with its cache, when it is a context), once it is ready with the vehicle
    shown; seconds it took. Its marks go to ``marks`` (default: the run's)."""
    page = (
        browser.new_page(viewport=LAPTOP) if hasattr(browser, "new_context") else browser.new_page()
    )
    began = time.monotonic()
    page.goto(url)
    page.wait_for_function(_READY, timeout=READY_S * 1000)
    took = time.monotonic() - began
    marks_now = page.evaluate(
        "() => ({html: performance.getEntriesByType('navigation')[0].domContentLoadedEventEnd,"
        " ...window.rover.marks})"
    )
    (_marks if marks is None else marks).append(marks_now)
    return page, took


def _marks_line(marks: Sequence[dict[str, float]] | None = None, label: str = "") -> str:
    """The median of each mark over ``marks`` (default: every page opened so far)."""
    parts = []
    for name in MARKS:
        values = [m[name] for m in (_marks if marks is None else marks) if name in m]
        if values:
            parts.append(f"{name} {statistics.median(values):.0f}")
    return f"  {label}median marks, ms since navigation: " + ", ".join(parts)


def cost_and_freshness(
    browser: Any, seconds: float, against: Path | None = None
) -> tuple[list[str], list[float]]:
    """Sections 1 and 2; and the usable-after of the one page (a cold station). With
    ``against`` (another checkout's root), that checkout's vehicle without the web and
    with one page run in the same window, and both stations' costs are printed."""
    specs = [("web off (--no-web)", False), ("web on, no page", True), ("web on, 1 page", True)]
    other = [("against: web off", False), ("against: web on, 1 page", True)]
    with contextlib.ExitStack() as stack:
        tmp = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="bench-web-")))
        (tmp / "this").mkdir()
        off, idle, one = stack.enter_context(vehicles(tmp / "this", specs))
        theirs: list[Vehicle] = []
        if against is not None:
            (tmp / "against").mkdir()
            theirs = stack.enter_context(vehicles(tmp / "against", other, against))
        everyone = [off, idle, one, *theirs]
        time.sleep(SETTLE_S)  # the stations have heard their vehicles, and stopped streams
        assert one.url is not None
        page, usable_s = _open(browser, one.url)
        pages = [page]
        if theirs:
            assert theirs[1].url is not None
            pages.append(_open(browser, theirs[1].url)[0])
        drawn = "() => window.rover.stateCount"
        counts0 = [p.evaluate(drawn) for p in pages]
        for v in everyone:
            v.start_window()
        page.wait_for_timeout(seconds * 1000)
        for v in everyone:
            v.end_window()
        rates = [(p.evaluate(drawn) - c) / seconds for p, c in zip(pages, counts0, strict=True)]
        lags: list[float] = page.evaluate("() => window.rover.lagMs")
        ages: list[float] = page.evaluate("() => window.rover.ageMs")
        for p in pages:
            p.close()
        rows = [(v, v.stop()) for v in everyone]
    base = off.cpu_share
    lines = [
        f"1. the station's cost: {len(everyone)} rover sitl at 1x at once, {seconds:g} s "
        f"window ({_load()})",
        *_loop_table(rows),
        f"  the station, no page:  {100 * (idle.cpu_share - base):+6.2f} % of a core "
        f"(vehicle x{idle.cpu_share / base:.3f}; target: next to nothing)",
        f"  the station, 1 page:   {100 * (one.cpu_share - base):+6.2f} % of a core "
        f"(vehicle x{one.cpu_share / base:.3f}; target: at most 3 %)",
    ]
    if theirs:
        their_off, their_one = theirs
        cost, their_cost = one.cpu_share - base, their_one.cpu_share - their_off.cpu_share
        lines += [
            f"  against, 1 page:       {100 * their_cost:+6.2f} % of a core "
            f"(vehicle x{their_one.cpu_share / their_off.cpu_share:.3f})",
            f"  1 page, this / against: x{cost / their_cost:.2f} "
            f"({100 * (cost - their_cost):+.2f} % of a core)",
        ]
    lines += [
        _loop_ratio("1 page", rows[2][1], rows[0][1]),
        f"  states drawn a second by the page: {rates[0]:.1f}"
        + (f" (against's page: {rates[1]:.1f})" if theirs else ""),
        "2. freshness of the one page",
        f"  position lag vs SYSTEM_TIME: {_spread(lags[-100:])} (target 150 ms)",
        f"  position age since the station got it: {_spread(ages[-100:])}",
    ]
    return lines, [usable_s]


#: Section 1b's rounds: three fresh vehicles each, the web off twice and one page.
ROUNDS = 5
ROUND_S = 10.0


def _ratios(label: str, values: Sequence[float]) -> str:
    ordered = sorted(values)
    return f"{label} x{statistics.median(ordered):.2f} (x{ordered[0]:.2f} to x{ordered[-1]:.2f})"


def loop_rounds(browser: Any, rounds: int, seconds: float) -> list[str]:
    """Section 1b: whether one page moves the vehicle's loop. ``rounds`` times, three
    fresh ``rover sitl`` side by side for ``seconds`` with a page open on one: the web
    off, the web off again (the control: what two identical vehicles differ by) and the
    web with the page. Each round's p99 lateness is taken against the first's; the
    median over the rounds, with its spread, says more than one long window, whose p99
    is the machine's other work as much as the vehicle's."""
    control, paged = "web off again", "web on, 1 page"
    specs = [("web off", False), (control, False), (paged, True)]
    p99: dict[str, list[float]] = {control: [], paged: []}
    p50: dict[str, list[float]] = {control: [], paged: []}
    overruns = {label: 0.0 for label, _ in specs}
    for n in range(rounds):
        with (
            tempfile.TemporaryDirectory(prefix="bench-web-") as tmp,
            # Started in turn one way then the other: no vehicle always first.
            vehicles(Path(tmp), specs if n % 2 == 0 else specs[::-1]) as found,
        ):
            by = {v.label: v for v in found}
            time.sleep(SETTLE_S)
            url = by[paged].url
            assert url is not None
            page, _ = _open(browser, url, [])
            page.wait_for_timeout(seconds * 1000)
            page.close()
            stats = {v.label: v.stop() for v in found}
        for label in (control, paged):
            for key, into in (("lateness_p99_ms", p99), ("lateness_p50_ms", p50)):
                into[label].append(stats[label][key] / stats["web off"][key])
        for label, _ in specs:
            overruns[label] += stats[label]["overruns"]

    def verdict(name: str, ratios: dict[str, list[float]]) -> str:
        low, high = min(ratios[control]), max(ratios[control])
        inside = low <= statistics.median(ratios[paged]) <= high
        return (
            f"  the page's median {name} ratio is {'within' if inside else 'OUTSIDE'} the "
            f"spread between two vehicles without the web (x{low:.2f} to x{high:.2f})"
        )

    return [
        f"1b. the loop with one page: {rounds} rounds of {seconds:g} s, three fresh rover "
        f"sitl each (web off, {control}, {paged}) ({_load()})",
        "  p99 lateness / web off's, median over the rounds (spread): "
        + _ratios("1 page", p99[paged])
        + "; "
        + _ratios(control, p99[control]),
        "  each round's p99 ratio, 1 page: "
        + ", ".join(f"x{r:.2f}" for r in p99[paged])
        + f"; {control}: "
        + ", ".join(f"x{r:.2f}" for r in p99[control]),
        "  p50 lateness / web off's: "
        + _ratios("1 page", p50[paged])
        + "; "
        + _ratios(control, p50[control]),
        "  overruns over the rounds: " + ", ".join(f"{k} {v:.0f}" for k, v in overruns.items()),
        verdict("p99", p99),
        verdict("p50", p50),
    ]


def usable_after(browser: Any, opens: int) -> list[float]:
    """Section 3: pages opened one after another on a station gone idle each time."""
    times: list[float] = []
    with (
        tempfile.TemporaryDirectory(prefix="bench-web-") as tmp,
        vehicles(Path(tmp), [("web on", True)]) as (vehicle,),
    ):
        assert vehicle.url is not None
        for _ in range(opens):
            time.sleep(COLD_S)  # no page for longer than the station keeps the streams
            page, took = _open(browser, vehicle.url)
            times.append(took)
            page.close()
    return times


def usable_against(browser: Any, opens: int, roots: dict[str, Path | None]) -> list[str]:
    """Section 3 for each checkout in ``roots`` (label: its root, None: this one), side
    by side in one run: each open a cold page (a new browser context, nothing cached)
    then a warm one (the same context reopened: what the browser kept), each on a
    station gone idle first, the checkouts taking turns."""
    with contextlib.ExitStack() as stack:
        tmp = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="bench-web-")))
        found = {}
        for label, root in roots.items():
            (tmp / label).mkdir()
            found[label] = stack.enter_context(vehicles(tmp / label, [(label, True)], root))[0]
        times: dict[tuple[str, str], list[float]] = {}
        marks: dict[tuple[str, str], list[dict[str, float]]] = {}
        for _ in range(opens):
            for label, vehicle in found.items():
                assert vehicle.url is not None
                context = browser.new_context(viewport=LAPTOP)
                try:
                    for kind in ("cold", "warm"):
                        time.sleep(COLD_S)
                        page, took = _open(
                            context, vehicle.url, marks.setdefault((label, kind), [])
                        )
                        times.setdefault((label, kind), []).append(1000 * took)
                        page.close()
                finally:
                    context.close()
    lines = [f"3b. usable after opening, checkouts side by side ({_load()})"]
    for (label, kind), values in times.items():
        lines.append(f"  {label:>10} {kind}: {_spread(values)}")
        lines.append("  " + _marks_line(marks[(label, kind)], f"{label} {kind} "))
    labels = list(roots)
    if len(labels) == 2:
        for kind in ("cold", "warm"):
            a, b = (statistics.median(times[(label, kind)]) for label in labels)
            lines.append(f"  {kind}: {labels[1]} / {labels[0]} x{b / a:.2f} (median)")
    return lines


def many_pages(
    browser: Any, count: int, seconds: float, root: Path | None = None, label: str = ""
) -> tuple[list[str], float, float]:
    """Section 4: ``count`` pages on one vehicle beside one without the web (both from
    the checkout at ``root`` when given); its lines, the median of the states each page
    drew a second, and the browser's CPU milliseconds per state drawn."""
    specs = [("web off (--no-web)", False), (f"web on, {count} pages", True)]
    with (
        tempfile.TemporaryDirectory(prefix="bench-web-") as tmp,
        vehicles(Path(tmp), specs, root) as (off, web),
    ):
        assert web.url is not None
        time.sleep(SETTLE_S)
        # Each its own browser context: tabs of one context are background pages, which
        # Chromium throttles (and they would measure the browser, not the station).
        pages = [_open(browser, web.url)[0] for _ in range(count)]
        both = "() => [window.rover.stateCount, window.rover.received || window.rover.stateCount]"
        counts0 = [p.evaluate(both) for p in pages]
        began, browser0 = time.monotonic(), _browser_cpu_s()
        for v in (off, web):
            v.start_window()
        pages[0].wait_for_timeout(seconds * 1000)
        for v in (off, web):
            v.end_window()
        counts = [p.evaluate(both) for p in pages]
        elapsed, browser_s = time.monotonic() - began, _browser_cpu_s() - browser0
        for p in pages:
            p.close()
        rows = [(v, v.stop()) for v in (off, web)]
    rates = [(b[0] - a[0]) / elapsed for a, b in zip(counts0, counts, strict=True)]
    came = [(b[1] - a[1]) / elapsed for a, b in zip(counts0, counts, strict=True)]
    per_state_ms = 1000 * browser_s / max(1.0, sum(rates) * elapsed)
    lines = [
        f"4. {label}{count} pages open at once on one vehicle, beside one without the web, "
        f"{seconds:g} s window ({_load()})",
        *_loop_table(rows),
        f"  states a second on each page: min {min(rates):.1f}, median "
        f"{statistics.median(rates):.1f}, max {max(rates):.1f} drawn (target: every one at "
        "the position's 10 Hz, >= 9.5); "
        f"received min {min(came):.1f}, median {statistics.median(came):.1f}",
        f"  the browser (all its processes): {100 * browser_s / elapsed:.0f} % of a core, "
        f"{per_state_ms:.1f} ms of CPU per state drawn",
        f"  the station with {count} pages: {100 * (web.cpu_share - off.cpu_share):+6.2f} % "
        "of a core",
        _loop_ratio(f"{count} pages", rows[1][1], rows[0][1]),
    ]
    return lines, statistics.median(rates), per_state_ms


def ardupilot_lag(browser: Any, seconds: float) -> str:
    from bench.conformance.peers import ardupilot

    port = free_port(socket.SOCK_STREAM)
    with (
        ardupilot(1, 82) as peer,
        running_child(
            [
                *(sys.executable, "-m", "rover", "web", peer.url),
                *("--listen", f"127.0.0.1:{port}", "--web-tiles", "none"),
            ]
        ),
    ):
        page, _ = _open(browser, f"http://127.0.0.1:{port}/")
        page.wait_for_timeout(seconds * 1000)
        lags: list[float] = page.evaluate("() => window.rover.lagMs")
        page.close()
    return f"  ArduPilot Rover's SITL through rover web, lag vs SYSTEM_TIME: {_spread(lags[-100:])}"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.web", description=__doc__)
    parser.add_argument(
        "--seconds", type=float, default=20.0, help="section 4's window (default 20)"
    )
    parser.add_argument(
        "--cost-seconds",
        type=float,
        default=COST_S,
        help=f"section 1's window, the cost (default {COST_S:g})",
    )
    parser.add_argument(
        "--rounds",
        type=int,
        default=ROUNDS,
        help=f"section 1b's rounds, the loop with one page (default {ROUNDS}; 0: none)",
    )
    parser.add_argument(
        "--round-seconds",
        type=float,
        default=ROUND_S,
        help=f"each round's window (default {ROUND_S:g})",
    )
    parser.add_argument("--pages", type=int, default=20, help="pages at once (default 20)")
    parser.add_argument("--opens", type=int, default=3, help="cold page opens (default 3)")
    parser.add_argument("--ardupilot", action="store_true", help="also the lag on ArduPilot")
    parser.add_argument(
        "--sections", default="1234", help="which of sections 1-4 to run (default 1234)"
    )
    parser.add_argument(
        "--browser-cpu",
        type=int,
        metavar="N",
        help="run Chromium on CPU N and the vehicles on the others (a page is drawn on "
        "another device than the vehicle's computer: the browser's load is then not the "
        "station's)",
    )
    parser.add_argument(
        "--against",
        type=Path,
        metavar="DIR",
        help="also section 3 cold and warm, and section 1's cost, this checkout against the "
        "one at DIR, side by side in one run",
    )
    args = parser.parse_args(argv)
    windows = (args.seconds, args.cost_seconds, args.round_seconds)
    if min(windows) < 2 or args.pages < 1 or args.opens < 0 or args.rounds < 0:
        parser.error(
            "--seconds, --cost-seconds and --round-seconds must be at least 2, --pages at "
            "least 1, --opens and --rounds at least 0"
        )
    cpus = os.sched_getaffinity(0)
    if args.browser_cpu is not None and (args.browser_cpu not in cpus or len(cpus) < 2):
        parser.error(f"--browser-cpu must be one of the CPUs {sorted(cpus)}, and one must remain")
    if args.browser_cpu is not None and shutil.which("taskset") is None:
        parser.error("--browser-cpu needs taskset (Debian's util-linux)")
    against = None if args.against is None else args.against.resolve()
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory(prefix="bench-web-") as tmp, sync_playwright() as p:
        executable = CHROMIUM
        if args.browser_cpu is not None:
            # The vehicles this process starts inherit the other CPUs; Chromium, through
            # taskset, CPU N, and every process it starts inherits that.
            os.sched_setaffinity(0, cpus - {args.browser_cpu})
            executable = str(Path(tmp) / "chromium")
            Path(executable).write_text(
                f'#!/bin/sh\nexec taskset -c {args.browser_cpu} {CHROMIUM} "$@"\n'
            )
            Path(executable).chmod(0o755)
        browser = p.chromium.launch(executable_path=executable, args=["--no-sandbox"])
        try:
            usable: list[float] = []
            if "1" in args.sections or "2" in args.sections:
                lines, usable = cost_and_freshness(browser, args.cost_seconds, against)
                print("\n".join(lines), flush=True)
            if "1" in args.sections and args.rounds:
                lines = loop_rounds(browser, args.rounds, args.round_seconds)
                print("\n".join(lines), flush=True)
            if "3" in args.sections:
                usable += usable_after(browser, args.opens)
                print(
                    f"3. page usable after opening it (ready, the vehicle on the map; the "
                    f"station idle before): {_spread([1000 * s for s in usable])} (target "
                    f"1000 ms; {_load()})",
                    flush=True,
                )
                print(_marks_line(), flush=True)
            if against is not None and "3" in args.sections:
                roots = {"against": against, "this": None}
                print("\n".join(usable_against(browser, args.opens, roots)), flush=True)
            if "4" in args.sections:
                lines, drawn, cost = many_pages(browser, args.pages, args.seconds)
                print("\n".join(lines), flush=True)
                if against is not None:
                    lines, their_drawn, their_cost = many_pages(
                        browser, args.pages, args.seconds, against, "against: "
                    )
                    print("\n".join(lines), flush=True)
                    print(
                        f"4b. {args.pages} pages, this / against (one window after the "
                        f"other): states drawn a second x{drawn / their_drawn:.2f} (median "
                        f"page), browser CPU per state drawn x{cost / their_cost:.2f}",
                        flush=True,
                    )
            if args.ardupilot:
                print(ardupilot_lag(browser, args.seconds), flush=True)
        finally:
            browser.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
