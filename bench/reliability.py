"""What the rover survives, at a glance: failsafes, a lossy link, crashes, a flood, in one table.

Run: ``python -m bench.reliability [--quick]``. Each row comes from its own benchmark,
run here with the arguments below (``--quick`` for a run of a few minutes), and says
what was done, the figure measured, the target and whether it was met:

- the failsafe matrix (``bench.failsafe_matrix``): every fault on both frames, the
  worst distance driven after the action against 1 m;
- the lossy link (``bench.lossy_link``): mission uploads and downloads and the full
  parameter download through 20 % loss each way, trials completed and copies exact;
- crash trials (``bench.crash_safety``): kill -9 at random instants, stores torn,
  acknowledged changes lost, logs readable, restarts;
- the flood (``bench.flood``): the loop's rate and the legitimate station's ACKs under
  a hostile 10,000 datagrams/s.

Each benchmark prints its own full table too; this one gathers their verdicts.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from bench import crash_safety, failsafe_matrix, flood, lossy_link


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
    args = parser.parse_args()
    parts: list[Callable[[], list[Row]]] = [
        matrix_rows,
        lambda: loss_rows(trials=3 if args.quick else 20, items=100 if args.quick else 500),
        lambda: crash_rows(9 if args.quick else 102),
        lambda: flood_rows(10.0 if args.quick else 20.0),
    ]
    rows = [row for part in parts for row in part()]
    for line in format_rows(rows):
        print(line)


if __name__ == "__main__":
    main()
