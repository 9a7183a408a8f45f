"""The compiled code: the planner's kernel :mod:`uav_tracking.core._kernel` and the estimator's
arithmetic :mod:`uav_tracking.core._estimation` (Cython extensions).

``_kernel.pyx`` runs the same Algorithm 1 as :meth:`~uav_tracking.core.planner.ObservationPlanner.solve`
(and the geometry pass), one candidate at a time; the numpy kernel in ``planner.py`` stays the
reference (the tests require the same iterations and the same objective to 1e-9). setup.py builds
it ahead of time (``make venv``, ``colcon build``), so importing it costs no compilation.

This module imports them: :data:`AVAILABLE` says whether the kernel is built, :data:`MISSING` why
not. :data:`estimation` is the estimator's module once bound to the BLAS and LAPACK of numpy's own
OpenBLAS (:func:`bind_numpy_blas`), else None, and :data:`ESTIMATION_MISSING` says why; the numpy
code then runs instead, with the same numbers.
"""
from __future__ import annotations

import ctypes
import glob
import logging
import os

import numpy as np

# What the Python code calls in each extension. One built from an older source lacks some: it
# counts as not built (the numpy code runs, and MISSING says to rebuild), so no call can meet a
# missing function halfway through a mission.
KERNEL_FUNCTIONS = ("solve", "geometry_solve", "plan", "rollout", "rollout_positions", "closest_approach",
                    "extrapolated_positions", "may_conflict", "neighbour_fim_terms", "all_finite",
                    "usable_detections", "libm_hypot", "turned", "clip_commands", "clean_reports")
ESTIMATION_FUNCTIONS = ("bind", "predict", "kalman_update", "fuse", "position_agreement", "fuse_if_all_agree",
                        "VarianceFloor", "is_valid_arrays", "estimate_checks", "extrapolate",
                        "innovation_covariance", "mahalanobis_squared", "ekf_update", "gate", "nearest_update")


def _stale(module, names, what: str) -> str:
    """Why ``module`` cannot serve (it lacks some of ``names``), or ""."""
    lacking = [name for name in names if not hasattr(module, name)]
    return (f"uav_tracking.core.{what} was built from an older source (it has no {', '.join(lacking)})"
            if lacking else "")


try:
    from . import _kernel
except ImportError as error:          # not built (a source tree without `make venv`)
    _kernel = None
    MISSING = f"uav_tracking.core._kernel is not built ({error})"
else:
    MISSING = _stale(_kernel, KERNEL_FUNCTIONS, "_kernel")
    if MISSING:
        _kernel = None

AVAILABLE = _kernel is not None
BUILD_HINT = ("build it with `make venv` (pip install --no-deps --no-build-isolation -e .), "
              "`python setup.py build_ext --inplace` or `colcon build`; it needs Cython and a C compiler")

solve_kernel = _kernel.solve if AVAILABLE else None
geometry_kernel = _kernel.geometry_solve if AVAILABLE else None
rollout_kernel = _kernel.rollout if AVAILABLE else None
rollout_positions_kernel = _kernel.rollout_positions if AVAILABLE else None
closest_approach_kernel = _kernel.closest_approach if AVAILABLE else None
extrapolated_positions_kernel = _kernel.extrapolated_positions if AVAILABLE else None
neighbour_terms_kernel = _kernel.neighbour_fim_terms if AVAILABLE else None
may_conflict_kernel = _kernel.may_conflict if AVAILABLE else None
usable_detections_kernel = _kernel.usable_detections if AVAILABLE else None
clip_commands_kernel = _kernel.clip_commands if AVAILABLE else None
plan_kernel = _kernel.plan if AVAILABLE else None           # build + solve + clip in one call
clean_reports_kernel = _kernel.clean_reports if AVAILABLE else None
hypot = _kernel.libm_hypot if AVAILABLE else (lambda x, y: float(np.hypot(x, y)))   # np.hypot's numbers
_all_finite_kernel = _kernel.all_finite if AVAILABLE else None


def all_finite(array) -> bool:
    """np.isfinite(array).all(), in C for float64 arrays of one or two dimensions (a tenth of
    numpy's cost on these small arrays, and the agent asks it about ten times a step)."""
    if _all_finite_kernel is not None:
        try:
            return _all_finite_kernel(array)
        except (AttributeError, TypeError, ValueError):
            pass
    return bool(np.isfinite(array).all())


# What the compiled functions raise for an input they do not take (a dtype other than float64, an
# array not C-contiguous, a size out of range): the caller then runs the numpy code.
NOT_COMPILED = (TypeError, ValueError, BufferError)

# numpy's wheels bundle OpenBLAS built with 64-bit integers and these symbol names.
NUMPY_BLAS_LIBRARY = "libscipy_openblas64_"
NUMPY_BLAS_SYMBOLS = ("scipy_cblas_dgemm64_", "scipy_cblas_dgemv64_", "scipy_dgesv_64_", "scipy_dpotrf_64_")


