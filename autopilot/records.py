"""Faster construction for the frozen records made every control cycle.

:func:`fast_init` gives a ``@dataclass(frozen=True, slots=True)`` an ``__init__`` that
stores each field through its slot's descriptor (the same object, about a third of
the cost); :func:`fast_maker` makes a function that builds the record in less than
half that (``python -m bench.record_cost``). Records with ``__post_init__`` or default
factories are refused. See docs/architecture.md, the records.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, TypeVar

T = TypeVar("T")


def fast_init(cls: type[T]) -> type[T]:
    """Give the frozen, slotted, keyword-only dataclass ``cls`` a faster ``__init__``."""
    fields = _record_fields(cls)
    namespace: dict[str, Any] = {}
    args: list[str] = []
    body: list[str] = []
    for f in fields:
        if f.default is dataclasses.MISSING:
            args.append(f.name)
        else:
            namespace[f"_default_{f.name}"] = f.default
            args.append(f"{f.name}=_default_{f.name}")
        namespace[f"_set_{f.name}"] = getattr(cls, f.name).__set__
        body.append(f"    _set_{f.name}(self, {f.name})\n")
    signature = f"self, *, {', '.join(args)}" if args else "self"
    source = f"def __init__({signature}):\n" + ("".join(body) or "    pass\n")
    exec(source, namespace)
    init = namespace["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    init.__module__ = cls.__module__
    init.__doc__ = cls.__init__.__doc__
    init.__annotations__ = dict(cls.__init__.__annotations__)
    setattr(cls, "__init__", init)  # noqa: B010 - mypy refuses assigning to a method
    return cls


def fast_maker(cls: type[T]) -> Callable[..., T]:
    """A function that makes a ``cls`` (as :func:`fast_init` takes) from all its fields.

    For the records a loop makes every cycle, faster than even a :func:`fast_init`
    ``__init__`` (the more so the more fields): each field is a plain store into an
    instance of a class with the same slots, which is then given ``cls`` as its class
    (CPython allows that between classes of the same layout). The same object
    ``cls(...)`` makes, frozen from then on. Every field must be given by keyword,
    defaults included.
    """
    fields = _record_fields(cls)
    if cls.__bases__ != (object,):
        raise TypeError(f"{cls.__name__} must derive from object alone")
    names = [f.name for f in fields]
    twin = type(f"{cls.__name__}Fill", (), {"__slots__": cls.__dict__["__slots__"]})
    namespace: dict[str, Any] = {"_new": object.__new__, "_twin": twin, "_cls": cls}
    signature = f"*, {', '.join(names)}" if names else ""
    stores = "".join(f"    record.{name} = {name}\n" for name in names)
    source = (
        f"def make({signature}):\n"
        "    record = _new(_twin)\n"
        f"{stores}"
        "    record.__class__ = _cls\n"
        "    return record\n"
    )
    exec(source, namespace)
    make: Callable[..., T] = namespace["make"]
    make.__name__ = make.__qualname__ = f"make_{cls.__name__}"
    make.__module__ = cls.__module__
    return make


def _record_fields(cls: type[Any]) -> tuple[dataclasses.Field[Any], ...]:
    """The fields of a frozen, slotted, keyword-only dataclass with nothing else to run."""
    params = getattr(cls, "__dataclass_params__", None)
    if params is None or not params.frozen or "__slots__" not in cls.__dict__:
        raise TypeError(f"{cls.__name__} is not a frozen dataclass with slots")
    if hasattr(cls, "__post_init__"):
        raise TypeError(f"{cls.__name__} has a __post_init__: its own __init__ must run it")
    fields = dataclasses.fields(cls)
    if len(fields) != len(cls.__dataclass_fields__):
        raise TypeError(f"{cls.__name__} has init-only or class variables")
    for f in fields:
        if not f.init:
            raise TypeError(f"{cls.__name__}.{f.name} is not an __init__ field")
        if f.default_factory is not dataclasses.MISSING:
            raise TypeError(f"{cls.__name__}.{f.name} has a default factory")
        if not f.kw_only:
            raise TypeError(f"{cls.__name__}.{f.name} is not keyword-only")
    return fields
