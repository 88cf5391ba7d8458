"""``rover tune``: Optuna searches a campaign's swept parameters for the best objective.

A tune file is a campaign file (:mod:`campaign.spec`) with a ``[tune]`` table; its
``[sweep]`` is the search space. Optuna's ask-and-tell interface, in the client, asks
batches of trials whose runs go to the cluster through
:func:`campaign.client.run_campaign`; the results are ``DIR/trials.csv`` and the best
trial's parameters in ``DIR/tuned.parm``.

See docs/campaigns.md, "Tuning: rover tune".
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from autopilot.storage import atomic_write_text
from campaign.spec import (
    Axis,
    Campaign,
    CampaignError,
    Run,
    Scalar,
    canonical_json,
    iter_runs,
    key_kind,
    parse_campaign,
    read_toml,
    sha256_text,
)

#: The metrics an objective or a requirement may name (numeric keys of metrics.json).
METRICS = frozenset(
    {
        "completed",
        "collisions",
        "waypoints_reached",
        "duration_s",
        "xtrack_rms_m",
        "xtrack_max_m",
        "path_length_m",
        "planned_path_m",
        "extra_path_pct",
        "min_clearance_m",
        "gps_pos_rmse_m",
        "ekf_pos_rmse_m",
        "pose_pos_rmse_m",
        "heading_rmse_deg",
        "time_stopped_s",
    }
)
MAX_TRIALS = 10_000
MAX_BATCH = 1_024
DEFAULT_BATCH = 4
SAMPLERS = ("tpe", "random")
#: Significant digits of a value drawn from a continuous range (what runs, and what the
#: .parm file says, are the same number).
DIGITS = 6
TRIALS_CSV = "trials.csv"
PARM = "tuned.parm"
_TUNE_KEYS = frozenset({"trials", "batch", "minimize", "maximize", "require", "sampler"})


@dataclass(frozen=True, slots=True, kw_only=True)
class Requirement:
    metric: str
    low: float | None
    high: float | None

    def violation(self, mean: float | None) -> float:
        """Positive when ``mean`` is outside the bound (Optuna's constraint convention)."""
        if mean is None or not math.isfinite(mean):
            return 1.0
        if self.low is not None and mean < self.low:
            return self.low - mean
        if self.high is not None and mean > self.high:
            return mean - self.high
        return 0.0

    def text(self) -> str:
        parts = []
        if self.low is not None:
            parts.append(f"mean {self.metric} ≥ {self.low:g}")
        if self.high is not None:
            parts.append(f"mean {self.metric} ≤ {self.high:g}")
        return " and ".join(parts)


@dataclass(frozen=True, slots=True, kw_only=True)
class Tune:
    """A tune file: the campaign it varies and how to search it."""

    campaign: Campaign
    data: Mapping[str, Any]
    trials: int
    batch: int
    metric: str
    direction: Literal["minimize", "maximize"]
    requirements: tuple[Requirement, ...]
    sampler: str
    sha256: str

    @property
    def axes(self) -> tuple[Axis, ...]:
        return self.campaign.axes

    @property
    def runs_per_trial(self) -> int:
        return len(self.campaign.scenarios) * self.campaign.runs


@dataclass(slots=True)
class Trial:
    """One trial's values and, once its runs are in, its result."""

    number: int
    values: dict[str, Scalar]
    run_ids: list[str]
    value: float | None = None
    constraints: tuple[float, ...] = ()
    ok_runs: int = 0
    means: dict[str, float | None] = dataclasses.field(default_factory=dict)

    @property
    def feasible(self) -> bool:
        return self.value is not None and all(c <= 0.0 for c in self.constraints)


def load_tune(path: Path) -> Tune:
    """Read and check a tune file; :class:`CampaignError` (one line) on any problem."""
    return parse_tune(read_toml(path), path)


def parse_tune(data: Mapping[str, Any], path: Path) -> Tune:
    where = str(path)

    def fail(place: str, message: str) -> CampaignError:
        return CampaignError(f"{where}: {place}: {message}")

    head = data.get("tune")
    if head is None:
        raise fail("[tune]", "table is required (trials, minimize or maximize, require)")
    if not isinstance(head, dict):
        raise fail("[tune]", "must be a table")
    unknown = sorted(set(head) - _TUNE_KEYS)
    if unknown:
        allowed = ", ".join(sorted(_TUNE_KEYS))
        raise fail("[tune]", f"unknown key {unknown[0]!r} (allowed: {allowed})")
    rest = {k: v for k, v in data.items() if k != "tune"}
    campaign = parse_campaign(rest, path)
    if not campaign.axes:
        raise fail("[sweep]", "a tune needs at least one swept key to search")
    trials = head.get("trials")
    if isinstance(trials, bool) or not isinstance(trials, int) or not 1 <= trials <= MAX_TRIALS:
        raise fail("[tune] trials", f"must be an integer in [1, {MAX_TRIALS}], got {trials!r}")
    batch = head.get("batch", DEFAULT_BATCH)
    if isinstance(batch, bool) or not isinstance(batch, int) or not 1 <= batch <= MAX_BATCH:
        raise fail("[tune] batch", f"must be an integer in [1, {MAX_BATCH}], got {batch!r}")
    goals = [k for k in ("minimize", "maximize") if k in head]
    if len(goals) != 1:
        raise fail("[tune]", "needs exactly one of minimize = METRIC or maximize = METRIC")
    direction: Literal["minimize", "maximize"] = (
        "minimize" if goals[0] == "minimize" else "maximize"
    )
    metric = _metric(head[direction], fail, f"[tune] {direction}")
    sampler = head.get("sampler", "tpe")
    if sampler not in SAMPLERS:
        raise fail("[tune] sampler", f"must be one of {', '.join(SAMPLERS)}, got {sampler!r}")
    require = head.get("require", {})
    if not isinstance(require, dict):
        raise fail("[tune] require", "must be a table of METRIC = { min = ..., max = ... }")
    requirements = []
    for name, bound in require.items():
        place = f"[tune.require] {name}"
        _metric(name, fail, place)
        if not isinstance(bound, dict) or not bound or not set(bound) <= {"min", "max"}:
            raise fail(place, "must be { min = NUMBER }, { max = NUMBER } or both")
        for side in bound.values():
            if isinstance(side, bool) or not isinstance(side, int | float):
                raise fail(place, f"bounds must be numbers, got {side!r}")
            if not math.isfinite(side):
                raise fail(place, f"bounds must be finite, got {side!r}")
        low, high = bound.get("min"), bound.get("max")
        if low is not None and high is not None and low > high:
            raise fail(place, f"min {low} is greater than max {high}")
        requirements.append(
            Requirement(
                metric=name,
                low=None if low is None else float(low),
                high=None if high is None else float(high),
            )
        )
    # Not the number of trials: the first trials of a longer tune are the same (the
    # batches and the sampler's seed are), so a tune goes on with more trials in its DIR.
    searched = {k: v for k, v in head.items() if k != "trials"}
    sha = sha256_text(canonical_json({"campaign": campaign.sha256, "tune": searched}))
    return Tune(
        campaign=campaign,
        data=rest,
        trials=trials,
        batch=batch,
        metric=metric,
        direction=direction,
        requirements=tuple(requirements),
        sampler=sampler,
        sha256=sha,
    )


def _metric(name: object, fail: Callable[[str, str], CampaignError], where: str) -> str:
    if not isinstance(name, str) or name not in METRICS:
        raise fail(where, f"unknown metric {name!r} (one of {', '.join(sorted(METRICS))})")
    return name


# ---------------------------------------------------------------------------------------
# Trials


def suggest(trial: Any, axis: Axis) -> Scalar:
    """The trial's value of ``axis``, as Optuna suggests it."""
    if axis.kind == "choice" or (axis.kind == "values" and not _ordered(axis.values)):
        choice: Scalar = trial.suggest_categorical(axis.key, list(axis.values))
        return choice
    if axis.kind == "values":  # a grid, or a list of numbers: an ordered choice
        if len(axis.values) == 1:
            return axis.values[0]
        ordered = sorted(axis.values)
        i = int(trial.suggest_int(f"{axis.key} (step)", 0, len(ordered) - 1))
        step_value: Scalar = ordered[i]
        return step_value
    if axis.integer:
        return int(trial.suggest_int(axis.key, int(axis.low), int(axis.high)))
    value = float(trial.suggest_float(axis.key, axis.low, axis.high))
    return min(max(float(f"{value:.{DIGITS}g}"), axis.low), axis.high)


def _ordered(values: Sequence[Scalar]) -> bool:
    return all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)