def numpy_blas_path() -> str | None:
    """The file of the OpenBLAS numpy loaded (from /proc/self/maps; else the wheel's numpy.libs)."""
    try:
        with open("/proc/self/maps") as maps:
            for line in maps:
                path = line.rstrip("\n").split(" ")[-1]
                if NUMPY_BLAS_LIBRARY in os.path.basename(path):
                    return path
    except OSError:
        pass
    bundled = glob.glob(os.path.join(os.path.dirname(os.path.dirname(np.__file__)), "numpy.libs",
                                     NUMPY_BLAS_LIBRARY + "*.so"))
    return bundled[0] if bundled else None


def _agrees_with_numpy(module) -> str:
    """'' if the bound functions give numpy's bits on a few random problems, else what differs."""
    rng = np.random.default_rng(20261223)
    for n in (4, 6):
        for _ in range(5):               # (about a millisecond at every import)
            a = rng.standard_normal((n, n))
            covariance = a @ a.T + n * np.eye(n)
            transition = np.eye(n) + 0.1 * rng.standard_normal((n, n))
            mean = 100.0 * rng.standard_normal(n)
            jacobian = rng.standard_normal((2, n))
            noise = np.diag(rng.uniform(0.1, 10.0, 2))
            innovation = rng.standard_normal(2)
            product = transition @ covariance @ transition.T + covariance
            expected = (transition @ mean, 0.5 * (product + product.T))
            got = module.predict(mean, covariance, transition, covariance)
            if not all(np.array_equal(e, g) for e, g in zip(expected, got)):
                return "predict"
            s = jacobian @ covariance @ jacobian.T + noise
            gain = np.linalg.solve(s, jacobian @ covariance).T
            i_kh = np.eye(n) - gain @ jacobian
            cov = i_kh @ covariance @ i_kh.T + gain @ noise @ gain.T
            expected = (mean + gain @ innovation, 0.5 * (cov + cov.T))
            got = module.kalman_update(mean, covariance, innovation, jacobian, noise)
            if not all(np.array_equal(e, g) for e, g in zip(expected, got)):
                return "kalman_update"
    return ""


def bind_numpy_blas():
    """Bind :mod:`._estimation` to numpy's OpenBLAS and check it against numpy: (module or None,
    why not)."""
    try:
        from . import _estimation
    except ImportError as error:
        return None, f"uav_tracking.core._estimation is not built ({error})"
    stale = _stale(_estimation, ESTIMATION_FUNCTIONS, "_estimation")
    if stale:
        return None, stale
    path = numpy_blas_path()
    if path is None:
        return None, f"numpy does not use its bundled OpenBLAS ({NUMPY_BLAS_LIBRARY}*.so not loaded)"
    try:
        library = ctypes.CDLL(path)
        addresses = [ctypes.cast(getattr(library, name), ctypes.c_void_p).value for name in NUMPY_BLAS_SYMBOLS]
    except (OSError, AttributeError) as error:
        return None, f"{path}: {error}"
    _estimation.bind(*addresses)
    differs = _agrees_with_numpy(_estimation)
    if differs:
        _estimation.bind(0, 0, 0, 0)
        return None, f"{path}: {differs} differs from numpy's numbers"
    return _estimation, ""


def numpy_trigonometry_is_libm(count: int = 1000) -> bool:
    """Whether numpy's float64 sin, cos and arctan2 give libm's numbers (those of Python's math
    module) on ``count`` probes. numpy may take its own SIMD versions on some processors (SVML
    with AVX-512), which differ by an ulp here and there; then the compiled gate is not used."""
    import math

    rng = np.random.default_rng(20261223)
    x = np.concatenate([rng.uniform(-7.0, 7.0, count), rng.uniform(-1e4, 1e4, count // 4),
                        10.0 ** rng.uniform(-300.0, 300.0, count // 4)])
    y = rng.uniform(-7.0, 7.0, x.size)
    values, others = x.tolist(), y.tolist()
    return (np.sin(x).tolist() == [math.sin(v) for v in values]
            and np.cos(x).tolist() == [math.cos(v) for v in values]
            and np.arctan2(y, x).tolist() == [math.atan2(a, b) for a, b in zip(others, values)])


estimation, ESTIMATION_MISSING = bind_numpy_blas()
# The compiled gate and bearing turn wrap bearings with libm where the numpy code wraps them with
# numpy: only where the two agree.
LIBM_TRIGONOMETRY = AVAILABLE and numpy_trigonometry_is_libm()
gate = estimation.gate if estimation is not None and LIBM_TRIGONOMETRY else None
nearest_update = estimation.nearest_update if gate is not None else None   # the gate's, then ekf_update's
turned_kernel = _kernel.turned if LIBM_TRIGONOMETRY else None


_warned_estimation = False


def warn_if_estimation_missing() -> None:
    """Log once per process why the estimator runs its numpy code in place of :data:`estimation`
    (not built, built from an older source, or numpy without its own OpenBLAS): same numbers,
    slower. The agent calls it; the planner warns for the kernel likewise."""
    global _warned_estimation
    if ESTIMATION_MISSING and not _warned_estimation:
        _warned_estimation = True
        hint = f"; {BUILD_HINT}" if " built" in ESTIMATION_MISSING else ""
        logging.getLogger(__name__).warning("estimator: %s; using its numpy code (same numbers, slower)%s",
                                            ESTIMATION_MISSING, hint)
