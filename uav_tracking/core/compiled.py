"""The planner's compiled kernel: the Cython extension :mod:`uav_tracking.core._kernel`.

``_kernel.pyx`` runs the same Algorithm 1 as :meth:`~uav_tracking.core.planner.ObservationPlanner.solve`
(and the geometry pass), one candidate at a time; the numpy kernel in ``planner.py`` stays the
reference (the tests require the same iterations and the same objective to 1e-9). setup.py builds
it ahead of time (``make venv``, ``colcon build``), so importing it costs no compilation.

This module only imports it: :data:`AVAILABLE` says whether it is built, :data:`MISSING` why not.
"""
from __future__ import annotations

try:
    from . import _kernel
except ImportError as error:          # not built (a source tree without `make venv`)
    _kernel = None
    MISSING = f"uav_tracking.core._kernel is not built ({error})"
else:
    MISSING = ""

AVAILABLE = _kernel is not None
BUILD_HINT = ("build it with `make venv` (pip install --no-deps --no-build-isolation -e .), "
              "`python setup.py build_ext --inplace` or `colcon build`; it needs Cython and a C compiler")

solve_kernel = _kernel.solve if AVAILABLE else None
geometry_kernel = _kernel.geometry_solve if AVAILABLE else None
rollout_kernel = _kernel.rollout if AVAILABLE else None
rollout_positions_kernel = _kernel.rollout_positions if AVAILABLE else None
closest_approach_kernel = _kernel.closest_approach if AVAILABLE else None
