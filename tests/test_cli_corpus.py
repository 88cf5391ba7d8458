"""Every ``rover`` command with each kind of bad input: one line, exit code 2, no traceback.

The cases are :mod:`bench.bad_input`'s (the bench runs all of them as real processes);
here they run in-process through :func:`rover.cli.main`, each under a watchdog (a
case still running after a few seconds is a hang, and fails), and the ones only a
real process can show (a stdout closed by its reader, a FIFO) run as subprocesses
with a timeout.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import signal
import tempfile
import traceback
from collections.abc import Iterator
from pathlib import Path
from types import FrameType

import pytest

from bench.bad_input import Case, make_cases, one_line, problems, run_case
from rover.cli import build_parser, main

#: A case in-process gets this long (wall seconds) before it counts as a hang.
WATCHDOG_S = 20.0
SUBPROCESS_TIMEOUT_S = 60.0


def _names() -> list[str]:
    with tempfile.TemporaryDirectory() as tmp:
        return [case.name for case in make_cases(Path(tmp))]


NAMES = _names()
IN_PROCESS = [n for n in NAMES if not n.endswith("| closed stdout")]
#: Real processes in the quick run: the issue's `| head -1` and a FIFO never opened.
QUICK_SUBPROCESS = ["sim | closed stdout", "sim [mission] file=fifo"]
SLOW_SUBPROCESS = [
    "rover --help | closed stdout",
    "rover sim --help | closed stdout",
    "seed | closed stdout",
    "sitl --firmware=fifo",
    "replay --reference=fifo",
]


@pytest.fixture(scope="module")
def corpus(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Case]:
    root = tmp_path_factory.mktemp("corpus")
    return {case.name: case for case in make_cases(root / "inputs")}


class Hang(BaseException):
    """Raised by the watchdog in the case's own thread (not an Exception: nothing in the
    command under test may catch it)."""


@contextlib.contextmanager
def watchdog(seconds: float) -> Iterator[None]:
    def fire(signum: int, frame: FrameType | None) -> None:
        raise Hang

    previous = signal.signal(signal.SIGALRM, fire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def run_in_process(case: Case) -> tuple[int | None, str]:
    """The exit code (None: a hang) and stderr of ``rover.cli.main(case.argv)``."""
    err, out = io.StringIO(), io.StringIO()
    code: int | None
    try:
        with watchdog(WATCHDOG_S), contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
            try:
                code = main(list(case.argv))
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else 1
    except Hang:
        code = None
    except Exception:  # reaching here is the failure the corpus looks for
        err.write("Traceback (in-process)\n" + traceback.format_exc())
        code = 99
    return code, err.getvalue()


@pytest.mark.parametrize("name", IN_PROCESS)
def test_bad_input_in_process(
    corpus: dict[str, Case], name: str, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.chdir(tmp_path)  # any default output directory lands here
    monkeypatch.setenv("MPLBACKEND", "Agg")
    case = corpus[name]
    code, stderr = run_in_process(case)
    assert problems(case, code, stderr) == [], f"exit {code}, stderr:\n{stderr}"


def _subprocess(corpus: dict[str, Case], name: str, tmp_path: Path) -> None:
    case = corpus[name]
    outcome = run_case(case, tmp_path, SUBPROCESS_TIMEOUT_S)
    found = problems(case, outcome.code, outcome.stderr)
    assert found == [], f"exit {outcome.code}, stderr:\n{outcome.stderr}"


@pytest.mark.slow
@pytest.mark.parametrize("name", QUICK_SUBPROCESS)
def test_bad_input_as_a_process(corpus: dict[str, Case], name: str, tmp_path: Path) -> None:
    _subprocess(corpus, name, tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("name", SLOW_SUBPROCESS)
def test_more_bad_input_as_a_process(corpus: dict[str, Case], name: str, tmp_path: Path) -> None:
    _subprocess(corpus, name, tmp_path)


def test_every_command_is_in_the_corpus(corpus: dict[str, Case]) -> None:
    """A command added to `rover --help` without bad-input cases fails here."""
    parser = build_parser()
    actions = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    assert len(actions) == 1
    covered = {case.argv[0] for case in corpus.values()}
    covered_pairs = {case.argv[:2] for case in corpus.values()}
    for command, sub in actions[0].choices.items():
        assert command in covered, f"rover {command} has no case in bench/bad_input.py"
        nested = [a for a in sub._actions if isinstance(a, argparse._SubParsersAction)]
        for action in nested:
            for subcommand in action.choices:
                assert (command, subcommand) in covered_pairs, f"rover {command} {subcommand}"


def test_every_kind_of_bad_input_is_tried(corpus: dict[str, Case]) -> None:
    names = "\n".join(corpus)
    for fragment in (
        "=missing",
        "=directory",
        "=dev-zero",
        "=fifo",
        "=empty",
        "=garbage",
        "=huge",
        "=non-utf8",
        "=wrong-kind",
        "=nan",
        "=inf",
        "=1e308",
        "=-1",
        "=99999999999999999999999",
        "--loop-stats=missing-dir",
        "--out=proc",
        "--bogus",
        "| closed stdout",
    ):
        assert fragment in names, fragment


@pytest.mark.parametrize(
    ("stderr", "ok"),
    [
        ("rover sim: error: x: is a directory\n", True),
        ("usage: rover sim [-h]\nrover sim: error: argument --seed: must be\n", True),
        ("usage: rover replay [-h]\n              [--map M]\nrover replay: error: x\n", True),
        ("", False),
        ("rover sim: error: one\nrover sim: error: two\n", False),
        ("Traceback (most recent call last):\n  File ...\nValueError: x\n", False),
    ],
)
def test_the_judge(stderr: str, ok: bool) -> None:
    """The corpus' own judge: it must be able to fail."""
    assert one_line(stderr) is ok
    case = Case(name="x", argv=("sim",))
    assert (problems(case, 2, stderr) == []) is ok
    assert problems(case, None, "") == ["hang"]
    assert "code" in problems(case, 0, "rover sim: error: x\n")
    assert "traceback" in problems(case, 2, "Traceback (most recent call last):\n")
