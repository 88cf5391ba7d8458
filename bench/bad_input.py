"""The bad-input corpus: every ``rover`` command with each kind of careless input.

:func:`make_cases` builds one :class:`Case` per command and input; each must end with
exit code 2 and one line on stderr, no traceback, no hang. ``tests/test_cli_corpus.py``
runs them in-process, :func:`run_corpus` as real processes. ``python -m bench.bad_input``
prints the figures beside their targets (0 tracebacks, 0 hangs, 0 cases of more than one
line). The inputs are listed in docs/benches.md.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
#: A real CSV log and its mapping, for the replay cases that need one good input.
CAR_LOG = REPO / "tests" / "data" / "real" / "wid_car_trial00_3000.csv"
CAR_MAP = "wid-car"
KEY = "0123456789abcdef" * 4  # a good signing key (64 hex digits)
HUGE_BYTES = 5 * 1024**3  # above every limit of autopilot.files (sparse: no disk)

#: The kinds of bad file, each made by :func:`_bad_file`.
FILE_KINDS = (
    "missing",
    "directory",
    "dev-zero",
    "fifo",
    "empty",
    "garbage",
    "huge",
    "non-utf8",
    "wrong-kind",
)
#: The kinds of bad number, in every numeric option and scenario field.
BAD_NUMBERS = ("nan", "inf", "-inf", "1e308", "-1", "99999999999999999999999", "abc")


@dataclass(frozen=True, slots=True, kw_only=True)
class Case:
    """One command line and what it must do.

    ``subprocess_only``: run as a real process only (a closed stdout pipe).
    ``close_stdout``: the reader of stdout has gone; the process must end quietly.
    """

    name: str
    argv: tuple[str, ...]
    subprocess_only: bool = False
    close_stdout: bool = False


@dataclass(frozen=True, slots=True, kw_only=True)
class Outcome:
    """What one case did."""

    case: Case
    code: int | None  # None: killed at its timeout (a hang)
    stderr: str
    wall_s: float


@dataclass(frozen=True, slots=True, kw_only=True)
class CorpusResult:
    """The corpus run as real processes (``run_corpus``)."""

    cases: int
    tracebacks: tuple[str, ...]
    hangs: tuple[str, ...]
    not_one_line: tuple[str, ...]
    wrong_exit_code: tuple[str, ...]
    wall_s: float
    #: (case, exit code, the last line of its stderr) of every case that failed.
    failures: tuple[tuple[str, int | None, str], ...] = ()

    @property
    def ok(self) -> bool:
        return not (self.tracebacks or self.hangs or self.not_one_line or self.wrong_exit_code)


# ---------------------------------------------------------------------------------------
# The inputs


def _bad_file(root: Path, kind: str, suffix: str, wrong: str) -> str:
    """A path of ``kind`` named ``*suffix`` in ``root`` (``wrong``: text of another kind)."""
    if kind == "dev-zero":
        return "/dev/zero"
    path = root / f"{kind}{suffix}"
    if path.exists() or path.is_symlink():
        return str(path)
    if kind == "missing":
        return str(root / "no-such-dir" / f"missing{suffix}")
    if kind == "directory":
        path.mkdir()
    elif kind == "fifo":
        os.mkfifo(path)
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "garbage":
        path.write_bytes(bytes((i * 197 + 89) % 256 for i in range(4096)))
    elif kind == "huge":
        with path.open("wb") as f:
            f.truncate(HUGE_BYTES)
    elif kind == "non-utf8":
        path.write_bytes(b'name = "caf\xe9"\n{"fileType": "Plan" \xff\xfe}\n')
    else:
        path.write_text(wrong, encoding="utf-8")
    return str(path)


SCENARIO_TEXT = """name = "corpus"
[home]
lat = 40.95585
lon = -76.8845
[vehicle]
frame = "differential"
[mission]
file = "{mission}"
"""
PLAN_TEXT = (
    "QGC WPL 110\n"
    "0\t1\t0\t16\t0\t0\t0\t0\t40.95585\t-76.8845\t140\t1\n"
    "1\t0\t3\t16\t0\t0\t0\t0\t40.95595\t-76.8845\t0\t1\n"
)
#: Scenario fields given each bad number (one per table and kind of number).
SCENARIO_FIELDS = (
    ("run", "time_limit_s"),
    ("run", "seed"),
    ("run", "control_rate_hz"),
    ("run", "speed_mps"),
    ("sensors", "gps_rate_hz"),
    ("vehicle", "track_width_m"),
    ("battery", "cells"),
    ("battery", "capacity_mah"),
    ("params", "WP_RADIUS"),
    ("sonar", "count"),
    ("sonar", "max_m"),
)


def _toml_number(text: str) -> str:
    """A bad number as TOML writes it (its literals are nan, inf, -inf)."""
    return {"abc": '"abc"'}.get(text, text)


#: A vehicle file (``{vehicle}``: more ``[vehicle]`` keys), and what each bad one adds.
VEHICLE_TEXT = """name = "corpus-vehicle"
[vehicle]
frame = "differential"
{vehicle}"""
GOOD_BOARD = '[board]\nlink = "udpin:127.0.0.1:0"\n'
VEHICLE_FILES = {
    "board-link-bad-url": '[board]\nlink = "nonsense:/x"\n',
    "board-link-not-a-string": "[board]\nlink = 5\n",
    "board-unknown-key": '[board]\nport = "serial:/dev/null:57600"\n',
    "unknown-table": GOOD_BOARD + "[wheels]\ncount = 4\n",
    "sonar-unknown-key": GOOD_BOARD + "[sonar]\nnosie_m = 0.1\n",
    "sonar-count-0": GOOD_BOARD + "[sonar]\ncount = 0\n",
    "params-unknown": GOOD_BOARD + "[params]\nNO_SUCH_PARAM = 1\n",
    "params-out-of-range": GOOD_BOARD + "[params]\nWP_RADIUS = 1e9\n",
    "run-rate-too-low": GOOD_BOARD + "[run]\ncontrol_rate_hz = 1\n",
    "mission-missing-file": GOOD_BOARD + '[mission]\nfile = "no-such.plan"\n',
}


def _scenario_with(root: Path, name: str, *, mission: str, extra: str = "") -> str:
    path = root / f"{name}.toml"
    path.write_text(SCENARIO_TEXT.format(mission=mission) + extra, encoding="utf-8")
    return str(path)


#: A plan with a good mission; its ``"rallyPoints": {}`` is replaced by each of
#: :data:`PLAN_SECTIONS` (a geofence or rally section that is malformed).
PLAN_JSON = """{"fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
 "mission": {"version": 2, "firmwareType": 3, "vehicleType": 10, "cruiseSpeed": 2,
  "hoverSpeed": 5, "plannedHomePosition": [40.0, -105.0, 1600.0], "items": []},
 "rallyPoints": {}}
