"""The phase-keeping bound: how little speed UAVs can spend while holding the standoff circle and
their phase around a target at constant velocity (docs/paper-reproduction.md, "The phase-keeping
bound", has the derivation).

The model is the paper's: eq. (1) kinematics (no wind), the command limits (2)-(3) and Table 2's
speed consumption C_S = integral of |u_v - v_c| dt, in metres (m/s times s). A UAV on the circle of
radius r_d, at angle theta seen from the target, has the ground velocity v_t + s t(theta), where
t = (-sin theta, cos theta) and s = r_d dtheta/dt is its tangential speed, so its airspeed is

    A(psi, s) = sqrt(V^2 + s^2 - 2 s V sin psi),   psi = theta - (heading of v_t),  V = |v_t|.

Phase-locked UAVs sit at psi + phi_i (fixed offsets phi_i) and share one s. Eq. (2) keeps every
airspeed in [v_c - dv, v_c + dv], hence s in [v_c - dv - V, v_c + dv + V], which must be > 0: the
orbit cannot reverse, and time is r_d dpsi / s.

Entry points (rates are team sums in m/s; per UAV divide by the number of UAVs):

- :func:`instantaneous_minimum`: (a) min over s of the team cost at each psi (greedy s);
- :func:`greedy_orbit`: (b) that greedy choice flown round the orbit, weighted by dwell time;
- :func:`optimal_orbit`: (c) the least long-run rate over all trajectories, certified: every
  trajectory spends at least ``rate * T - boundary_m`` over T seconds;
- :func:`phase_error_bound`: the least consumption of two UAVs whose mean phase error is E
  (distance error still zero): a certified lower bound for each E;
- :func:`approach_lower_bound`: what arriving by a given time costs at least;
- :func:`phase_box_strategy`: a feasible two-UAV strategy (phase error held in a box), for the
  achievable side of the curve and for the tests.

numpy and scipy only (no ROS).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
import math

import numpy as np
from scipy.optimize import brentq


@dataclass(frozen=True)
class OrbitProblem:
    """The scenario's numbers that the bound depends on (r_d only scales boundary terms)."""

    target_speed: float = 5.0          # V = |v_t| (m/s)
    cruise_speed: float = 20.0         # v_c
    max_speed_change: float = 5.0      # Delta v_max of eq. (2)
    standoff_radius: float = 500.0     # r_d (m)
    offsets: tuple = (0.0, math.pi / 2)   # phi_i (rad): the locked arrangement
    psi_points: int = 1440
    speed_points: int = 1601

    @classmethod
    def from_scenario(cls, scenario, **changes) -> "OrbitProblem":
        """The bound's numbers from a constant-velocity scenario with two UAVs 90 deg apart."""
        if scenario.target_model is None or scenario.target_initial_state is None:
            raise ValueError("the phase-keeping bound needs a target at constant velocity")
        vx, vy = (scenario.target_initial_state[i] for i in scenario.target_model.velocity_index)
        limits = scenario.uavs[0].profile.limits
        return cls(float(math.hypot(vx, vy)), limits.cruise_speed, limits.max_speed_change,
                   scenario.standoff_radius, **changes)

    @property
    def speed_range(self) -> tuple[float, float]:
        """[s_lo, s_hi]: the tangential speeds eq. (2) allows on the circle, whatever psi."""
        low = self.cruise_speed - self.max_speed_change - self.target_speed
        if low <= 0:
            raise ValueError("v_c - dv_max <= |v_t|: the UAVs can hover over the target, no bound")
        return low, self.cruise_speed + self.max_speed_change + self.target_speed

    @property
    def psi(self) -> np.ndarray:
        return np.arange(self.psi_points) * (2 * math.pi / self.psi_points)


def airspeed(problem: OrbitProblem, psi, s):
    """A(psi, s) = |v_t + s t(theta)| (m/s)."""
    v = problem.target_speed
    return np.sqrt(np.maximum(v * v + s * s - 2.0 * s * v * np.sin(psi), 0.0))


