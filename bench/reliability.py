"""What the rover survives, at a glance: failsafes, a lossy link, crashes, a flood, in one table.

Run: ``python -m bench.reliability [--quick] [--section faults|hostile]``. One row per
benchmark (what was done, the figure, the target, met or not): the *faults* section has
the failsafe matrix, the lossy link, the crash trials and the flood; the *hostile*
section the storm, the bad-input corpus, the storage faults, the crash trials (at least
100 in the full run) and the signing trials. Each benchmark prints its own full table
too; this one gathers their verdicts.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from bench import (
    bad_input,
    crash_safety,
    failsafe_matrix,
    flood,
    lossy_link,
    signing_trials,
    storage_faults,
    storm,
)


@dataclass(frozen=True, slots=True, kw_only=True)
class Row:
    area: str
    case: str
    figure: str
    target: str
    ok: bool


def matrix_rows() -> list[Row]:
    rows = []
    results = failsafe_matrix.run_matrix()
    for fault in dict.fromkeys(r.fault for r in results):
        mine = [r for r in results if r.fault == fault]
        worst = max(mine, key=lambda r: r.distance_after_m)
        acts = sorted({r.action for r in mine})
        rows.append(
            Row(
                area="failsafe",
                case=f"{fault} ({len(mine)} runs)",
                figure=f"{'/'.join(acts)}; acts in ≤ {max(r.time_to_act_s for r in mine):.2f} s; "
                f"{worst.distance_after_m:.2f} m after",
                target=f"stopped ≤ {failsafe_matrix.TARGET_M:g} m",
                ok=all(r.within_target for r in mine),
            )
        )
    return rows


def loss_rows(trials: int, items: int) -> list[Row]:
    link = lossy_link.Link()
    rows = []
    for run in lossy_link.run(trials=trials, items=items, link=link):
        for s in run.series.values():
            done = len(s.seconds)
            exact = done > 0 and s.exact == done
            rows.append(
                Row(
                    area=f"loss {link.loss:.0%}",
                    case=f"{s.client} {s.transfer}",
                    figure=f"{done}/{s.trials} completed, worst "
                    f"{max(s.seconds) if s.seconds else float('nan'):.1f} s, "
                    f"copy exact: {'yes' if exact else 'no'}",
                    target=f"{s.trials}/{s.trials}, exact",
                    ok=done == s.trials and exact,
                )
            )
    return rows


def crash_rows(trials: int) -> list[Row]:
    results = crash_safety.run(trials)
    rows = []
    for scenario in dict.fromkeys(r.scenario for r in results):
        mine = [r for r in results if r.scenario == scenario]
        torn = sum(v == "torn" for r in mine for v in r.verdicts.values())
        lost = sum(any(r.ack_lost.values()) for r in mine)
        readable = sum(r.tlog_readable for r in mine)
        restarted = sum(r.restart_ok for r in mine)
        rows.append(
            Row(
                area="kill -9",
                case=f"during {scenario} ({len(mine)} trials)",
                figure=f"{torn} torn, {lost} acknowledged lost, tlog {readable}/{len(mine)}, "
                f"restart {restarted}/{len(mine)}",
                target="0 torn, 0 lost, all readable",
                ok=torn == 0 and lost == 0 and readable == restarted == len(mine),
            )
        )
    return rows


def flood_rows(seconds: float) -> list[Row]:
    run = flood.run_once(seconds, 10_000.0)
    rate = float(run.stats.get("rate_hz", float("nan")))
    worst = max(run.latencies_s, default=float("nan"))
    rss = run.rss_mb or [float("nan")]
    return [
        Row(
            area="flood",
            case=f"10,000 datagrams/s for {seconds:g} s",
            figure=f"loop {rate:.2f} Hz, ACK max {worst * 1000:.0f} ms, "
            f"{run.unanswered} unanswered, RSS {rss[0]:.0f}→{rss[-1]:.0f} MB",
            target="≥ 49.5 Hz, ACK ≤ 100 ms",
            ok=rate >= flood.TARGET_RATE_SHARE * flood.TARGET_RATE_HZ
            and worst <= flood.TARGET_ACK_S
            and run.unanswered == 0,
        )
    ]


def storm_rows(connections: int, seconds: float) -> list[Row]:
    r = storm.run_storm(connections=connections, seconds=seconds)
    return [
        Row(
            area="hostile",
            case=f"storm of {r.connections:,} TCP connections, held then churned, {r.seconds:g} s",
            figure=f"loop ≥ {r.loop_min_rate_hz:.2f} Hz (1 s windows), heartbeat gap "
            f"≤ {r.heartbeat_max_gap_s:.3f} s, PARAM_REQUEST_READ ≤ {r.param_rtt_max_ms:.1f} ms "
            f"({r.param_lost} of {r.param_requests} lost), {r.connections_refused:,} refused",
            target="≥ 49.5 Hz, gap ≤ 1.1 s, ≤ 50 ms",
            ok=r.loop_min_rate_hz >= 49.5
            and r.heartbeat_max_gap_s <= 1.1
            and r.param_rtt_max_ms <= 50.0
            and r.param_lost == 0,
        ),
        Row(
            area="hostile",
            case="SIGTERM during the storm",
            figure=f"exit {r.exit_code} after {r.sigterm_exit_s:.2f} s",
            target="exit 0 in ≤ 1 s",
            ok=r.exit_code == 0 and r.sigterm_exit_s <= 1.0,
        ),
    ]


def corpus_rows() -> list[Row]:
    r = bad_input.run_corpus()
    bad = len(r.tracebacks) + len(r.hangs) + len(r.not_one_line) + len(r.wrong_exit_code)
    return [
        Row(
            area="hostile",
            case=f"bad-input corpus ({r.cases} cases, every command)",
            figure=f"{len(r.tracebacks)} tracebacks, {len(r.hangs)} hangs, "
            f"{len(r.not_one_line)} not one line, {len(r.wrong_exit_code)} wrong exit code "
            f"in {r.wall_s:.0f} s",
            target="0 tracebacks, 0 hangs",
            ok=bad == 0,
        )
    ]


def storage_rows(trials: int) -> list[Row]:
    r = storage_faults.run_storage_faults(trials=trials)
    return [
        Row(
            area="hostile",
            case=f"storage fails at {r.trials} random moments ({r.mode})",
            figure=f"{r.faults_injected} faults, {r.refusals_seen} refused, "
            f"{r.acknowledged_lost} acknowledged lost, {r.acked_while_failing} acknowledged "
            f"while failing, memory ≠ store {r.memory_differs}, restart "
            f"{r.restarts_ok}/{r.restarts}",
            target="0 lost, 0 acknowledged",
            ok=r.acknowledged_lost == 0
            and r.acked_while_failing == 0
            and r.memory_differs == 0
            and r.restarts_ok == r.restarts,
        )
    ]


def signing_rows() -> list[Row]:
    trials = signing_trials.run_signing_trials()
    rows = []
    for kind in dict.fromkeys(t.trial for t in trials):
        mine = [t for t in trials if t.trial == kind]
        rows.append(
            Row(
                area="hostile",
                case=f"signing: {kind} ({', '.join(t.link_type for t in mine)})",
                figure=f"hostile {sum(t.refused for t in mine)}/"
                f"{sum(t.sent for t in mine)} refused, "
                f"rightful {sum(t.legit_accepted for t in mine)}/"
                f"{sum(t.legit_sent for t in mine)} accepted",
                target="all refused, rightful accepted",
                ok=all(t.ok for t in mine),
            )
        )
    return rows


def format_rows(rows: Sequence[Row]) -> list[str]:
    width_case = max(len(r.case) for r in rows)
    width_figure = max(len(r.figure) for r in rows)
    lines = [f"{'area':<10}{'case':<{width_case + 2}}{'measured':<{width_figure + 2}}target"]
    for r in rows:
        lines.append(
            f"{r.area:<10}{r.case:<{width_case + 2}}{r.figure:<{width_figure + 2}}"
            f"{r.target}  {'ok' if r.ok else 'MISSED'}"
        )
    met = sum(r.ok for r in rows)
    lines.append(f"{met} of {len(rows)} met")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--quick", action="store_true", help="fewer trials: a few minutes")
    parser.add_argument(
        "--section",
        choices=("all", "faults", "hostile"),
        default="all",
        help="faults: failsafes, loss, flood; hostile: storm, bad input, storage, "
        "kill -9, signing (default: all)",
    )
    args = parser.parse_args()
    quick = args.quick
    faults: list[Callable[[], list[Row]]] = [
        matrix_rows,
        lambda: loss_rows(trials=3 if quick else 20, items=100 if quick else 500),
        lambda: flood_rows(10.0 if quick else 20.0),
    ]
    hostile: list[Callable[[], list[Row]]] = [
        lambda: storm_rows(connections=1000, seconds=8.0 if quick else 20.0),
        corpus_rows,
        lambda: storage_rows(20 if quick else 100),
        lambda: crash_rows(9 if quick else 102),
        signing_rows,
    ]
    parts = {"all": faults + hostile, "faults": faults, "hostile": hostile}[args.section]
    rows = [row for part in parts for row in part()]
    for line in format_rows(rows):
        print(line)


if __name__ == "__main__":
    main()