def trial_campaign(tune: Tune, values: Mapping[str, Scalar]) -> Campaign:
    """The campaign of one trial: the tune's, its values set, nothing swept."""
    data = {k: v for k, v in tune.data.items() if k != "sweep"}
    data["set"] = {**tune.data.get("set", {}), **values}
    return parse_campaign(data, tune.campaign.path)


def trial_runs(tune: Tune, number: int, campaign: Campaign) -> list[Run]:
    """The trial's runs, indexed after those of the trials before it."""
    first = number * tune.runs_per_trial
    return [dataclasses.replace(run, index=first + run.index) for run in iter_runs(campaign)]


def reduce(tune: Tune, trial: Trial, rows: Mapping[str, Mapping[str, Any]]) -> None:
    """The trial's objective and constraints from its runs' rows."""
    mine = [rows[i] for i in trial.run_ids]
    ok = [r for r in mine if r.get("status") == "ok"]
    trial.ok_runs = len(ok)
    names = {tune.metric, *(q.metric for q in tune.requirements)}
    trial.means = {name: _mean(ok, name) for name in sorted(names)}
    failed = float(len(mine) - len(ok))
    trial.constraints = (
        failed,
        *(q.violation(trial.means[q.metric]) for q in tune.requirements),
    )
    value = trial.means[tune.metric]
    trial.value = value if ok and value is not None and math.isfinite(value) else None


