"""``python -m rover``: the same command line as ``rover``."""

from rover.cli import run

run()
