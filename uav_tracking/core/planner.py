"""The observation-driven MPC planner: Algorithm 1 of the paper.

Each UAV optimises only its own control sequence U_i = {u_l, l = k .. k+N_r-1}; the target and the
neighbours are extrapolated once per solve (Step 3) and held fixed during the iterations.

- Performance function: J_i = sum_{l=k}^{k+N_r} L_{i,l}, eqs. (8)-(10), see :mod:`.observability`.
- Gradient: costate recursion eqs. (19)-(20), (22)-(23); dJ/du_l = lambda_{l+1}^T df/du, eq. (29).
- Saturation: the sign switch of eqs. (31)-(33) reverses the direction of a command outside its
  box (a command on its limit counts as inside); the returned sequence is projected on the box.
- Step: normalised sign step of eq. (34) with eta = [dv_max / w_max, 1], or, with normalisation
  off, the plain gradient step of eq. (28) with the gradient scaled so its largest component is
  one (our reading: the paper does not say how the raw gradient is scaled, and unscaled it is
  ~1e-7, so Delta^0 = 0.02 would not move the commands at all).
- Step length: halved when J does not decrease, terminated when below epsilon (section 4.2).
- Warm start: the last sequence shifted by one with its last command repeated (section 4.3).

Every piece runs on numpy arrays over the whole horizon; see :class:`ObservationPlanner`.

Over 400 lines because the numpy solve and geometry pass stay here beside the calls of their
compiled copies: they are the reference the tests hold the kernel to.
"""
from __future__ import annotations

from dataclasses import dataclass
import functools
import logging

import numpy as np

from . import compiled
from .kinematics import UavLimits
from .observability import (fim_terms, geometry_cost_and_gradient, performance_and_gradient,
                            standoff_terms)
from .radar import RadarNoise

_log = logging.getLogger(__name__)
_warned_missing_kernel = False


def keeps_apart(candidate_closest, current_closest, min_separation):
    """The separation rule of the standoff-geometry option: a step may not bring the closest
    approach below ``min_separation``, nor lower it further once below (scalars or arrays; the
    compiled kernel, ``_kernel.pyx``, has the same rule in C)."""
    return (candidate_closest >= min_separation) | (candidate_closest >= current_closest)


@dataclass(frozen=True)
class PlannerSettings:
    """Algorithm 1 settings (Table 1: N_r = 9, Delta^0 = 0.02, epsilon = 0.001)."""

    horizon: int = 9
    initial_step: float = 0.02
    termination_step: float = 0.001
    max_iterations: int = 200
    gradient_normalization: bool = True
    consistent_direction: bool = True
    orbit_direction: str = "auto"          # auto (first UAV to arrive decides), ccw or cw
    kernel: str = "auto"                   # auto (compiled if the Cython extension is built), compiled, numpy
    objective: str = "paper"               # paper, or standoff_geometry (beyond the paper, see geometry_pass)
    geometry_tolerance: float = 0.001      # the geometry pass stops at this weighted residual (see geometry_pass)
    min_separation: float = 100.0          # m: with standoff_geometry, no step closes in below this (0: off)


def _warn_missing_kernel() -> None:
    """``kernel: auto`` without the compiled extension: one warning per process, then numpy."""
    global _warned_missing_kernel
    if not _warned_missing_kernel:
        _warned_missing_kernel = True
        _log.warning("planner: %s; using the numpy kernel (same numbers, slower); %s",
                     compiled.MISSING, compiled.BUILD_HINT)