"""
PLAN_SECTIONS = {
    "geoFence=list": '"geoFence": []',
    "polygon of 2": '"geoFence": {"polygons": [{"inclusion": true,'
    ' "polygon": [[40, -105], [40.001, -105]]}]}',
    "polygon vertex=nan": '"geoFence": {"polygons": [{"inclusion": true,'
    ' "polygon": [[40, -105], [40.001, NaN], [40, -105.001]]}]}',
    "circle radius=-1": '"geoFence": {"circles": [{"inclusion": false,'
    ' "circle": {"center": [40, -105], "radius": -1}}]}',
    "circle inclusion=1": '"geoFence": {"circles": [{"inclusion": 1,'
    ' "circle": {"center": [40, -105], "radius": 5}}]}',
    "rally point=lat 91": '"rallyPoints": {"points": [[91, -105, 0]]}',
    "rally points=object": '"rallyPoints": {"points": {}}',
}


#: A good campaign, to which each of :data:`TUNE_TABLES` adds a bad ``[tune]`` table.
TUNE_CAMPAIGN = """[campaign]
scenarios = ["square_ideal"]
runs = 1

[sweep]
WP_SPEED = { random = [1.0, 3.0] }
"""
TUNE_TABLES = {
    "missing": "",
    "no objective": "[tune]\ntrials = 4\n",
    "unknown metric": '[tune]\ntrials = 4\nminimize = "speed"\n',
    "trials=0": '[tune]\ntrials = 0\nminimize = "xtrack_rms_m"\n',
    "trials=nan": '[tune]\ntrials = nan\nminimize = "xtrack_rms_m"\n',
    "batch=-1": '[tune]\ntrials = 4\nbatch = -1\nminimize = "xtrack_rms_m"\n',
    "require=inf": '[tune]\ntrials = 4\nminimize = "xtrack_rms_m"\n'
    "require = { collisions = { max = inf } }\n",
    "unknown key": '[tune]\ntrials = 4\nminimize = "xtrack_rms_m"\ntrails = 2\n',
}

#: A good campaign but for its ``[campaign] runner`` (each of :data:`RUNNERS`).
RUNNER_CAMPAIGN = """[campaign]
scenarios = ["square_ideal"]
{runner}
[sweep]
"runner.fault" = ["gps_loss"]
"""
RUNNERS = {
    "no module": 'runner = "no_such_module_zz:campaign_run"\n',
    "no function": 'runner = "math:no_such_function"\n',
    "not callable": 'runner = "math:pi"\n',
    "no colon": 'runner = "bench.failsafe_matrix"\n',
    "not a string": "runner = 3\n",
    "runner.* without runner": "",
    "bad runner.protocol": 'runner = "bench.failsafe_matrix:campaign_run"\n'
    '[set]\n"runner.protocol" = "yes"\n',
}


def make_cases(root: Path) -> list[Case]:
    """Every command with every kind of bad input, its files made under ``root``."""
    root.mkdir(parents=True, exist_ok=True)
    plan = root / "good.waypoints"
    plan.write_text(PLAN_TEXT, encoding="utf-8")
    scenario = _scenario_with(root, "good", mission=str(plan))
    state = str(root / "state")
    quiet_links = ("--no-default-links", "--gcs", "udpout:127.0.0.1:9", "--state-dir", state)
    sitl = ("sitl", "--scenario", scenario, *quiet_links, "--no-web", "--no-tlog", "--no-board-log")
    run = ("run", "--io", "udpin:127.0.0.1:0", "--vehicle", scenario, *quiet_links, "--no-web")
    out = str(root / "out")
    web = ("web", "udpout:127.0.0.1:9", "--listen", "127.0.0.1:0")
    cases: list[Case] = []

    def add(name: str, *argv: str, **kw: bool) -> None:
        cases.append(Case(name=name, argv=tuple(argv), **kw))

    # -- files to read -------------------------------------------------------------
    for kind in FILE_KINDS:
        toml = _bad_file(root, kind, ".toml", PLAN_TEXT)  # a mission where TOML belongs
        mission = _bad_file(root, kind, ".waypoints", SCENARIO_TEXT)
        elf = _bad_file(root, kind, ".elf", PLAN_TEXT)
        tlog = _bad_file(root, kind, ".tlog", PLAN_TEXT)
        csv = _bad_file(root, kind, ".csv", PLAN_TEXT)
        add(f"sim SCENARIO={kind}", "sim", toml, "--out", out, "--no-plot")
        add(f"campaign FILE={kind}", "campaign", toml, "--out", out)
        add(f"campaign compare A={kind}", "campaign", "compare", toml, out)
        add(f"tune FILE={kind}", "tune", toml, "--out", out)
        named = _scenario_with(root, f"names-{kind}", mission=mission)
        add(f"sim [mission] file={kind}", "sim", named, "--out", out, "--no-plot")
        add(f"sitl --scenario={kind}", *_replace(sitl, scenario, toml), "--duration", "0.5")
        add(f"sitl --firmware={kind}", *sitl, "--firmware", elf, "--duration", "0.5")
        add(f"run --vehicle={kind}", *_replace(run, scenario, toml), "--fix-timeout", "0.5")
        add(f"board SCENARIO={kind}", "board", toml, "--link", "stdio", "--duration", "0.5")
        add(f"replay LOG={kind}.tlog", "replay", tlog, "--out", out, "--no-plot")
        add(f"replay LOG={kind}.csv", "replay", csv, "--map", CAR_MAP, "--out", out)
        add(f"replay --map={kind}", "replay", str(CAR_LOG), "--map", toml, "--out", out)
        add(
            f"replay --reference={kind}",
            *("replay", str(CAR_LOG), "--map", CAR_MAP, "--reference", csv),
            *("--out", out, "--no-plot"),
        )
        add(
            f"mission upload FILE={kind}",
            "mission",
            "upload",
            mission,
            "--to",
            "udpout:127.0.0.1:9",
        )
        add(f"mission show FILE={kind}", "mission", "show", mission)
        if kind != "directory":  # a directory is what a state directory is
            add(f"signing show --state-dir={kind}", "signing", "show", "--state-dir", toml)
        if kind not in ("directory", "missing"):  # a missing one is made, as `rover sitl` does
            add(f"signing set --state-dir={kind}", "signing", "set", KEY, "--state-dir", toml)
            add(f"signing reset --state-dir={kind}", "signing", "reset", "--state-dir", toml)
        if kind != "missing":  # no signing.json is signing off: nothing wrong
            held = _state_dir_holding(root, kind)
            add(f"signing show signing.json={kind}", "signing", "show", "--state-dir", held)

    # -- numbers in options --------------------------------------------------------
    numeric: list[tuple[str, tuple[str, ...], str]] = [
        ("sim", ("sim", scenario, "--out", out, "--no-plot"), "--seed"),
        ("sitl", (*sitl, "--duration", "0.5"), "--speedup"),
        ("sitl", sitl, "--duration"),
        ("sitl", (*sitl, "--duration", "0.5"), "--sysid"),
        ("sitl", (*sitl, "--duration", "0.5"), "--max-clients"),
        ("run", (*run, "--duration", "0.5"), "--fix-timeout"),
        ("run", (*run, "--fix-timeout", "0.5"), "--sysid"),
        ("board", ("board", scenario, "--link", "stdio", "--duration", "0.5"), "--speedup"),
        ("board", ("board", scenario, "--link", "stdio"), "--duration"),
        (
            "replay",
            ("replay", str(CAR_LOG), "--map", CAR_MAP, "--gps-error", "consumer", "--out", out),
            "--seed",
        ),
        (
            "mission upload",
            ("mission", "upload", str(plan), "--to", "udpout:127.0.0.1:9"),
            "--timeout",
        ),
        (
            "mission download",
            ("mission", "download", "--from", "udpout:127.0.0.1:9", "--out", str(root / "m.plan")),
            "--target-system",
        ),
        (
            "mission download",
            ("mission", "download", "--from", "udpout:127.0.0.1:9", "--out", str(root / "m.plan")),
            "--source-system",
        ),
        ("monitor", ("monitor", "udpout:127.0.0.1:9"), "--duration"),
        ("monitor", ("monitor", "udpout:127.0.0.1:9", "--duration", "0.5"), "--sysid"),
        ("seed", ("seed", "--start", "5,5,0", "--goal", "1,4"), "--segments"),
        ("seed", ("seed", "--start", "5,5,0", "--goal", "1,4"), "--h"),
        ("seed", ("seed", "--start", "5,5,0", "--goal", "1,4"), "--dt"),
        ("web", web, "--duration"),
        ("web", (*web, "--duration", "0.5"), "--sysid"),
        ("web", (*web, "--duration", "0.5"), "--source-system"),
    ]
    #: Numbers an option takes by design (the seed mode's poses and look-ahead are any
    #: finite numbers: the report's simulation says what becomes of them).
    valid = {("seed", "--h"): {"-1", "1e308", "99999999999999999999999"},
             ("seed", "--dt"): {"1e308", "99999999999999999999999"}}  # fmt: skip
    for command, base, option in numeric:
        for value in BAD_NUMBERS:
            if value in valid.get((command, option), ()):
                continue
            if option == "--timeout" and value == "-1":
                continue  # covered by the others; keeps the mission cases quick
            add(f"{command} {option}={value}", *base, f"{option}={value}")
    for value in ("nan", "inf", "-inf", "abc"):
        add(f"seed --start=x,{value},0", "seed", f"--start=5,{value},0", "--goal", "1,4")
        add(f"replay --gps-outage={value}:5", "replay", str(CAR_LOG), "--map", CAR_MAP,
            "--gps-outage", f"{value}:5", "--out", out)  # fmt: skip
        add(f"replay --param WP_RADIUS={value}", "replay", str(CAR_LOG), "--map", CAR_MAP,
            "--param", f"WP_RADIUS={value}", "--out", out)  # fmt: skip
        if value != "-1":
            add(f"run --home=40,{value}", *run, "--home", f"40,{value}", "--fix-timeout", "0.5")

    # -- numbers in scenario fields ------------------------------------------------
    for section, key in SCENARIO_FIELDS:
        for value in BAD_NUMBERS:
            extra = f"[{section}]\n{key} = {_toml_number(value)}\n"
            path = _scenario_with(
                root, f"field-{section}-{key}-{value}", mission=str(plan), extra=extra
            )
            add(f"sim [{section}] {key}={value}", "sim", path, "--out", out, "--no-plot")
    add("sitl [run] time_limit_s=1e308", *_replace(sitl, scenario, _scenario_with(
        root, "sitl-limit", mission=str(plan), extra="[run]\ntime_limit_s = 1e308\n"
    )), "--duration", "0.5")  # fmt: skip

    # -- vehicle files (`rover run --vehicle`) and the board's link they may name ----
    no_io = tuple(a for a in run if a not in ("--io", "udpin:127.0.0.1:0"))
    vehicles = {
        name: VEHICLE_TEXT.format(vehicle="") + extra for name, extra in VEHICLE_FILES.items()
    }
    for value in BAD_NUMBERS:
        number = f"speed_max_mps = {_toml_number(value)}\n"
        vehicles[f"speed_max_mps={value}"] = VEHICLE_TEXT.format(vehicle=number) + GOOD_BOARD
    for name, text in vehicles.items():
        vehicle = root / f"vehicle-{name}.toml"
        vehicle.write_text(text, encoding="utf-8")
        add(
            f"run --vehicle {name}",
            *_replace(no_io, scenario, str(vehicle)),
            "--fix-timeout",
            "0.5",
        )
    add("run without --io or [board] link", *no_io, "--fix-timeout", "0.5")

    # -- the web station's address and token (`rover sitl`, `rover run`, `rover web`) --
    sitl_web = (*(a for a in sitl if a != "--no-web"), "--duration", "0.5")
    run_web = (*(a for a in run if a != "--no-web"), "--fix-timeout", "0.5")
    for value in ("8080", "localhost", "127.0.0.1:", ":8080", "127.0.0.1:99999", "[::1]:-1"):
        add(f"sitl --web={value}", *sitl_web, f"--web={value}")
        add(f"run --web={value}", *run_web, f"--web={value}")
        add(f"web --listen={value}", *web[:-2], f"--listen={value}", "--duration", "0.5")
    for command, base in (("sitl", sitl_web), ("run", run_web)):
        add(f"{command} --web-token=short", *base, "--web-token=short")
        add(f"{command} --no-web --web-token", *base, "--no-web", "--web-token=0123456789")
        add(f"{command} --web with --no-web", *base, "--no-web", "--web=127.0.0.1:0")
    add("web --web-token=short", *web, "--web-token=short", "--duration", "0.5")
    bad_tiles = (
        "", "off", "ftp://tiles.example/{z}/{x}/{y}.png", "https:///{z}/{x}/{y}",
        "https://tiles.example/{z}/{x}.png", "https://tiles.example;img-src */{z}/{x}/{y}",
        "https://tiles.example/{z}/{x}/{y} x", "https://tiles.example/{z}/{x}/{y}'",
    )  # fmt: skip
    for value in bad_tiles:
        add(f"sitl --web-tiles={value}", *sitl_web, f"--web-tiles={value}")
        add(f"run --web-tiles={value}", *run_web, f"--web-tiles={value}")
        add(f"web --web-tiles={value}", *web, f"--web-tiles={value}", "--duration", "0.5")
    for command, base in (("sitl", sitl_web), ("run", run_web)):
        add(f"{command} --no-web --web-tiles", *base, "--no-web", "--web-tiles=none")

    # -- parameter files (`--param-file`, ArduPilot's .parm) ---------------------------
    for name, text in (
        ("no-value", "WP_RADIUS\n"),
        ("three-fields", "WP_RADIUS 1 2\n"),
        ("not-a-number", "WP_RADIUS fast\n"),
        ("nan", "WP_RADIUS nan\n"),
        ("out-of-range", "WP_RADIUS 1e9\n"),
        ("binary", "\udcff\n"),
    ):
        parm = root / f"{name}.parm"
        parm.write_bytes(text.encode("utf-8", "surrogateescape"))
        add(f"sitl --param-file {name}", *sitl, "--param-file", str(parm), "--duration", "0.5")
        add(f"run --param-file {name}", *run, "--param-file", str(parm), "--fix-timeout", "0.5")
    add("sitl --param-file missing", *sitl, "--param-file", str(root / "none.parm"))
    add("sitl --param-file directory", *sitl, "--param-file", str(root))

    # -- outputs that cannot be written --------------------------------------------
    blocker = root / "a-file"
    blocker.write_text("", encoding="utf-8")
    for name in ("missing-dir", "directory", "under-a-file", "proc"):
        json_out, plan_out, png = (_unwritable(root, name, s) for s in (".json", ".plan", ".png"))
        add(f"sitl --loop-stats={name}", *sitl, "--loop-stats", json_out, "--duration", "0.5")
        add(f"run --loop-stats={name}", *run, "--loop-stats", json_out, "--fix-timeout", "0.5")
        add(f"mission download --out={name}", "mission", "download", "--from",
            "udpout:127.0.0.1:9", "--out", plan_out, "--timeout", "0.5")  # fmt: skip
        add(f"seed --plot={name}", "seed", "--start", "5,5,0", "--goal", "1,4", "--plot", png)
    for name, path in {"a-file": str(blocker), "under-a-file": str(blocker / "d"),
                       "proc": "/proc/rover-corpus"}.items():  # fmt: skip
        add(f"sim --out={name}", "sim", scenario, "--out", path, "--no-plot")
        add(f"replay --out={name}", "replay", str(CAR_LOG), "--map", CAR_MAP, "--out", path)
        add(f"sitl --state-dir={name}", *_replace(sitl, state, path), "--duration", "0.5")
    add("sitl --state-dir=/dev/zero", *_replace(sitl, state, "/dev/zero"), "--duration", "0.5")

    # -- a plan's geofence and rally points (read by `mission show` alone) -----------
    for name, section in PLAN_SECTIONS.items():
        bad_plan = root / f"section-{name}.plan"
        bad_plan.write_text(PLAN_JSON.replace('"rallyPoints": {}', section), encoding="utf-8")
        add(f"mission show .plan {name}", "mission", "show", str(bad_plan))
    add("mission show FILE=no suffix", "mission", "show", str(blocker))

    for key in ("zz" * 32, "12", "0" * 64, "nan"):
        add(f"signing set KEY={key[:8]}", "signing", "set", key, "--state-dir", state)

    # -- unknown options and commands ----------------------------------------------
    for command in ("sitl", "run", "sim", "replay", "board", "firmware build", "seed",
                    "mission upload", "mission download", "mission show", "monitor",
                    "signing show", "web",
                    "signing set", "signing reset"):  # fmt: skip
        add(f"{command} --bogus", *command.split(), "--bogus")
    add("campaign --bogus", "campaign", "x.toml", "--out", out, "--bogus")
    add("campaign --workers=0", "campaign", "x.toml", "--out", out, "--workers", "0")
    add("campaign compare one side", "campaign", "compare", out)
    add("campaign compare three", "campaign", "compare", out, out, out)
    add("campaign compare --out", "campaign", "compare", out, out, "--out", out)
    for name, line in RUNNERS.items():
        runner = root / f"runner-{name.replace(' ', '-').replace('*', 'x')}.toml"
        runner.write_text(RUNNER_CAMPAIGN.format(runner=line), encoding="utf-8")
        add(f"campaign runner={name}", "campaign", str(runner), "--out", out)
    add("tune --bogus", "tune", "x.toml", "--out", out, "--bogus")
    add("tune --workers=0", "tune", "x.toml", "--out", out, "--workers", "0")
    add("tune no --out", "tune", "x.toml")
    for name, table in TUNE_TABLES.items():
        tune = root / f"tune-{name}.toml"
        tune.write_text(TUNE_CAMPAIGN + table, encoding="utf-8")
        add(f"tune [tune] {name}", "tune", str(tune), "--out", out)
    add("no command", "frobnicate")
    add("firmware build --board=uno", "firmware", "build", "--board", "uno")

    # -- a stdout closed by its reader (`| head -1`): real processes only ----------
    short = _scenario_with(root, "short", mission=str(plan), extra="[run]\ntime_limit_s = 2.0\n")
    for name, argv in (
        ("rover --help", ("--help",)),
        ("rover sim --help", ("sim", "--help")),
        ("seed", ("seed", "--start", "5,5,0", "--goal", "1,4")),
        ("sim", ("sim", short, "--out", str(root / "piped"), "--no-plot")),
    ):
        add(f"{name} | closed stdout", *argv, subprocess_only=True, close_stdout=True)
    return cases


def _unwritable(root: Path, kind: str, suffix: str) -> str:
    """An output path named ``*suffix`` that cannot be written, of ``kind``."""
    if kind == "missing-dir":
        return str(root / "no-such-dir" / f"x{suffix}")
    if kind == "directory":
        path = root / f"a-directory{suffix}"
        path.mkdir(exist_ok=True)
        return str(path)
    if kind == "under-a-file":
        return str(root / "a-file" / f"x{suffix}")
    return f"/proc/rover-corpus/x{suffix}"


def _state_dir_holding(root: Path, kind: str) -> str:
    """A state directory whose ``signing.json`` is a bad file of ``kind``."""
    state = root / f"state-with-{kind}"
    if not state.exists():
        state.mkdir()
        bad = _bad_file(state, kind, ".json", PLAN_TEXT)
        target = state / "signing.json"
        if bad == "/dev/zero":
            target.symlink_to(bad)
        else:
            os.rename(bad, target)
    return str(state)


def _replace(argv: tuple[str, ...], old: str, new: str) -> tuple[str, ...]:
    return tuple(new if a == old else a for a in argv)


# ---------------------------------------------------------------------------------------
# Judging


_BARE_EXCEPTION = re.compile(r"^\w+(Error|Exception): ", re.MULTILINE)


def problems(case: Case, code: int | None, stderr: str) -> list[str]:
    """What is wrong with how ``case`` ended: "hang", "traceback", "lines", "code"."""
    if code is None:
        return ["hang"]
    found: list[str] = []
    if "Traceback" in stderr or _BARE_EXCEPTION.search(stderr):
        found.append("traceback")
    if case.close_stdout:
        if stderr.strip():
            found.append("lines")
        return found
    if code != 2:
        found.append("code")
    if not one_line(stderr):
        found.append("lines")
    return found


def one_line(stderr: str) -> bool:
    """One line starting with ``rover``, or argparse's usage lines and one error line."""
    lines = stderr.splitlines()
    if len(lines) == 1:
        return lines[0].startswith("rover")
    if len(lines) >= 2 and lines[0].startswith("usage: rover"):
        rest = lines[1:-1]
        # the usage block's continuation lines are indented
        return all(line.startswith(" ") for line in rest) and lines[-1].startswith("rover")
    return False