def _crossings(problem, psi, levels):
    """The s > 0 where A(psi, s) = level, for each psi and level (the kinks of |A - v_c|)."""
    v = problem.target_speed
    low, high = problem.speed_range
    out = [v * np.sin(psi) + np.sqrt(np.maximum(a * a - (v * np.cos(psi)) ** 2, 0.0)) for a in levels]
    return np.clip(np.stack(out, axis=-1), low, high)


def _speeds(problem, psi, offsets, levels):
    """Candidate speeds per psi: the uniform grid and every kink (shape (len(psi), n))."""
    low, high = problem.speed_range
    grid = np.broadcast_to(np.linspace(low, high, problem.speed_points), (len(psi), problem.speed_points))
    kinks = [_crossings(problem, psi + phi, levels) for phi in offsets]
    return np.concatenate([grid, *kinks], axis=1)


def _cost(problem, psi, speeds, offsets):
    """Team cost sum_i |A(psi + phi_i, s) - v_c| on the candidate speeds, and the airspeeds."""
    a = np.stack([airspeed(problem, psi[:, None] + phi, speeds) for phi in offsets], axis=-1)
    return np.abs(a - problem.cruise_speed).sum(axis=-1), a


def _slack_s(problem, slope_max, value_max):
    """How far min over the candidate speeds of f(s) = (c(s) - lambda)/s can exceed the true min.

    The kinks of c are candidates, so f is smooth on every cell of width h between candidates and
    f >= (its chord) - max|f''| h^2 / 8, with f'' = c''/s - 2 c'/s^2 + 2 (c - lambda)/s^3,
    |c''| <= 2 V^2 / A_min^3 (two UAVs), |c'| <= ``slope_max``, |c - lambda| <= ``value_max``."""
    low, high = problem.speed_range
    h = (high - low) / (problem.speed_points - 1)
    a_min = max(low - problem.target_speed, 1e-9)
    curvature = (len(problem.offsets) * problem.target_speed ** 2 / a_min ** 3 / low
                 + 2 * slope_max / low ** 2 + 2 * value_max / low ** 3)
    return curvature * h * h / 8.0


def instantaneous_minimum(problem: OrbitProblem, psi=None, constrained=True):
    """(a) For each psi: the least team cost min_s sum_i |A(psi + phi_i, s) - v_c| and its s.

    ``constrained``: every airspeed within eq. (2); infeasible psi give inf."""
    psi = problem.psi if psi is None else np.asarray(psi, dtype=float)
    levels = (problem.cruise_speed, problem.cruise_speed - problem.max_speed_change,
              problem.cruise_speed + problem.max_speed_change) if constrained else (problem.cruise_speed,)
    speeds = _speeds(problem, psi, problem.offsets, levels)
    cost, a = _cost(problem, psi, speeds, problem.offsets)
    if constrained:
        tolerance = 1e-9
        inside = ((a >= problem.cruise_speed - problem.max_speed_change - tolerance)
                  & (a <= problem.cruise_speed + problem.max_speed_change + tolerance)).all(axis=-1)
        cost = np.where(inside, cost, np.inf)
    best = np.argmin(cost, axis=1)
    rows = np.arange(len(psi))
    return cost[rows, best], speeds[rows, best]


def greedy_orbit(problem: OrbitProblem, constrained=True) -> dict:
    """(b) The greedy s of (a) flown round the orbit: the time average (dwell time r_d dpsi / s)."""
    cost, s = instantaneous_minimum(problem, constrained=constrained)
    return {"rate_mps": float(np.sum(cost / s) / np.sum(1.0 / s)),
            "period_s": float(problem.standoff_radius * np.mean(1.0 / s) * 2 * math.pi),
            "angle_mean_mps": float(np.mean(cost)), "angle_min_mps": float(np.min(cost)),
            "angle_max_mps": float(np.max(cost))}


