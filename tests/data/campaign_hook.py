"""The hook of campaign_faults.toml: replicate 0 raises, replicate 1 never returns.

Hooks run in the Dask worker on each run's scenario (docs/campaigns.md, ``hook``).
"""

from typing import Any


def faults(scenario: Any, spec: dict[str, Any]) -> Any:
    if spec["replicate"] == 0:
        raise RuntimeError("the hook refuses replicate 0")
    if spec["replicate"] == 1:
        while True:  # a run that hangs: only the wall limit ends it
            pass
    return scenario


def stuck(scenario: Any, spec: dict[str, Any]) -> Any:
    """campaign_stuck.toml: replicate 0 blocks in C code (a sleep no exception
    interrupts), replicate 1 asks for more memory than any machine has."""
    if spec["replicate"] == 0:
        import time

        time.sleep(3600)
    if spec["replicate"] == 1:
        bytearray(2**62)
    return scenario