class SolveResult:
    """One solve's outcome: ``sequence`` (N_r, 2) within the command limits, ``cost`` J_i of that
    (projected) sequence, ``iterations`` (loop passes of Steps 3-7: evaluations of J) and
    ``accepted`` (those that decreased J).

    ``cost`` may be given as a function, called the first time it is read: a projected sequence's
    cost takes a numpy evaluation of the horizon (about a third of the steps of a mission), and the
    agent never reads it (benchmarks and experiments do)."""

    __slots__ = ("sequence", "_cost", "iterations", "accepted")

    def __init__(self, sequence: np.ndarray, cost, iterations: int, accepted: int):
        self.sequence, self._cost, self.iterations, self.accepted = sequence, cost, iterations, accepted

    @property
    def cost(self) -> float:
        if callable(self._cost):
            self._cost = float(self._cost())
        return self._cost

    def __repr__(self) -> str:
        return (f"SolveResult(sequence={self.sequence!r}, cost={self.cost!r}, iterations={self.iterations}, "
                f"accepted={self.accepted})")


def initial_sequence(limits: UavLimits, horizon: int) -> np.ndarray:
    """u^0_l = [v_c, 0] for every step, eq. (35)."""
    out = np.zeros((horizon, 2))
    out[:, 0] = limits.cruise_speed
    return out


def shift_sequence(sequence: np.ndarray) -> np.ndarray:
    """U^0_{k+1} = {u*_{k+1}, ..., u*_{k+N_r-1}, u*_{k+N_r-1}} (section 4.3)."""
    sequence = np.asarray(sequence)
    return sequence.take(_shifted_rows(len(sequence)), axis=0)     # a tenth of np.concatenate's cost


@functools.lru_cache(maxsize=None)
def _shifted_rows(horizon: int) -> np.ndarray:
    """1, 2, ..., N_r - 1, N_r - 1: the rows of the shifted sequence."""
    rows = np.minimum(np.arange(1, horizon + 1), horizon - 1)
    rows.flags.writeable = False
    return rows


