"""A faster ``__init__`` for the frozen records made every control cycle.

A ``@dataclass(frozen=True, slots=True)`` stores each field through
``object.__setattr__`` (its own ``__setattr__`` refuses), which costs about three
times a plain store. :func:`fast_init` replaces the generated ``__init__`` by one
with the same keyword-only signature and defaults that stores each field through
its slot's descriptor instead: the same object, made faster. The record stays
frozen (its ``__setattr__`` still refuses), and equality, hashing, ``repr`` and
``dataclasses.replace`` are the dataclass's own.

Only for records without ``__post_init__`` or default factories (refused, so that
nothing a dataclass would run is skipped).
"""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

T = TypeVar("T")


def fast_init(cls: type[T]) -> type[T]:
    """Give the frozen, slotted, keyword-only dataclass ``cls`` a faster ``__init__``."""
    params = getattr(cls, "__dataclass_params__", None)
    if params is None or not params.frozen or "__slots__" not in cls.__dict__:
        raise TypeError(f"{cls.__name__} is not a frozen dataclass with slots")
    if hasattr(cls, "__post_init__"):
        raise TypeError(f"{cls.__name__} has a __post_init__: its own __init__ must run it")
    fields = dataclasses.fields(cls)  # type: ignore[arg-type]
    if len(fields) != len(cls.__dataclass_fields__):  # type: ignore[attr-defined]
        raise TypeError(f"{cls.__name__} has init-only or class variables")
    namespace: dict[str, Any] = {}
    args: list[str] = []
    body: list[str] = []
    for f in fields:
        if not f.init:
            raise TypeError(f"{cls.__name__}.{f.name} is not an __init__ field")
        if f.default_factory is not dataclasses.MISSING:
            raise TypeError(f"{cls.__name__}.{f.name} has a default factory")
        if not f.kw_only:
            raise TypeError(f"{cls.__name__}.{f.name} is not keyword-only")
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
