"""filterpy's ``predict`` and ``update``, imported without ``scipy.stats``.

``import filterpy.kalman`` would pull in ``scipy.stats`` and ``scipy.ndimage`` for
likelihoods and histogram filters the EKF never calls; here those modules load lazily,
and anything unexpected falls back to the plain import. See docs/estimation.md (the EKF).
"""

from __future__ import annotations

import importlib
import importlib.machinery
import importlib.util
import sys
import types
from collections.abc import Callable
from typing import Any

#: filterpy's modules whose import is deferred until they are used.
DEFERRED = ("filterpy.stats", "filterpy.discrete_bayes")


class _StandIn(types.ModuleType):
    """Stands in for a module while filterpy imports: a function taken from it by
    name calls the real module's function (and so loads it) when called."""

    def __init__(self, name: str, real: types.ModuleType) -> None:
        super().__init__(name)  # not real.__name__: any attribute of it would load it
        self._real = real

    def __getattr__(self, name: str) -> Callable[..., Any]:
        if name.startswith("__"):
            raise AttributeError(name)
        real = self._real

        def call(*args: Any, **kwargs: Any) -> Any:
            return getattr(real, name)(*args, **kwargs)

        call.__name__ = call.__qualname__ = name
        return call


class _Later(types.ModuleType):
    """A module imported at its first attribute read (for a stand-in to call)."""

    def __getattr__(self, name: str) -> Any:
        return getattr(importlib.import_module(self.__name__), name)


def _lazy_module(name: str, path: list[str]) -> types.ModuleType:
    spec = importlib.machinery.PathFinder.find_spec(name, path)
    if spec is None or spec.loader is None:
        raise ImportError(f"{name} not found in {path}")
    spec.loader = importlib.util.LazyLoader(spec.loader)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _import_deferred(deferred: tuple[str, ...]) -> types.ModuleType:
    """``filterpy.kalman`` with the ``deferred`` modules lazy (raises if it cannot)."""
    spec = importlib.util.find_spec("filterpy")  # a top-level spec: imports nothing
    if spec is None or spec.submodule_search_locations is None:
        raise ImportError("filterpy is not a package")
    path = list(spec.submodule_search_locations)
    lazy = {name: _lazy_module(name, path) for name in deferred}
    # Not the lazy modules themselves yet: an import statement naming a module found
    # in sys.modules reads its __spec__, which would load it.
    sys.modules.update({name: _StandIn(name, module) for name, module in lazy.items()})
    # scipy.linalg too (most of the import's time, through scipy's array-API layer):
    # filterpy's modules take its functions by name, and the Kalman filters' predict
    # and update call none of them. Its stand-in stays theirs; the name is freed.
    scipy = importlib.import_module("scipy")
    linalg = None
    if "scipy.linalg" not in sys.modules:
        linalg = _StandIn("scipy.linalg", _Later("scipy.linalg"))
        sys.modules["scipy.linalg"] = linalg
        scipy.linalg = linalg  # type: ignore[attr-defined]
    try:
        kalman = importlib.import_module("filterpy.kalman")
    finally:
        sys.modules.update(lazy)
        if linalg is not None:
            del sys.modules["scipy.linalg"]
            del scipy.linalg
    filterpy = sys.modules["filterpy"]
    for name, module in lazy.items():
        # Where filterpy's __init__ bound a stand-in, or bound nothing: the real module.
        setattr(filterpy, name.rpartition(".")[2], module)
    return kalman


def import_kalman(deferred: tuple[str, ...] = DEFERRED) -> types.ModuleType:
    """``filterpy.kalman``, imported without executing the ``deferred`` modules when
    filterpy is not imported yet and allows it; else imported as usual."""
    if "filterpy" not in sys.modules:
        try:
            return _import_deferred(deferred)
        except Exception:
            # Another layout: forget every trace of the attempt, then the plain import.
            for name in [n for n in sys.modules if n == "filterpy" or n.startswith("filterpy.")]:
                del sys.modules[name]
    return importlib.import_module("filterpy.kalman")


_kalman = import_kalman()
#: filterpy's ``predict(x, P, F, Q)`` and Joseph-form ``update(x, P, z, R, H)``.
predict: Callable[..., Any] = _kalman.predict
update: Callable[..., Any] = _kalman.update
#: filterpy's process noise of white noise integrated ``block_size - 1`` times
#: (imported with filterpy.kalman, which imports filterpy.common).
Q_continuous_white_noise: Callable[..., Any] = importlib.import_module(
    "filterpy.common"
).Q_continuous_white_noise
