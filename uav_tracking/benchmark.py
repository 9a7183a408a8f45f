"""``uav-tracking bench``: the planner timed on real problem instances beside three baselines.

Instances are captured from the paper scenario (every solve of a mission: state, warm start,
extrapolated target and neighbours). On the same instances, in the same run, it times:

(a) the project's planner (:class:`~uav_tracking.core.planner.ObservationPlanner`);
(b) :func:`~uav_tracking.reference_planner.reference_solve`, a plain implementation of the same
    Algorithm 1 (module :mod:`uav_tracking.reference_planner`): one horizon step at a time, FIM as H^T R^-1 H with ``np.linalg``, eqs. (24)/(27) with vec and
    d vec(H)/dx, the costate recursion with the 5x5 Jacobians of eq. (23); it must reach the
    same iterates as (a);
(c) ``scipy.optimize.minimize`` (L-BFGS-B, the command box as bounds) on the same objective with
    the analytic gradient, from the same warm start;
(d) CasADi with IPOPT on the same objective, if ``casadi`` is installed.

It also times a 1000 s 2-UAV ``simulate`` and the Monte Carlo runner with 1 and 2 workers.
"""
from __future__ import annotations

from dataclasses import dataclass
import math
import statistics
import time

import numpy as np

from .core.planner import ObservationPlanner, PlanningProblem
from .reference_planner import reference_cost_and_gradient as reference_cost_and_gradient
from .reference_planner import reference_solve as reference_solve


@dataclass
class Instance:
    planner: ObservationPlanner
    state: np.ndarray
    warm_start: np.ndarray
    problem: PlanningProblem
    neighbour_positions: list          # (N_r+1, 2) per neighbour, for the reference
    neighbour_noises: list


def capture_instances(scenario, every: int = 1) -> list[Instance]:
    """Run the scenario in-process and keep every ``every``-th planner call of every UAV."""
    from .core import planner as planner_module
    from .sim.engine import simulate

    captured = []
    original_build = planner_module.PlanningProblem.build
    original_solve = planner_module.ObservationPlanner.solve
    original_plan = planner_module.ObservationPlanner.plan
    pending = {}

    def build(target_positions, neighbour_positions, neighbour_noises, standoff_radius=None, information=None):
        problem = original_build(target_positions, neighbour_positions, neighbour_noises, standoff_radius,
                                 information)
        pending[id(problem)] = ([np.array(p) for p in neighbour_positions], list(neighbour_noises))
        return problem

    def solve(self, state, warm_start, problem):
        positions, noises = pending.pop(id(problem))
        captured.append(Instance(self, np.array(state, float), np.array(warm_start, float), problem,
                                 positions, noises))
        return original_solve(self, state, warm_start, problem)

    planner_module.PlanningProblem.build = staticmethod(build)
    planner_module.ObservationPlanner.solve = solve
    # The compiled plan is build + solve in one call: here the two calls, so that both see every instance.
    planner_module.ObservationPlanner.plan = planner_module.ObservationPlanner.plan_by_calls
    try:
        simulate(scenario)
    finally:
        planner_module.PlanningProblem.build = original_build
        planner_module.ObservationPlanner.solve = original_solve
        planner_module.ObservationPlanner.plan = original_plan
    return captured[::every]


# -- (c) scipy and (d) CasADi -----------------------------------------------------------------
def scipy_solve(planner, instance: Instance):
    from scipy.optimize import minimize

    horizon = len(instance.warm_start)
    bounds = [(planner._lower[0], planner._upper[0]), (planner._lower[1], planner._upper[1])] * horizon

    # J is of order 1e-6 here: scaled by |J(warm start)| so that L-BFGS-B's tolerances mean something.
    scale = abs(planner.cost(instance.state, instance.warm_start, instance.problem)) or 1.0

    def objective(flat):
        cost, gradient = planner.cost_and_gradient(instance.state, flat.reshape(horizon, 2), instance.problem)
        return cost / scale, gradient.ravel() / scale

    result = minimize(objective, instance.warm_start.ravel(), jac=True, method="L-BFGS-B", bounds=bounds)
    sequence = result.x.reshape(horizon, 2)
    return sequence, planner.cost(instance.state, sequence, instance.problem), int(result.nit)


def casadi_available() -> bool:
    try:
        import casadi  # noqa: F401
    except ImportError:
        return False
    return True