class ObservationPlanner:
    """Algorithm 1 for one UAV with fixed airframe, sensor and settings.

    The horizon is evaluated in closed form (all of it at once, for a batch of candidates):
    with a_v = 1 - Ts/tau_v, the speeds of eq. (1) are v_l = a_v^l v_k + sum_{m<l} (Ts/tau_v)
    a_v^(l-1-m) u_v,m, a lower-triangular matrix times the speed commands; the turn rates likewise,
    the headings their running sum, the positions the running sum of Ts v cos(heading). The
    gradient is the costate recursion eqs. (19)-(23), (29) unrolled: with Lambda_m = sum_{l>m}
    dL_l/dp_l, dJ/dv_m = Ts (cos, sin)(heading_m) . Lambda_m and dJ/dheading_m =
    Ts v_m (-sin, cos)(heading_m) . Lambda_m, mapped to the commands by the same matrices.
    The step-halving line search of section 4.2 evaluates its candidates Delta, Delta/2, ... in
    one batch and takes the first that decreases J: the iterates are those of the sequential
    algorithm (the benchmark checks this against a plain step-by-step implementation).
    """

    def __init__(self, limits: UavLimits, noise: RadarNoise, settings: PlannerSettings,
                 time_step: float, standoff_radius: float):
        self.limits = limits
        self.noise = noise
        self.settings = settings
        self.time_step = time_step
        self.standoff_radius = standoff_radius
        self._eta = np.array([limits.max_speed_change / limits.max_turn_rate, 1.0])
        self._lower = np.array([limits.cruise_speed - limits.max_speed_change, -limits.max_turn_rate])
        self._upper = np.array([limits.cruise_speed + limits.max_speed_change, limits.max_turn_rate])
        self._horizon_matrices(settings.horizon)
        self._geometry_weight = float(standoff_terms(noise.range_information, noise.bearing_information,
                                                     standoff_radius))    # s_i(r_d), standoff_geometry
        if settings.kernel not in ("auto", "compiled", "numpy"):
            raise ValueError(f"planner kernel must be auto, compiled or numpy, not {settings.kernel!r}")
        if settings.kernel == "compiled" and not compiled.AVAILABLE:
            raise ValueError(f"planner kernel 'compiled': {compiled.MISSING}; {compiled.BUILD_HINT}")
        if settings.kernel == "auto" and not compiled.AVAILABLE:
            _warn_missing_kernel()
        self.compiled = settings.kernel != "numpy" and compiled.AVAILABLE
        # The compiled solve's fixed arguments, in its order (looked up once, not at every step).
        self._solve_constants = (
            noise.range_information, noise.bearing_information, standoff_radius ** 2, time_step,
            time_step / limits.speed_time_constant, time_step / limits.turn_rate_time_constant,
            limits.cruise_speed, limits.max_speed_change, limits.max_turn_rate,
            settings.gradient_normalization, settings.initial_step, settings.termination_step,
            settings.max_iterations)

    def _horizon_matrices(self, horizon: int) -> None:
        ts = self.time_step
        steps = np.arange(horizon + 1)

        def filter_matrices(time_constant):
            gain = ts / time_constant
            decay = 1.0 - gain
            powers = decay ** steps                                         # a^l, l = 0..N
            lag = steps[:, None] - 1 - np.arange(horizon)[None, :]          # l - 1 - m
            matrix = np.where(lag >= 0, gain * decay ** np.maximum(lag, 0), 0.0)   # (N+1, N)
            return powers, matrix

        self._speed_powers, self._speed_matrix = filter_matrices(self.limits.speed_time_constant)
        turn_powers, turn_matrix = filter_matrices(self.limits.turn_rate_time_constant)
        running = ts * np.tril(np.ones((horizon + 1, horizon + 1)), -1)     # Ts sum_{m<l}
        self._heading_from_turn_rate = running @ turn_powers                # (N+1,)
        self._heading_matrix = running @ turn_matrix                        # (N+1, N)
        self._position_sum = running[:, :horizon]                           # (N+1, N)
        self._speed_matrix_t = self._speed_matrix.T.copy()
        self._heading_matrix_t = self._heading_matrix.T.copy()
        self._position_sum_t = self._position_sum.T.copy()
        self._suffix_sum = np.triu(np.ones((horizon, horizon))).T.copy()    # Lambda_m = sum_{j>=m}
        self._speed_grad = self._speed_matrix[:horizon].copy()              # dv_m/du_v,n, m < N
        self._heading_grad = self._heading_matrix[:horizon].copy()

    def _positions(self, state, sequences):
        """Own positions (batch, N+1, 2) over the horizon, with the pieces the gradient reuses."""
        x0, y0, heading0, speed0, turn0 = (float(v) for v in state)
        speeds = speed0 * self._speed_powers + sequences[..., 0] @ self._speed_matrix_t
        headings = (heading0 + turn0 * self._heading_from_turn_rate
                    + sequences[..., 1] @ self._heading_matrix_t)
        cos_h = np.cos(headings[..., :-1])
        sin_h = np.sin(headings[..., :-1])
        moving = speeds[..., :-1]
        positions = np.stack([x0 + (moving * cos_h) @ self._position_sum_t,
                              y0 + (moving * sin_h) @ self._position_sum_t], axis=-1)
        return positions, (cos_h, sin_h, moving)

    def _command_gradient(self, grads, pieces):
        """dJ/du (batch, N, 2) from dL_l/dp_l (batch, N+1, 2): the unrolled costate recursion."""
        cos_h, sin_h, moving = pieces
        ts = self.time_step
        suffix_x = grads[..., 1:, 0] @ self._suffix_sum                     # Lambda_m, m = 0..N-1
        suffix_y = grads[..., 1:, 1] @ self._suffix_sum
        d_speed = ts * (cos_h * suffix_x + sin_h * suffix_y)
        d_heading = ts * moving * (cos_h * suffix_y - sin_h * suffix_x)
        return np.stack([d_speed @ self._speed_grad, d_heading @ self._heading_grad], axis=-1)

    def evaluate(self, state, sequences: np.ndarray, problem, with_gradient: bool = True):
        """J_i (shape ``batch``) and dJ_i/dU (``batch x N x 2``) for a batch of sequences ``(batch, N, 2)``."""
        positions, pieces = self._positions(state, sequences)
        costs, grads = performance_and_gradient(
            problem.target_positions, positions, self.noise.range_information,
            self.noise.bearing_information, problem.others_c, problem.others_x, problem.others_y,
            self.standoff_radius, with_gradient)
        total = costs.sum(axis=-1)
        if not with_gradient:
            return total, None
        return total, self._command_gradient(grads, pieces)

    def evaluate_geometry(self, state, sequences, problem, with_gradient: bool = True):
        """Sum over the horizon of |Z_l|^2 (minus det of the team FIM at the standoff range, up to a
        constant) and its gradient, for the ``standoff_geometry`` option."""
        positions, pieces = self._positions(state, sequences)
        costs, grads = geometry_cost_and_gradient(problem.target_positions, positions, self._geometry_weight,
                                                  problem.others_z, with_gradient)
        total = costs.sum(axis=-1)
        if not with_gradient:
            return total, None
        return total, self._command_gradient(grads, pieces)

    def geometry_pass(self, state, sequence, problem) -> SolveResult:
        """Beyond the paper (option ``objective: standoff_geometry``): on the circle, a second
        Algorithm-1 pass on the speed commands only (turn rates kept), minimising minus det of the
        team FIM with every range at r_d, so the phases go to sum_j s_j e^{2i beta_j} = 0. Same
        normalised sign step, step halving and termination; candidates are kept in the box.

        It also stops once the arrangement is optimal to within ``geometry_tolerance``: when the
        weighted residual over the horizon, sqrt(mean_l |Z_l|^2) / sum_j |s_j|, is below it (0.001 is
        about 0.06 deg of phase for two UAVs). Without this the step halving polishes an already
        optimal geometry for a hundred iterations, each accepted step gaining almost nothing.

        Separation: bearings enter as e^{2i beta}, so the optimal set includes arrangements with two
        UAVs at the same point (five UAVs: two together and three spread). A candidate is accepted
        only if its closest approach to a neighbour's predicted path over the horizon is at least
        ``min_separation`` or no closer than the current sequence's: a constraint, as the paper
        handles its limits, not a weighted penalty.

        A UAV without neighbours has no arrangement to improve (the cost is constant, the gradient
        rounding noise): the sequence is returned as it is."""
        if len(problem.neighbour_positions) == 0:
            total, _ = self.evaluate_geometry(state, np.asarray(sequence, dtype=float)[None], problem, False)
            return SolveResult(np.array(sequence, dtype=float), float(total[0]), 0, 0)
        if self.compiled:
            limits = self.limits
            out = compiled.geometry_kernel(
                np.asarray(state, dtype=float), np.array(sequence, dtype=float), problem.target_positions,
                np.ascontiguousarray(problem.others_z.real), np.ascontiguousarray(problem.others_z.imag),
                self._geometry_weight, self.time_step, self.time_step / limits.speed_time_constant,
                self.time_step / limits.turn_rate_time_constant, self._lower[0], self._upper[0],
                self._eta[0], self.settings.initial_step, self.settings.termination_step,
                self.settings.max_iterations, self._geometry_good_enough(problem),
                problem.neighbour_positions, self.settings.min_separation)
            return SolveResult(out[0], float(out[1]), int(out[2]), int(out[3]))
        return self.geometry_pass_numpy(state, sequence, problem)

    def _geometry_good_enough(self, problem) -> float:
        """The pass's cost sum_l |Z_l|^2 at which the weighted residual equals the tolerance."""
        scale = abs(self._geometry_weight) + problem.others_weight
        return len(problem.target_positions) * (self.settings.geometry_tolerance * scale) ** 2

    def _closest_approaches(self, state, sequences, neighbours) -> np.ndarray:
        """For each sequence of a batch, the smallest distance over the horizon from this UAV to a
        neighbour's predicted position (m; inf without neighbours)."""
        if len(neighbours) == 0:
            return np.full(len(sequences), np.inf)
        positions, _ = self._positions(state, sequences)                    # (batch, N+1, 2)
        gaps = np.linalg.norm(positions[:, None] - neighbours[None], axis=3)  # (batch, M, N+1)
        return gaps.min(axis=(1, 2))

    def _closest_approach(self, state, sequence, problem) -> float:
        """The closest approach of one sequence to the problem's neighbour paths (m)."""
        return float(self._closest_approaches(state, sequence[None], problem.neighbour_positions)[0])

    def geometry_pass_numpy(self, state, sequence, problem) -> SolveResult:
        """The numpy geometry pass (the reference for the compiled one)."""
        settings = self.settings
        sequence = np.array(sequence, dtype=float)
        total, gradient = self.evaluate_geometry(state, sequence[None], problem)
        cost, gradient = float(total[0]), gradient[0]
        closest = self._closest_approach(state, sequence, problem)
        good_enough = self._geometry_good_enough(problem)
        step_length, iterations, accepted = settings.initial_step, 0, 0
        while (step_length >= settings.termination_step and iterations < settings.max_iterations
               and cost > good_enough):
            candidate = sequence.copy()
            candidate[:, 0] -= step_length * self._eta[0] * np.sign(gradient[:, 0])
            candidate = np.clip(candidate, self._lower, self._upper)
            total, candidate_gradient = self.evaluate_geometry(state, candidate[None], problem)
            candidate_closest = self._closest_approach(state, candidate, problem)
            iterations += 1
            if total[0] < cost and keeps_apart(candidate_closest, closest, settings.min_separation):
                sequence, cost, gradient = candidate, float(total[0]), candidate_gradient[0]
                closest = candidate_closest
                accepted += 1
            else:
                step_length *= 0.5
        return SolveResult(sequence, cost, iterations, accepted)

    def cost(self, state, sequence, problem) -> float:
        """J_i of eq. (10) for one sequence."""
        return float(self.evaluate(state, np.asarray(sequence, float)[None], problem, False)[0][0])

    def cost_and_gradient(self, state, sequence, problem):
        """J_i and dJ_i/du_l for every l of one sequence."""
        total, gradient = self.evaluate(state, np.asarray(sequence, float)[None], problem)
        return float(total[0]), gradient[0]

    def search_direction(self, sequence: np.ndarray, gradient: np.ndarray) -> np.ndarray:
        """The per-command step direction of eqs. (31)-(34) (before multiplying by Delta)."""
        limits = self.limits
        inside_speed = limits.max_speed_change - np.abs(sequence[:, 0] - limits.cruise_speed) >= 0.0
        inside_turn = limits.max_turn_rate - np.abs(sequence[:, 1]) >= 0.0
        switch = np.column_stack([np.where(inside_speed, 1.0, -1.0), np.where(inside_turn, 1.0, -1.0)])
        modified = gradient * switch                                    # eq. (31)
        if self.settings.gradient_normalization:
            return self._eta * np.sign(modified)                         # eq. (34)
        scale = float(np.max(np.abs(modified)))
        return modified / scale if scale > 0.0 else modified            # eq. (28), scaled

    # -- the solve -----------------------------------------------------------------------------
    def solve(self, state: np.ndarray, warm_start: np.ndarray, problem) -> SolveResult:
        """Steps 3-7 of Algorithm 1 from the warm-start sequence."""
        if self.compiled:
            return self._solve_compiled(state, warm_start, problem)
        return self.solve_numpy(state, warm_start, problem)

    def plan(self, state, warm_start, target_positions, neighbour_positions, neighbour_noises,
             information: tuple | None = None) -> tuple[np.ndarray, int]:
        """(sequence, iterations) of :meth:`solve` on :meth:`PlanningProblem.build`'s problem under
        the paper's objective: one decision's plan. Where the kernel runs and the airframe's box
        is the compiled clip's, build's sums, the solve and the projection are one compiled call
        (the same numbers: test_planner.py); else those calls. The standoff-geometry objective
        plans otherwise (build with the standoff radius, :meth:`solve`, :meth:`geometry_pass`):
        ValueError."""
        if self.settings.objective == "standoff_geometry":
            raise ValueError("plan is the paper objective's; standoff_geometry builds with the standoff radius, "
                             "solves and runs geometry_pass")
        positions = np.asarray(neighbour_positions, dtype=float).reshape(len(neighbour_positions),
                                                                         len(target_positions), 2)
        box = self.limits._compiled_box
        if self.compiled and compiled.plan_kernel is not None and box is not None:
            try:
                sequence, iterations = compiled.plan_kernel(
                    np.asarray(state, dtype=float), np.asarray(warm_start, dtype=float),
                    np.asarray(target_positions, dtype=float), positions,
                    *(information if information is not None else radar_information(neighbour_noises)),
                    *self._solve_constants, *box)
                return sequence, int(iterations)
            except compiled.NOT_COMPILED:      # e.g. an input not of float64: the calls say what is wrong
                pass
        return self.plan_by_calls(state, warm_start, target_positions, positions, neighbour_noises, information)

    def plan_by_calls(self, state, warm_start, target_positions, neighbour_positions, neighbour_noises,
                      information: tuple | None = None) -> tuple[np.ndarray, int]:
        """:meth:`plan` as the calls it stands for: :meth:`PlanningProblem.build`, then :meth:`solve`
        (the paper's objective)."""
        result = self.solve(state, warm_start, PlanningProblem.build(target_positions, neighbour_positions,
                                                                     neighbour_noises, None, information))
        return result.sequence, result.iterations

    def _solve_compiled(self, state, warm_start, problem) -> SolveResult:
        sequence, cost, iterations, accepted = compiled.solve_kernel(     # (it reads warm_start, writes its own)
            np.asarray(state, dtype=float), np.asarray(warm_start, dtype=float), problem.target_positions,
            problem.others_c, problem.others_x, problem.others_y, *self._solve_constants,
            *self._separation_guard(problem))
        return self._projected(state, sequence, cost, iterations, accepted, problem)

    _NO_NEIGHBOURS = np.zeros((0, 1, 2))

    def _separation_guard(self, problem):
        """(neighbour paths, minimum separation) the solve must respect: only with the
        ``standoff_geometry`` option (the paper's method has no separation rule and keeps none)."""
        if self.settings.objective != "standoff_geometry" or problem.neighbour_positions is None:
            return self._NO_NEIGHBOURS, 0.0
        return problem.neighbour_positions, self.settings.min_separation

    def _projected(self, state, sequence, cost, iterations, accepted, problem) -> SolveResult:
        projected, changed = self.limits.clip_changed(sequence)
        if changed:                  # its cost, when someone asks for it (NaN != NaN too)
            return SolveResult(projected, functools.partial(self.cost, np.array(state, dtype=float), projected.copy(),
                                                            problem), int(iterations), int(accepted))
        return SolveResult(projected, float(cost), int(iterations), int(accepted))

    def solve_numpy(self, state: np.ndarray, warm_start: np.ndarray, problem) -> SolveResult:
        """The numpy solve (the reference for the compiled kernel)."""
        settings = self.settings
        sequence = np.array(warm_start, dtype=float)
        total, gradient = self.evaluate(state, sequence[None], problem)
        cost, gradient = float(total[0]), gradient[0]
        neighbours, min_separation = self._separation_guard(problem)
        closest = self._closest_approaches(state, sequence[None], neighbours)[0]
        step_length = settings.initial_step
        iterations = accepted = 0
        while step_length >= settings.termination_step and iterations < settings.max_iterations:
            # The sequential candidates Delta, Delta/2, ... down to epsilon (or the iteration cap).
            count = 1
            while (count < settings.max_iterations - iterations
                   and step_length * 0.5 ** count >= settings.termination_step):
                count += 1
            lengths = step_length * 0.5 ** np.arange(count)
            direction = self.search_direction(sequence, gradient)
            candidates = sequence[None] - lengths[:, None, None] * direction[None]
            costs, gradients = self.evaluate(state, candidates, problem)
            spacing = self._closest_approaches(state, candidates, neighbours)
            better = np.flatnonzero((costs < cost) & keeps_apart(spacing, closest, min_separation))
            if better.size == 0:
                iterations += count
                step_length = lengths[-1] * 0.5
                continue
            first = int(better[0])
            iterations += first + 1
            accepted += 1
            step_length = float(lengths[first])
            sequence, cost, gradient = candidates[first], float(costs[first]), gradients[first]
            closest = spacing[first]
        return self._projected(state, sequence, cost, iterations, accepted, problem)


