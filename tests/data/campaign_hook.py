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