# ---------------------------------------------------------------------------------------
# As real processes


def run_case(case: Case, cwd: Path, timeout_s: float) -> Outcome:
    """``python -m rover`` with the case's arguments, killed after ``timeout_s``."""
    env = dict(os.environ, PYTHONPATH=str(REPO), MPLBACKEND="Agg")
    start = time.monotonic()
    with tempfile.TemporaryFile() as err:
        process = subprocess.Popen(
            [sys.executable, "-m", "rover", *case.argv],
            cwd=cwd,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE if case.close_stdout else subprocess.DEVNULL,
            stderr=err,
        )
        if case.close_stdout:
            assert process.stdout is not None
            process.stdout.close()  # the reader is gone before the first line
        try:
            code: int | None = process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
            code = None
        err.seek(0)
        stderr = err.read().decode("utf-8", "replace")
    return Outcome(case=case, code=code, stderr=stderr, wall_s=time.monotonic() - start)


def run_cases(
    cases: Sequence[Case], cwd: Path, timeout_s: float, workers: int = 2
) -> Iterator[Outcome]:
    with ThreadPoolExecutor(max_workers=workers) as pool:
        yield from pool.map(lambda case: run_case(case, cwd, timeout_s), cases)


def run_corpus(timeout_s: float = 20.0, *, workers: int = 2) -> CorpusResult:
    """The whole corpus as real processes, a timeout each, ``workers`` at a time."""
    start = time.monotonic()
    tracebacks: list[str] = []
    hangs: list[str] = []
    lines: list[str] = []
    codes: list[str] = []
    failures: list[tuple[str, int | None, str]] = []
    with tempfile.TemporaryDirectory(prefix="rover-corpus-") as tmp:
        root = Path(tmp)
        cases = make_cases(root / "inputs")
        for outcome in run_cases(cases, root, timeout_s, workers):
            found = problems(outcome.case, outcome.code, outcome.stderr)
            name = outcome.case.name
            if found:
                last = (outcome.stderr.strip().splitlines() or [""])[-1]
                failures.append((name, outcome.code, last[:200]))
            for kind, into in (
                ("hang", hangs),
                ("traceback", tracebacks),
                ("lines", lines),
                ("code", codes),
            ):
                if kind in found:
                    into.append(name)
    return CorpusResult(
        cases=len(cases),
        tracebacks=tuple(tracebacks),
        hangs=tuple(hangs),
        not_one_line=tuple(lines),
        wrong_exit_code=tuple(codes),
        wall_s=time.monotonic() - start,
        failures=tuple(failures),
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--timeout", type=float, default=20.0, help="seconds per case")
    parser.add_argument("--workers", type=int, default=2, help="cases run at once")
    parser.add_argument("--list", action="store_true", help="print the cases and stop")
    args = parser.parse_args(argv)
    if args.list:
        with tempfile.TemporaryDirectory() as tmp:
            for case in make_cases(Path(tmp)):
                print(f"{case.name}: rover {' '.join(case.argv)}")
        return 0
    result = run_corpus(args.timeout, workers=args.workers)
    print(f"bad-input corpus: {result.cases} cases as real processes in {result.wall_s:.0f} s")
    for label, names in (
        ("tracebacks", result.tracebacks),
        ("hangs", result.hangs),
        ("stderr not one line", result.not_one_line),
        ("exit code not 2", result.wrong_exit_code),
    ):
        print(f"  {label:22s} {len(names):4d}   (target 0)")
    for name, code, last in result.failures:
        print(f"  failed: {name} (exit {code}): {last}")
    return 0 if result.ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
