"""Building the EKF does not import ``scipy.stats``, ``scipy.ndimage`` or ``scipy.linalg``
(:mod:`autopilot.filterpy_kf`), and filterpy and scipy still work whole afterwards.

Each check runs in a fresh interpreter (``python -c``), as ``rover sim`` starts,
since this process has imported filterpy and scipy long ago.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parent.parent


def run_python(code: str) -> str:
    """Run ``code`` in a fresh interpreter on this checkout; its stdout."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    done = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        env=env,
        cwd=ROOT,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_building_the_estimator_does_not_import_scipy_stats() -> None:
    out = run_python(
        """
        import sys
        import autopilot
        from autopilot.geodesy import GeoPoint, LocalFrame
        from autopilot.parameters import default_store
        from autopilot.vehicle import build_estimator

        frame = LocalFrame(GeoPoint(lat_deg=40.9, lon_deg=-76.9, alt_m=140.0))
        est = build_estimator(default_store(), frame)
        print(autopilot.__file__)
        print(type(est).__name__)
        heavy = ("scipy.stats", "scipy.ndimage", "scipy.linalg")
        print(sorted(m for m in heavy if m in sys.modules))
        """
    )
    where, kind, imported = out.splitlines()
    assert Path(where).resolve().is_relative_to(ROOT)
    assert kind == "Ekf"
    assert imported == "[]"


#: filterpy used after the EKF's import: a KalmanFilter's likelihood (through the
#: stand-in's logpdf), filterpy.stats and filterpy.discrete_bayes themselves.
USE_FILTERPY = textwrap.dedent(
    """
    import sys
    import numpy as np
    import filterpy
    import filterpy.kalman
    kf = filterpy.kalman.KalmanFilter(dim_x=2, dim_z=1)
    kf.F = np.array([[1.0, 1.0], [0.0, 1.0]])
    kf.H = np.array([[1.0, 0.0]])
    for z in (1.0, 2.5, 2.0):
        kf.predict()
        kf.update(np.array([z]))
        print(repr(kf.log_likelihood), repr(kf.likelihood), kf.x.tolist())
    import filterpy.stats
    print(repr(filterpy.stats.logpdf(1.0, 0.0, 1.0)))
    from filterpy.discrete_bayes import normalize
    print(normalize(np.array([1.0, 3.0])).tolist())
    print(filterpy.stats is sys.modules["filterpy.stats"], "scipy.stats" in sys.modules)
    """
)


def test_filterpy_works_whole_after_the_ekf_import() -> None:
    """The deferred modules load when used, and give what a plain import of filterpy does."""
    before = 'import sys\nfrom autopilot import filterpy_kf\nprint("scipy.stats" in sys.modules)'
    after = (
        "print(filterpy_kf.update is filterpy.kalman.update)\n"
        "print(filterpy_kf.predict is filterpy.kalman.predict)\n"
    )
    deferred = run_python(before + USE_FILTERPY + after)
    plain = run_python("import filterpy.kalman" + USE_FILTERPY)
    lines = deferred.splitlines()
    assert lines[0] == "False"
    assert lines[1:-2] == plain.splitlines()
    assert lines[-3:] == ["True True", "True", "True"]


def test_filterpy_imported_first_is_the_plain_import() -> None:
    out = run_python(
        """
        import sys
        import filterpy.kalman
        from autopilot import filterpy_kf
        print(filterpy_kf.update is filterpy.kalman.update, "scipy.stats" in sys.modules)
        """
    )
    assert out.split() == ["True", "True"]


def test_another_layout_falls_back_to_the_plain_import() -> None:
    """A deferred module filterpy does not have: the attempt is undone, filterpy
    imported as usual."""
    out = run_python(
        """
        import sys
        from autopilot.filterpy_kf import import_kalman
        for name in [n for n in sys.modules if n.startswith("filterpy")]:
            del sys.modules[name]
        kalman = import_kalman(("filterpy.stats", "filterpy.no_such_module"))
        import filterpy.stats
        print(type(sys.modules["filterpy.stats"]).__name__, "scipy.stats" in sys.modules)
        print(callable(kalman.update), "filterpy.no_such_module" in sys.modules)
        """
    )
    assert out.split() == ["module", "True", "True", "False"]


def test_scipy_linalg_is_whole_after_the_ekf_import() -> None:
    """filterpy's own users of scipy.linalg (its ExtendedKalmanFilter inverts with it)
    call the real functions, and ``import scipy.linalg`` is the real module."""
    code = """
    import sys
    import numpy as np
    from autopilot import filterpy_kf
    print("scipy.linalg" in sys.modules)
    from filterpy.kalman import ExtendedKalmanFilter
    ekf = ExtendedKalmanFilter(dim_x=2, dim_z=1)
    ekf.P *= 4.0
    ekf.update(np.array([1.0]), lambda x: np.array([[1.0, 0.0]]), lambda x: x[:1])
    print(ekf.x.ravel().tolist())
    import scipy.linalg
    print(type(scipy.linalg).__name__, issubclass(scipy.linalg.LinAlgError, Exception))
    print(scipy.linalg.inv(np.array([[2.0]])).tolist())
    """
    deferred = run_python(code).splitlines()
    plain = run_python(code.replace("from autopilot import filterpy_kf", "import scipy.linalg"))
    assert deferred[0] == "False"
    assert deferred[1:] == plain.splitlines()[1:]
    assert deferred[2:] == ["module True", "[[0.5]]"]
