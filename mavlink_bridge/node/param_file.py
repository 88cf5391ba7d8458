"""Parameter files: the store's values as one JSON object ``{name: value}``, and ``.parm`` files.

:func:`save_params` and :func:`load_params` keep ``params.json``; :func:`read_parm` and
:func:`read_parm_files` read ArduPilot's ``.parm`` format for ``--param-file``. What each
accepts and refuses is in docs/architecture.md (parameter files).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

from autopilot.files import FileLoadError, read_text
from autopilot.parameters import RENAMED, ParameterError, ParameterStore, ParamType
from autopilot.storage import atomic_write_text

__all__ = [
    "ParmFileError",
    "format_params",
    "load_params",
    "read_parm",
    "read_parm_files",
    "save_params",
]


def format_params(store: ParameterStore) -> str:
    """The text :func:`save_params` writes."""
    values: dict[str, float | int] = {}
    for spec in sorted(store.specs, key=lambda s: s.name):
        value = store[spec.name]
        values[spec.name] = value if spec.type is ParamType.REAL32 else int(value)
    return json.dumps(values, indent=1, allow_nan=False) + "\n"


def save_params(path: Path, store: ParameterStore) -> None:
    """Write every value of ``store`` to ``path``, atomically (``OSError`` on failure)."""
    atomic_write_text(Path(path), format_params(store))


def load_params(path: Path, store: ParameterStore) -> list[str]:
    """Apply the values saved in ``path`` to ``store``; return a warning per skipped entry."""
    path = Path(path)
    if not path.exists() and not path.is_symlink():
        return []  # nothing saved yet: the defaults stand
    try:  # a regular file of bounded size, UTF-8: never a device or a FIFO
        text = read_text(path, "parameters")
    except FileLoadError as error:
        raise ValueError(f"cannot read parameter file {error}") from None
    duplicates: list[str] = []

    def pairs(items: list[tuple[str, object]]) -> dict[str, object]:
        seen: dict[str, object] = {}
        for key, value in items:
            if key in seen:
                duplicates.append(key)
            seen[key] = value
        return seen

    try:
        data: object = json.loads(text, object_pairs_hook=pairs)
    except json.JSONDecodeError as error:
        raise ValueError(f"parameter file {path} is not valid JSON: {error}") from error
    if not isinstance(data, dict):
        raise ValueError(f"parameter file {path} must hold a JSON object of name: value")

    warnings = [
        f"{path}: {name} appears more than once; the last value is used" for name in duplicates
    ]
    for name, value in data.items():
        if name not in store and name in RENAMED:
            if RENAMED[name] in data:
                continue  # the file has the new name as well: that one holds
            name = RENAMED[name]
        if name not in store:
            warnings.append(f"{path}: unknown parameter {name} ignored")
            continue
        if not isinstance(value, int | float) or isinstance(value, bool):
            warnings.append(f"{path}: {name} = {value!r} is not a number; left at {store[name]:g}")
            continue
        try:
            store.set(name, value)
        except ParameterError as error:
            warnings.append(f"{path}: {error}; left at {store[name]:g}")
        except OverflowError:  # an integer too large for a float
            warnings.append(f"{path}: {name} is too large; left at {store[name]:g}")
    return warnings


class ParmFileError(ValueError):
    """A ``.parm`` file that cannot be applied; the message names the file and line."""


def read_parm(path: Path) -> list[tuple[int, str, float]]:
    """The ``(line number, name, value)`` entries of a ``.parm`` file, in file order."""
    path = Path(path)
    try:
        text = read_text(path, "parameters")
    except FileLoadError as error:
        raise ParmFileError(f"cannot read {error}") from None
    entries: list[tuple[int, str, float]] = []
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].replace(",", " ").split()
        if not line:
            continue
        if len(line) != 2:
            raise ParmFileError(f"{path}:{number}: expected NAME VALUE, not {raw.strip()!r}")
        name, value = line
        try:
            number_value = float(value)
        except ValueError:
            raise ParmFileError(f"{path}:{number}: {name}: {value!r} is not a number") from None
        entries.append((number, name, number_value))
    return entries


def read_parm_files(
    paths: Sequence[Path], store: ParameterStore
) -> tuple[dict[str, float], list[str]]:
    """The values of the ``.parm`` files ``paths`` (a later file over an earlier one),
    each checked as ``store`` would store it but none set, and a warning per unknown name."""
    warnings: list[str] = []
    values: dict[str, float] = {}
    for path in paths:
        for number, name, value in read_parm(path):
            name = RENAMED.get(name, name) if name not in store else name
            if name not in store:
                warnings.append(f"{path}:{number}: unknown parameter {name} ignored")
                continue
            try:
                values[name] = store.coerce(name, value)
            except ParameterError as error:
                raise ParmFileError(f"{path}:{number}: {error}") from None
    return values, warnings