def casadi_solve(planner, instance: Instance):
    import casadi as ca

    limits, ts, rd = planner.limits, planner.time_step, planner.standoff_radius
    horizon = len(instance.warm_start)
    a, b = planner.noise.range_information, planner.noise.bearing_information
    flat = ca.MX.sym("u", 2 * horizon)                 # [u_v,0, u_w,0, u_v,1, ...]
    scale = abs(planner.cost(instance.state, instance.warm_start, instance.problem)) or 1.0
    x, y, heading, speed, turn = (float(v) for v in instance.state)
    problem = instance.problem
    total = 0
    for l in range(horizon + 1):
        dx, dy = problem.target_positions[l, 0] - x, problem.target_positions[l, 1] - y
        rho2 = dx * dx + dy * dy
        c = 0.5 * (a + b / rho2)
        s = 0.5 * (a - b / rho2)
        big_c = problem.others_c[l] + c
        big_x = problem.others_x[l] + s * (dx * dx - dy * dy) / rho2
        big_y = problem.others_y[l] + s * 2 * dx * dy / rho2
        total += ca.if_else(rho2 >= rd * rd, big_x ** 2 + big_y ** 2 - big_c ** 2, a * b / rho2)
        if l < horizon:
            x, y, heading, speed, turn = (
                x + ts * speed * ca.cos(heading), y + ts * speed * ca.sin(heading), heading + ts * turn,
                speed + ts / limits.speed_time_constant * (flat[2 * l] - speed),
                turn + ts / limits.turn_rate_time_constant * (flat[2 * l + 1] - turn))
    solver = ca.nlpsol("planner", "ipopt", {"x": flat, "f": total / scale},
                       {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes"})
    lower = np.tile(planner._lower, horizon)
    upper = np.tile(planner._upper, horizon)
    result = solver(x0=instance.warm_start.ravel(), lbx=lower, ubx=upper)
    sequence = np.array(result["x"]).reshape(horizon, 2)
    return sequence, planner.cost(instance.state, sequence, instance.problem), int(solver.stats()["iter_count"])


# -- timing -----------------------------------------------------------------------------------
def _time(solver, instances, repeats=1):
    times, costs, iterations = [], [], []
    for instance in instances:
        best = math.inf
        for _ in range(repeats):
            started = time.perf_counter()
            out = solver(instance)
            best = min(best, time.perf_counter() - started)
        times.append(best)
        costs.append(out[1])
        iterations.append(out[2])
    ms = 1e3 * np.array(times)
    return {"solves": len(instances), "mean_ms": float(ms.mean()), "median_ms": float(np.median(ms)),
            "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(ms.max()),
            "iterations_mean": float(np.mean(iterations))}, np.array(costs)


def _relative(costs, best):
    scale = np.maximum(np.abs(best), 1e-300)
    return {"mean_relative_excess": float(np.mean((costs - best) / scale)),
            "max_relative_excess": float(np.max((costs - best) / scale))}


def bench_team(scenario, reference_instances: int, scipy_instances: int, progress=None) -> dict:
    instances = capture_instances(scenario)
    if progress:
        progress(f"{len(scenario.uavs)} UAVs: {len(instances)} instances captured")
    rng = np.random.default_rng(0)
    subset = sorted(rng.choice(len(instances), size=min(reference_instances, len(instances)), replace=False))
    chosen = [instances[i] for i in subset]
    fast_all, _ = _time(lambda ins: _fast(ins), instances)
    fast, fast_costs = _time(lambda ins: _fast(ins), chosen, repeats=3)
    numpy_kernel, numpy_costs = _time(lambda ins: _numpy(ins), chosen, repeats=3)
    reference, reference_costs = _time(lambda ins: reference_solve(ins.planner, ins), chosen)
    same = np.abs(reference_costs - fast_costs) <= 1e-9 * np.maximum(np.abs(reference_costs), 1e-300)
    few = chosen[:scipy_instances]
    scipy_stats, scipy_costs = _time(lambda ins: scipy_solve(ins.planner, ins), few)
    results = {"a_planner_all_instances": fast_all, "a_planner": fast, "a_planner_numpy_kernel": numpy_kernel,
               "b_reference": reference,
               "c_scipy_lbfgsb": scipy_stats,
               "speedup_vs_reference_median": reference["median_ms"] / fast["median_ms"],
               "speedup_vs_scipy_median": scipy_stats["median_ms"] / fast["median_ms"],
               "speedup_compiled_vs_numpy_median": numpy_kernel["median_ms"] / fast["median_ms"],
               "numpy_kernel_same_objective_1e-9": int(np.sum(np.abs(numpy_costs - fast_costs)
                                                          <= 1e-9 * np.abs(numpy_costs))),
               "same_objective_as_reference_1e-9": int(same.sum()),
               "compared_with_reference": len(chosen),
               "max_relative_difference_vs_reference": float(np.max(
                   np.abs(reference_costs - fast_costs) / np.maximum(np.abs(reference_costs), 1e-300)))}
    best = np.minimum(fast_costs[:len(few)], scipy_costs)
    candidates = {"a_planner": fast_costs[:len(few)], "b_reference": reference_costs[:len(few)],
                  "c_scipy_lbfgsb": scipy_costs}
    if casadi_available():
        casadi_stats, casadi_costs = _time(lambda ins: casadi_solve(ins.planner, ins), few)
        results["d_casadi_ipopt"] = casadi_stats
        candidates["d_casadi_ipopt"] = casadi_costs
        best = np.minimum(best, casadi_costs)
    else:
        results["d_casadi_ipopt"] = "casadi is not installed (pip install casadi to include it)"
    best = np.minimum(best, reference_costs[:len(few)])
    results["objective_vs_best"] = {name: _relative(costs, best) for name, costs in candidates.items()}
    return results


def _numpy(instance):
    result = instance.planner.solve_numpy(instance.state, instance.warm_start, instance.problem)
    return result.sequence, result.cost, result.iterations


def _fast(instance):
    result = instance.planner.solve(instance.state, instance.warm_start, instance.problem)
    return result.sequence, result.cost, result.iterations


def per_uav_scaling(config_for, sizes, duration, progress=None) -> dict:
    """Median time of the planning step per UAV as the agent runs it on captured instances
    (:meth:`~.core.planner.ObservationPlanner.plan`: the neighbours' FIM sums, the solve, the
    projection; the extrapolated positions are the captured ones)."""
    from .sim.scenario import load_scenario

    out = {}
    for size in sizes:
        scenario = load_scenario(config_for(size)).with_overrides(duration=duration)
        instances = capture_instances(scenario, every=3)
        times = []
        for ins in instances:
            started = time.perf_counter()
            ins.planner.plan(ins.state, ins.warm_start, ins.problem.target_positions, ins.neighbour_positions,
                             ins.neighbour_noises)
            times.append(time.perf_counter() - started)
        out[str(size)] = float(1e3 * np.median(times))
        if progress:
            progress(f"{size} UAVs: {out[str(size)]:.3f} ms median per UAV planning step")
    return out


def run_benchmarks(config_dir, quick=False, progress=None) -> dict:
    from .sim.engine import simulate
    from .sim.montecarlo import run_montecarlo
    from .sim.scenario import load_scenario

    say = progress or (lambda message: None)
    duration = 200.0 if quick else 1000.0
    results = {"machine_note": "medians and ratios come from this one run (shared, noisy machine)"}
    for n_uavs in (2, 5):
        scenario = load_scenario(f"{config_dir}/paper_{n_uavs}uav.yaml").with_overrides(duration=duration)
        results[f"{n_uavs}_uavs"] = bench_team(scenario, 40 if quick else 200, 10 if quick else 40, say)
        say(f"{n_uavs} UAVs: planner median {results[f'{n_uavs}_uavs']['a_planner_all_instances']['median_ms']:.3f} ms")
    paper = load_scenario(f"{config_dir}/paper_2uav.yaml")
    walls = []
    for _ in range(1 if quick else 3):
        started = time.perf_counter()
        simulate(paper)
        walls.append(time.perf_counter() - started)
    results["simulate_1000s_2uav_wall_s"] = {"median": statistics.median(walls), "runs": walls}
    say(f"simulate 1000 s, 2 UAVs: {statistics.median(walls):.2f} s")
    missions = 4 if quick else 8
    for workers in (1, 2):
        started = time.perf_counter()
        run_montecarlo(paper, range(missions), workers)
        elapsed = time.perf_counter() - started
        results[f"montecarlo_missions_per_minute_{workers}_workers"] = 60.0 * missions / elapsed
        say(f"Monte Carlo with {workers} worker(s): {60.0 * missions / elapsed:.1f} missions per minute")
    sizes = (2, 3, 5) if quick else (2, 3, 4, 5, 7, 10)
    results["planning_step_median_ms_by_team_size"] = per_uav_scaling(
        lambda n: _team_config(config_dir, n), sizes, 100.0 if quick else 300.0, say)
    return results


def _team_config(config_dir, n_uavs):
    """The paper scenario with ``n_uavs`` UAVs in a line to the west (a temporary file for 6+).
    Where the separation layer's default 100 m does not fit the team on the standoff circle (more
    than 31 UAVs at r_d = 500 m, which the scenario check refuses), it is half their spacing."""
    import math
    from pathlib import Path
    import tempfile

    import yaml

    from .sim.rcl_yaml import dump_parameters
    from .sim.scenario import SCHEMA

    path = Path(config_dir) / f"paper_{n_uavs}uav.yaml"
    if path.exists():
        return path
    document = yaml.safe_load((Path(config_dir) / "paper_2uav.yaml").read_text())
    params = document["/**"]["ros__parameters"]
    params["uav_ids"] = list(range(1, n_uavs + 1))
    for key in [k for k in params if k.startswith("uav") and k[3:].isdigit()]:
        del params[key]
    for i in range(1, n_uavs + 1):
        params[f"uav{i}"] = {"initial_state": [-100.0 * (i - 1), 0.0, 0.0, 20.0, 0.0]}
    spacing = 2.0 * params["standoff_radius"] * math.sin(math.pi / n_uavs)
    if params.get("safety", {}).get("min_separation", SCHEMA["safety"]["min_separation"][2]) >= spacing:
        params.setdefault("safety", {})["min_separation"] = float(math.floor(spacing / 2.0))
    handle = tempfile.NamedTemporaryFile("w", suffix=f"_{n_uavs}uav.yaml", delete=False)
    handle.write(dump_parameters(document))
    handle.close()
    return handle.name


def format_results(results) -> str:
    lines = []
    for team in ("2_uavs", "5_uavs"):
        r = results[team]
        lines.append(f"{team.replace('_', ' ')}: solve time per UAV (ms)   mean   median   p99    max   iterations")
        for key, label in (("a_planner_all_instances", "(a) planner, all instances"),
                           ("a_planner", "(a) planner, compared set"),
                           ("a_planner_numpy_kernel", "(a) with the numpy kernel"), ("b_reference", "(b) reference"),
                           ("c_scipy_lbfgsb", "(c) scipy L-BFGS-B"), ("d_casadi_ipopt", "(d) CasADi IPOPT")):
            s = r.get(key)
            if isinstance(s, dict):
                lines.append(f"  {label:<28} {s['mean_ms']:7.3f} {s['median_ms']:7.3f} {s['p99_ms']:7.3f} "
                             f"{s['max_ms']:7.3f} {s['iterations_mean']:7.2f}")
            elif s:
                lines.append(f"  {label:<28} {s}")
        lines.append(f"  speed-up (median): {r['speedup_vs_reference_median']:.1f}x over (b), "
                     f"{r['speedup_vs_scipy_median']:.1f}x over (c); same objective as (b) to 1e-9 on "
                     f"{r['same_objective_as_reference_1e-9']}/{r['compared_with_reference']} instances; "
                     f"compiled kernel {r['speedup_compiled_vs_numpy_median']:.1f}x over the numpy kernel "
                     f"(same objective on {r['numpy_kernel_same_objective_1e-9']}/{r['compared_with_reference']})")
        for name, rel in r["objective_vs_best"].items():
            lines.append(f"  objective {name}: mean excess over the best {rel['mean_relative_excess']:.2e}, "
                         f"max {rel['max_relative_excess']:.2e}")
    lines.append(f"simulate, 1000 s, 2 UAVs: {results['simulate_1000s_2uav_wall_s']['median']:.2f} s wall")
    for workers in (1, 2):
        lines.append(f"Monte Carlo, {workers} worker(s): "
                     f"{results[f'montecarlo_missions_per_minute_{workers}_workers']:.1f} missions per minute")
    scaling = results["planning_step_median_ms_by_team_size"]
    lines.append("planning step per UAV (ms, median) by team size: "
                 + ", ".join(f"{n}: {ms:.3f}" for n, ms in scaling.items()))
    return "\n".join(lines)