def _mean(rows: Sequence[Mapping[str, Any]], name: str) -> float | None:
    values = [float(r[name]) for r in rows if r.get(name) is not None]
    return sum(values) / len(values) if values else None


def best(tune: Tune, trials: Sequence[Trial]) -> Trial | None:
    """The feasible trial with the best objective (the first on a tie), or None."""
    feasible = [t for t in trials if t.feasible]
    if not feasible:
        return None
    sign = 1.0 if tune.direction == "minimize" else -1.0
    return min(feasible, key=lambda t: (sign * (t.value or 0.0), t.number))


def make_study(tune: Tune) -> Any:
    """An in-memory Optuna study with the seeded sampler (the constraints are set on
    each trial: :func:`tell`)."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    seed = tune.campaign.seed % 2**32
    if tune.sampler == "random":
        sampler: Any = optuna.samplers.RandomSampler(seed=seed)
    else:
        sampler = optuna.samplers.TPESampler(seed=seed)
    return optuna.create_study(direction=tune.direction, sampler=sampler)


def ask(study: Any, tune: Tune, number: int) -> tuple[Any, Trial, Campaign]:
    handle = study.ask()
    values = {axis.key: suggest(handle, axis) for axis in tune.axes}
    campaign = trial_campaign(tune, values)
    runs = trial_runs(tune, number, campaign)
    return handle, Trial(number=number, values=values, run_ids=[r.run_id for r in runs]), campaign


def tell(study: Any, tune: Tune, handle: Any, trial: Trial) -> None:
    from optuna.trial import TrialState

    names = ["failed runs", *(f"require {q.metric}" for q in tune.requirements)]
    for name, value in zip(names, trial.constraints, strict=True):
        handle.set_constraint(name, value)
    if trial.value is None:
        study.tell(handle, state=TrialState.FAIL)
    else:
        study.tell(handle, trial.value)


def batches(tune: Tune) -> Iterator[range]:
    for first in range(0, tune.trials, tune.batch):
        yield range(first, min(first + tune.batch, tune.trials))


# ---------------------------------------------------------------------------------------
# Output


def _format(value: Scalar) -> str:
    if isinstance(value, float):
        return format(value, f".{DIGITS + 1}g")
    return str(value)


def describe_values(values: Mapping[str, Scalar]) -> str:
    return ", ".join(f"{k} = {_format(v)}" for k, v in values.items())


def trial_line(tune: Tune, trial: Trial) -> str:
    shown = "no ok run" if trial.value is None else f"{tune.metric} {trial.value:.4g}"
    state = "feasible" if trial.feasible else _why_not(tune, trial)
    return (
        f"trial {trial.number}: {describe_values(trial.values)}: {shown} "
        f"over {trial.ok_runs}/{len(trial.run_ids)} ok runs ({state})"
    )


def _why_not(tune: Tune, trial: Trial) -> str:
    reasons = []
    if trial.constraints and trial.constraints[0] > 0:
        reasons.append(f"{int(trial.constraints[0])} run(s) failed")
    for q, c in zip(tune.requirements, trial.constraints[1:], strict=True):
        if c > 0:
            mean = trial.means.get(q.metric)
            shown = "none" if mean is None else f"{mean:.4g}"
            reasons.append(f"not {q.text()} ({shown})")
    return "infeasible: " + "; ".join(reasons or ["no objective"])


def parm_text(tune: Tune, trial: Trial, total: int) -> str:
    """The best trial as an ArduPilot parameter file: ``NAME VALUE`` lines."""
    from autopilot.parameters import ParamType, default_store

    goal = f"{tune.direction} mean {tune.metric}"
    needs = "; ".join(q.text() for q in tune.requirements) or "none"
    lines = [
        f"# rover tune {tune.campaign.name}: trial {trial.number}, the best of {total}",
        f"# objective: {goal} = {trial.value:.6g} over {len(trial.run_ids)} runs; "
        f"requirements: {needs}",
    ]
    store = default_store()
    for key, value in trial.values.items():
        if key_kind(key) == "param":
            real = store.spec(key).type is ParamType.REAL32
            lines.append(f"{key} {_format(float(value) if real else int(value))}")
        else:
            lines.append(f"# {key} = {_format(value)} (a scenario field, not a parameter)")
    return "\n".join(lines) + "\n"


def trials_csv(tune: Tune, trials: Sequence[Trial]) -> str:
    keys = [axis.key for axis in tune.axes]
    means = sorted({tune.metric, *(q.metric for q in tune.requirements)})
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    means_header = [f"mean_{m}" for m in means]
    writer.writerow(["trial", *keys, "objective", *means_header, "ok_runs", "runs", "feasible"])
    for t in trials:
        writer.writerow(
            [
                t.number,
                *(_format(t.values[k]) for k in keys),
                "" if t.value is None else f"{t.value:.6g}",
                *("" if t.means.get(m) is None else f"{t.means[m]:.6g}" for m in means),
                t.ok_runs,
                len(t.run_ids),
                int(t.feasible),
            ]
        )
    return buffer.getvalue()


def write_outputs(out: Path, tune: Tune, trials: Sequence[Trial]) -> Trial | None:
    """``trials.csv`` always; ``tuned.parm`` when a trial is feasible. Returns the best."""
    atomic_write_text(out / TRIALS_CSV, trials_csv(tune, trials))
    found = best(tune, trials)
    if found is not None:
        atomic_write_text(out / PARM, parm_text(tune, found, len(trials)))
    else:
        (out / PARM).unlink(missing_ok=True)  # no best: no file that says otherwise
    return found


__all__: Sequence[str] = (
    "METRICS",
    "Trial",
    "Tune",
    "best",
    "load_tune",
    "parse_tune",
    "trial_campaign",
)
