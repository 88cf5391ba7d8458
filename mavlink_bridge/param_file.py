"""Parameter files: the store's values as one JSON object ``{name: value}``.

Theory of operation
-------------------
:func:`save_params` writes every parameter, sorted by name, one per line, so the file
is complete (it does not depend on the defaults of the firmware that reads it) and
diffs well; integer parameters are written as JSON integers. The write is atomic
(:func:`autopilot.storage.atomic_write_text`): after a crash the file holds the old
values or the new ones.

:func:`load_params` applies each entry through the store's checks, one by one. An entry
the store does not know (a firmware update may retire a name) or refuses (out of
range, not a number) is skipped with a warning and the others still load; nothing
there raises. A missing file loads nothing. A file that cannot be read (read through
:mod:`autopilot.files`: a device, a FIFO or one above its size limit is refused without
reading it), is not UTF-8 or is not a JSON object raises ``ValueError`` naming the
file, and the store is left untouched: the caller decides whether to run on defaults.
"""

from __future__ import annotations

import json
from pathlib import Path

from autopilot.files import FileLoadError, read_text
from autopilot.parameters import RENAMED, ParameterError, ParameterStore, ParamType
from autopilot.storage import atomic_write_text

__all__ = ["format_params", "load_params", "save_params"]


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
