"""The Hypothesis profiles of tests/conftest.py, through real pytest runs of a probe.

The probe records the examples Hypothesis gives it. Under ``ci`` (the default) two
runs get the same ones; under ``dev`` (chosen by ``--hypothesis-profile`` or by
``HYPOTHESIS_PROFILE``) two runs draw new ones.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

PROBE = """
import json, os
from hypothesis import given, settings, strategies as st

@settings(max_examples=30)
@given(st.integers(0, 2**62))
def test_probe(x):
    with open(os.environ["PROBE_OUT"], "a") as out:
        out.write(json.dumps(x) + "\\n")
"""


def examples(root: Path, run: int, *args: str, profile: str | None = None) -> list[int]:
    """The examples one pytest run of the probe was given."""
    out = root / f"examples-{run}.jsonl"
    env = {k: v for k, v in os.environ.items() if k != "HYPOTHESIS_PROFILE"}
    env["PROBE_OUT"] = str(out)
    if profile is not None:
        env["HYPOTHESIS_PROFILE"] = profile
    done = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *args, "test_probe.py"],
        capture_output=True,
        text=True,
        cwd=root,
        env=env,
        timeout=300,
        check=False,
    )
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    return [json.loads(line) for line in out.read_text().splitlines()]


@pytest.fixture
def probe(tmp_path: Path) -> Path:
    shutil.copy(Path(__file__).parent / "conftest.py", tmp_path / "conftest.py")
    (tmp_path / "test_probe.py").write_text(PROBE)
    return tmp_path


def test_ci_gives_the_same_examples_every_run(probe: Path) -> None:
    first = examples(probe, 1)
    assert len(first) >= 10
    assert examples(probe, 2) == first
    assert not (probe / ".hypothesis" / "examples").exists()  # no example database either


def test_dev_draws_new_examples_each_run(probe: Path) -> None:
    first = examples(probe, 1, "--hypothesis-profile", "dev")
    second = examples(probe, 2, "--hypothesis-profile", "dev")
    third = examples(probe, 3, profile="dev")
    assert len(set(first) | set(second) | set(third)) > len(set(first)) + 10