def radar_information(noises) -> tuple[np.ndarray, np.ndarray]:
    """(1 / sigma_rho^2 of each radar, 1 / sigma_beta^2 of each) as two read-only arrays."""
    out = (np.array([n.range_information for n in noises], dtype=float),
           np.array([n.bearing_information for n in noises], dtype=float))
    for array in out:
        array.flags.writeable = False
    return out


@dataclass
class PlanningProblem:
    """What one solve holds fixed: the extrapolated target and the neighbours' FIM terms."""

    target_positions: np.ndarray     # (N_r+1, 2)
    others_c: np.ndarray             # (N_r+1,)
    others_x: np.ndarray
    others_y: np.ndarray
    others_z: np.ndarray | None = None   # sum_j s_j(r_d) e^{2i beta_j} (standoff_geometry only)
    others_weight: float = 0.0           # sum_j |s_j(r_d)| (standoff_geometry only)
    neighbour_positions: np.ndarray | None = None   # (M, N_r+1, 2) (standoff_geometry only)

    @classmethod
    def build(cls, target_positions: np.ndarray, neighbour_positions,
              neighbour_noises: list[RadarNoise], standoff_radius: float | None = None,
              information: tuple | None = None) -> "PlanningProblem":
        """Sum the neighbours' closed-form FIM terms at the extrapolated target (Step 3); with
        ``standoff_radius``, also their bearing terms at that range (for ``standoff_geometry``).
        ``neighbour_positions``: an (M, N_r+1, 2) array or M arrays (N_r+1, 2); ``information``:
        :func:`radar_information` of ``neighbour_noises``, if the caller holds it."""
        steps = len(target_positions)
        others_z = None if standoff_radius is None else np.zeros(steps, dtype=complex)
        others_weight = 0.0
        positions = np.asarray(neighbour_positions, dtype=float).reshape(len(neighbour_positions), steps, 2)
        if len(positions) and compiled.neighbour_terms_kernel is not None:     # the same sums, in C
            others = compiled.neighbour_terms_kernel(
                np.asarray(target_positions, dtype=float), positions,
                *(information if information is not None else radar_information(neighbour_noises)))
        else:
            others = np.zeros((3, steps))
            if len(positions):              # all neighbours in one broadcast, summed in their order
                for term in np.stack(fim_terms(target_positions, positions,
                                               np.array([[n.range_information] for n in neighbour_noises]),
                                               np.array([[n.bearing_information] for n in neighbour_noises])),
                                     axis=1):
                    others += term
        if others_z is not None:
            for path, noise in zip(positions, neighbour_noises):
                d = np.asarray(target_positions) - path
                e2 = ((d[:, 0] ** 2 - d[:, 1] ** 2) + 2j * d[:, 0] * d[:, 1]) / (d[:, 0] ** 2 + d[:, 1] ** 2)
                weight = float(standoff_terms(noise.range_information, noise.bearing_information, standoff_radius))
                others_z += weight * e2
                others_weight += abs(weight)
        paths = None if standoff_radius is None else positions
        return cls(np.asarray(target_positions, float), others[0], others[1], others[2], others_z,
                   others_weight, paths)