def _dinkelbach(problem, cost, speeds, slack_s, slack_psi):
    """The largest lambda with sum_psi g(psi) dpsi - slack_psi >= 0, g = min_s (cost - lambda)/s - slack_s.

    Then the true integral of min_s (cost - lambda)/s over a turn is >= 0 (Dinkelbach: lambda is
    the least long-run rate). Returns (lambda, g at lambda, argmin speeds)."""
    dpsi = 2 * math.pi / problem.psi_points
    rows = np.arange(cost.shape[0])

    def g(lam):
        return np.min((cost - lam) / speeds, axis=1) - slack_s

    def certified(lam):
        return float(np.sum(g(lam)) * dpsi) - slack_psi

    top = float(np.max(cost[np.isfinite(cost)])) + 1.0
    if certified(0.0) <= 0:
        return 0.0, g(0.0), speeds[rows, np.argmin(cost / speeds, axis=1)]
    lam = brentq(certified, 0.0, top, xtol=1e-10)
    return lam, g(lam), speeds[rows, np.argmin((cost - lam) / speeds, axis=1)]


@lru_cache(maxsize=8)
def optimal_orbit(problem: OrbitProblem) -> dict:
    """(c) The least long-run team rate of phase-locked UAVs on the circle.

    ``rate_mps`` is certified: every trajectory of the model spends at least
    ``rate_mps * T - boundary_m`` over any T seconds, whatever its start (discretisation slack
    included). ``orbit_rate_mps`` is what the optimal periodic orbit s*(psi) spends: the true
    minimum lies between the two. ``constrained_rate_mps``: the same optimum with eq. (2) imposed on
    every airspeed (not certified, for comparison)."""
    low, _ = problem.speed_range
    psi = problem.psi
    n = len(problem.offsets)
    dpsi = 2 * math.pi / problem.psi_points
    speeds = _speeds(problem, psi, problem.offsets, (problem.cruise_speed,))
    cost, _ = _cost(problem, psi, speeds, problem.offsets)
    # |d/dpsi min_s (c - lambda)/s| <= sum_i |dA_i/dpsi| / s_lo <= n V / s_lo; a Lipschitz
    # function's rectangle rule over a turn errs by at most pi L dpsi.
    slack_psi = math.pi * n * problem.target_speed / low * dpsi
    lam, g, s_star = _dinkelbach(problem, cost, speeds, _slack_s(problem, n, 2 * float(cost.max())), slack_psi)
    rows = np.arange(len(psi))
    chosen = (cost - lam) / speeds
    flown = cost[rows, np.argmin(chosen, axis=1)]
    out = {"rate_mps": lam,
           "boundary_m": problem.standoff_radius * (float(np.sum(np.maximum(-g, 0.0)) * dpsi) + slack_psi),
           "orbit_rate_mps": float(np.sum(flown / s_star) / np.sum(1.0 / s_star)),
           "orbit_period_s": float(problem.standoff_radius * np.sum(1.0 / s_star) * dpsi),
           "orbit_speed_mps": s_star}
    # With eq. (2) on every airspeed (infeasible candidates dropped).
    levels = (problem.cruise_speed, problem.cruise_speed - problem.max_speed_change,
              problem.cruise_speed + problem.max_speed_change)
    speeds = _speeds(problem, psi, problem.offsets, levels)
    cost, a = _cost(problem, psi, speeds, problem.offsets)
    inside = ((a >= problem.cruise_speed - problem.max_speed_change - 1e-9)
              & (a <= problem.cruise_speed + problem.max_speed_change + 1e-9)).all(axis=-1)
    out["constrained_feasible_everywhere"] = bool(inside.any(axis=1).all())
    cost = np.where(inside, cost, np.inf)
    out["constrained_rate_mps"] = _dinkelbach(problem, cost, speeds, 0.0, 0.0)[0]
    return out


