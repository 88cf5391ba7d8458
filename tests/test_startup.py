"""A command that runs no vehicle imports no numerics (issue 15, "Startup").

Each probe runs ``rover.cli.main(argv)`` in a fresh interpreter and reports which of
the heavy packages ended up in ``sys.modules``: numpy, scipy, matplotlib and filterpy
(the estimator's and the plots' dependencies, most of a second and most of the memory
of a start), pyproj, and pymavlink's dialect. ``rover --help``, every ``rover CMD
--help``, ``rover mission show`` and ``rover signing show`` must import none of them;
the time and memory they take are the bench's (``python -m bench.startup``), not a
test's. The probe itself is checked on a command that does import numpy, so that a
probe that saw nothing could not pass these tests.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from rover.cli import COMMANDS, build_parser

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parent.parent
#: What a command that runs no vehicle must not import.
HEAVY = ("numpy", "scipy", "matplotlib", "filterpy", "pyproj", "pymavlink.dialects")
WAYPOINTS = ROOT / "tests" / "data" / "sitl_short.waypoints"
TIMEOUT_S = 60.0

PROBE = """
import json, sys
heavy = json.loads(sys.argv[1])
argv = json.loads(sys.argv[2])
import rover.cli
try:
    code = rover.cli.main(argv)
except SystemExit as exc:
    code = exc.code
sys.stdout.flush()
print("\\nPROBE " + json.dumps({
    "code": code, "loaded": sorted(name for name in heavy if name in sys.modules),
}))
"""


def probe(
    argv: list[str], *, setup: str = "", watch: tuple[str, ...] = HEAVY
) -> tuple[object, list[str], str]:
    """Exit code, which of the ``watch`` modules were loaded and stdout of ``rover ARGV``
    in a new interpreter (``setup`` runs before the command: the probe's own check)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    env["COLUMNS"] = "100"
    done = subprocess.run(
        [sys.executable, "-c", setup + PROBE, json.dumps(watch), json.dumps(argv)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
        check=False,
    )
    out, _, result = done.stdout.rpartition("\nPROBE ")
    assert result, f"no probe result; stderr: {done.stderr}"
    report = json.loads(result)
    return report["code"], report["loaded"], out


def _commands() -> list[list[str]]:
    """Every command and subcommand of ``rover --help``, as argv prefixes."""
    parser = build_parser()
    (action,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    found: list[list[str]] = []
    for name, sub in action.choices.items():
        found.append([name])
        for nested in sub._actions:
            if isinstance(nested, argparse._SubParsersAction):
                found.extend([name, subcommand] for subcommand in nested.choices)
    return found


def test_the_probe_sees_an_import() -> None:
    code, loaded, _ = probe(["--help"], setup="import sitl.scenario\n")
    assert code == 0
    assert "numpy" in loaded


def test_rover_help_imports_no_numerics() -> None:
    code, loaded, out = probe(["--help"])
    assert code == 0
    assert "mission" in out and "signing" in out
    assert loaded == []


@pytest.mark.parametrize("command", _commands(), ids=" ".join)
def test_each_commands_help_imports_no_numerics(command: list[str]) -> None:
    code, loaded, out = probe([*command, "--help"])
    assert code == 0
    assert out.startswith(f"usage: rover {' '.join(command)}")
    assert loaded == []


def test_mission_show_imports_no_numerics_and_no_dialect() -> None:
    code, loaded, out = probe(["mission", "show", str(WAYPOINTS)])
    assert code == 0
    assert out.startswith(f"{WAYPOINTS.name}: ")
    assert "NAV_WAYPOINT" in out
    assert loaded == []


def test_signing_show_imports_no_numerics(tmp_path: Path) -> None:
    code, loaded, out = probe(["signing", "show", "--state-dir", str(tmp_path)])
    assert code == 0
    assert "off" in out
    assert loaded == []


def test_an_unknown_scenario_imports_no_numerics(tmp_path: Path) -> None:
    code, loaded, _ = probe(["sim", str(tmp_path / "nowhere.toml")])
    assert code == 2
    assert loaded == []


def test_the_constants_kept_for_the_help_agree_with_their_owners() -> None:
    """The help shows them without importing their modules; the values must not drift."""
    from mavlink_bridge.clients import mission_client
    from mavlink_bridge.links import links
    from mavlink_bridge.node import state_dir
    from rover import client_shell, options, sitl_cmd

    assert sitl_cmd.DEFAULT_MAX_CLIENTS == links.DEFAULT_MAX_CLIENTS
    assert state_dir.PLAN_NAMES == mission_client.PLAN_NAMES
    assert client_shell.GCS_SYSTEM == options.GCS_SYSTEM == 255


@pytest.mark.parametrize(
    "argv", [["mission", "show", str(WAYPOINTS)], ["sim", "nowhere.toml"]], ids=" ".join
)
def test_a_command_imports_the_module_of_no_other_command(argv: list[str]) -> None:
    others = tuple(f"rover.{name}_cmd" for name in COMMANDS if name != argv[0])
    code, loaded, _ = probe(argv, watch=others)
    assert code in (0, 2)
    assert loaded == []
    _, loaded, _ = probe(["--help"], watch=others)
    assert loaded == sorted(others)  # the whole line still lists (and imports) them all


def test_sitl_without_the_web_station_does_not_import_it(tmp_path: Path) -> None:
    """``--no-web``: the command line is checked (and here refused, on its scenario)
    without the web station's server and aiohttp, most of a second of a start."""
    argv = ["sitl", "--no-web", "--scenario", str(tmp_path / "nowhere.toml")]
    code, loaded, _ = probe(argv, watch=("aiohttp", "webstation.server"))
    assert code == 2
    assert loaded == []