def locked_lower_bound(problem: OrbitProblem, duration: float) -> float:
    """The least team consumption (m) of phase-locked UAVs on the circle over ``duration`` s."""
    orbit = optimal_orbit(problem)
    return max(0.0, orbit["rate_mps"] * duration - orbit["boundary_m"])


# -- two UAVs with a phase error ---------------------------------------------------------------
def _periodic_derivative(values, dpsi):
    return (np.roll(values, -1) - np.roll(values, 1)) / (2 * dpsi)


def _smooth(values, harmonics):
    spectrum = np.fft.rfft(values)
    spectrum[harmonics + 1:] = 0.0
    return np.fft.irfft(spectrum, n=len(values))


@lru_cache(maxsize=8)
def _relaxed_certificates(problem: OrbitProblem) -> tuple:
    """(lambda, boundary_m, relief_mps_per_rad, max|k|) for a family of prices k(psi) of drift.

    For UAV 2 at psi + 90 deg + e and any k(psi), with M2 = min_s2 [c2(psi + 90, s2) + k s2]:
    c1(psi, s1) + c2 + k (s2 - s1) >= lambda + g(psi) s1 - V |e|, g = min_s1 (c1 + M2 - k s1 - lambda)/s1."""
    low, high = problem.speed_range
    v = problem.target_speed
    psi = problem.psi
    dpsi = 2 * math.pi / problem.psi_points
    speeds = _speeds(problem, psi, (0.0, math.pi / 2), (problem.cruise_speed,))
    c1 = np.abs(airspeed(problem, psi[:, None], speeds) - problem.cruise_speed)
    c2 = np.abs(airspeed(problem, psi[:, None] + math.pi / 2, speeds) - problem.cruise_speed)
    c_max = float(max(c1.max(), c2.max()))
    k_max = 1.2
    slack_s = _slack_s(problem, 1 + k_max, 3 * c_max + 2 * k_max * high)

    def parts(k):
        m2 = np.min(c2 + k[:, None] * speeds, axis=1) - slack_s
        return c1 - k[:, None] * speeds + m2[:, None]

    locked = optimal_orbit(problem)["rate_mps"]
    prices = np.linspace(-k_max, k_max, 97)
    pointwise = np.array([np.min((parts(np.full(len(psi), k)) - locked) / speeds, axis=1) for k in prices])
    best_price = prices[np.argmax(pointwise, axis=0)]
    out = []
    for harmonics in (1, 2, 3, 5):
        shape = _smooth(best_price, harmonics)
        for sharpness in (1.0, 2.0, 4.0, 8.0):
            for scale in (0.85, 1.0):
                k = scale * np.tanh(sharpness * shape) / math.tanh(sharpness * np.abs(shape).max())
                slope = np.abs(_periodic_derivative(k, dpsi))
                local = np.maximum(np.maximum(slope, np.roll(slope, -1)), np.roll(slope, 1))   # per cell
                lipschitz = (2 * v + local * high) / low + local
                slack_psi = float(np.sum(lipschitz) * dpsi * dpsi / 2.0)
                lam, g, _ = _dinkelbach(problem, parts(k), speeds, slack_s, slack_psi)
                if lam <= 0:
                    continue
                boundary = problem.standoff_radius * (float(np.sum(np.maximum(-g, 0.0)) * dpsi) + slack_psi)
                out.append((lam, boundary, v + float(slope.max()) * high, float(np.abs(k).max())))
    return tuple(out)


def phase_error_bound(problem: OrbitProblem, mean_phase_error_rad, duration: float) -> np.ndarray:
    """The least team consumption (m) over ``duration`` s of two UAVs on the circle whose mean
    phase error |e| = ||beta_1 - beta_2| - 90 deg| is at most the given value (rad, array-like).

    Certified for every trajectory that keeps |e| < 90 deg; 0 where the bound says nothing. At
    E = 0 it is :func:`locked_lower_bound` (the relaxed certificates are weaker there)."""
    errors = np.atleast_1d(np.asarray(mean_phase_error_rad, dtype=float))
    out = np.zeros_like(errors)
    r, t = problem.standoff_radius, float(duration)
    for n, e in enumerate(errors):
        if e <= 0:
            out[n] = locked_lower_bound(problem, t)
            continue
        best = 0.0
        for lam, boundary, relief, k_max in _relaxed_certificates(problem):
            # A sub-window [t_a, t_b], t_a in [0, d], t_b in [T - d, T] where |e| is at most its mean
            # there: the endpoint terms r |k e| then cost at most r k_max E T / d.
            endpoint = r * k_max * e * t
            d = min(math.sqrt(endpoint / (2 * lam)), t / 2)
            value = lam * (t - 2 * d) - boundary - endpoint / d - relief * e * t
            best = max(best, value)
        out[n] = best
    return out


def approach_lower_bound(start, target_position, target_velocity, arrival_time, standoff_radius,
                         cruise_speed, tolerance=0.05) -> float:
    """Speed consumption (m) at least spent before arriving (|rho - r_d| < tolerance r_d) at
    ``arrival_time`` from ``start``: the UAV must cover |p_t(t_a) - start| - (1 + tol) r_d, and
    integral |v - v_c| >= integral (v - v_c) >= that distance - v_c t_a."""
    target = np.asarray(target_position, float) + np.asarray(target_velocity, float) * arrival_time
    distance = float(np.linalg.norm(target - np.asarray(start, float))) - (1 + tolerance) * standoff_radius
    return max(0.0, distance - cruise_speed * arrival_time)


def command_lag_margin(speed_time_constant, time_step, max_speed_change) -> float:
    """How much less than the airspeed integral the command integral of Table 2 can be (m).

    Euler on eq. (1): v_{k+1} - v_c = (1 - a)(v_k - v_c) + a (u_k - v_c), a = Ts / tau_v <= 1, so
    Ts sum |u_k - v_c| >= Ts sum |v_{k+1} - v_c| - (tau_v - Ts) |v_0 - v_c|."""
    if time_step > speed_time_constant:
        raise ValueError("Ts > tau_v: the Euler speed lag overshoots, the lemma does not hold")
    return (speed_time_constant - time_step) * max_speed_change


def phase_box_strategy(problem: OrbitProblem, box_rad: float, duration: float, time_step=0.5,
                       candidates=161) -> dict:
    """A feasible two-UAV strategy on the circle: each step, the speeds (s1, s2) of least team cost
    that keep the phase error within +-``box_rad``. Returns its consumption and mean |e|."""
    low, high = problem.speed_range
    r = problem.standoff_radius
    grid = np.linspace(low, high, candidates)
    s1, s2 = np.meshgrid(grid, grid, indexing="ij")
    theta, e, spent, errors = 0.0, 0.0, 0.0, []
    for _ in range(int(round(duration / time_step))):
        cost = (np.abs(airspeed(problem, theta, s1) - problem.cruise_speed)
                + np.abs(airspeed(problem, theta + math.pi / 2 + e, s2) - problem.cruise_speed))
        e_next = e + (s2 - s1) * time_step / r
        cost = np.where(np.abs(e_next) <= box_rad + 1e-15, cost, np.inf)
        if not np.isfinite(cost).any():
            cost = np.abs(e_next)
        i = np.unravel_index(np.argmin(cost), cost.shape)
        spent += time_step * (abs(airspeed(problem, theta, s1[i]) - problem.cruise_speed)
                              + abs(airspeed(problem, theta + math.pi / 2 + e, s2[i]) - problem.cruise_speed))
        errors.append(abs(e))
        theta += s1[i] * time_step / r
        e = float(e_next[i])
    return {"consumption_m": spent, "mean_phase_error_rad": float(np.mean(errors))}
