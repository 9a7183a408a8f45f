"""Table 3: time per planning step, split as the paper splits it."""
from __future__ import annotations

from pathlib import Path
import time

import numpy as np

from .common import PAPER_TABLE3, _config, _say


def experiment_timing(out: Path, quick=False):
    """Per-step time split as in Table 3, with the numpy kernel (sequential), and the default kernel's total."""
    from ..benchmark import capture_instances
    from ..core.kinematics import rollout
    from ..core.planner import PlanningProblem

    result = {"paper_ms": PAPER_TABLE3, "ms": {}}
    for n in (2, 3, 4, 5):
        scenario = _config(f"paper_{n}uav.yaml").with_overrides(duration=100.0 if quick else 300.0)
        instances = capture_instances(scenario, every=2)
        parts = np.zeros(5)
        totals, compiled_totals = [], []
        for ins in instances:
            planner = ins.planner
            t0 = time.perf_counter()
            model = scenario.agent.estimator.model
            model.extrapolate_positions(model.state_from_position_velocity(ins.problem.target_positions[0], [0, 0]),
                                        scenario.time_step, planner.settings.horizon)
            t1 = time.perf_counter()
            for positions in ins.neighbour_positions:
                rollout(np.r_[positions[0], 0.0, 20.0, 0.0], ins.warm_start, planner.limits, scenario.time_step)
            rolled = time.perf_counter()
            PlanningProblem.build(ins.problem.target_positions, ins.neighbour_positions, ins.neighbour_noises)
            t2 = time.perf_counter()
            split = _timed_solve(planner, ins)
            parts += np.array([t1 - t0, t2 - t1, *split])
            totals.append(t2 - t0 + sum(split))
            t3 = time.perf_counter()          # the default kernel as the agent runs it: the sums, solve and clip in one
            planner.plan(ins.state, ins.warm_start, ins.problem.target_positions, ins.neighbour_positions,
                         ins.neighbour_noises)
            compiled_totals.append(time.perf_counter() - t3 + (rolled - t0))
        mean_parts = 1e3 * parts / len(instances)
        result["ms"][str(n)] = {"target_extrapolation": mean_parts[0], "uav_extrapolation": mean_parts[1],
                                "gradient": mean_parts[2], "performance_function": mean_parts[3],
                                "control_update": mean_parts[4], "total_numpy": float(1e3 * np.mean(totals)),
                                "max_numpy": float(1e3 * np.max(totals)),
                                "total_default_kernel": float(1e3 * np.mean(compiled_totals)),
                                "max_default_kernel": float(1e3 * np.max(compiled_totals))}
        _say(f"timing: {n} UAVs done")
    return result


def _timed_solve(planner, ins):
    """Algorithm 1 one candidate at a time with the numpy pieces, timing gradient / J / update."""
    settings = planner.settings
    grad_t = perf_t = update_t = 0.0
    sequence = ins.warm_start.copy()
    t = time.perf_counter()
    cost, gradient = planner.cost_and_gradient(ins.state, sequence, ins.problem)
    grad_t += time.perf_counter() - t
    step_length, iterations = settings.initial_step, 0
    while step_length >= settings.termination_step and iterations < settings.max_iterations:
        t = time.perf_counter()
        candidate = sequence - step_length * planner.search_direction(sequence, gradient)
        update_t += time.perf_counter() - t
        t = time.perf_counter()
        candidate_cost = planner.cost(ins.state, candidate, ins.problem)
        perf_t += time.perf_counter() - t
        iterations += 1
        if candidate_cost < cost:
            sequence = candidate
            t = time.perf_counter()
            cost, gradient = planner.cost_and_gradient(ins.state, sequence, ins.problem)
            grad_t += time.perf_counter() - t
        else:
            step_length *= 0.5
    return grad_t, perf_t, update_t


def report_timing(r):
    lines = ["## Table 3: time per planning step (ms)", "",
             "| UAVs | target extrap. | UAV extrap. | gradient | performance fn | control update | total (numpy) | "
             "max (numpy) | total (default kernel) | paper total / max |", "|---|---|---|---|---|---|---|---|---|---|"]
    for n, row in r["ms"].items():
        paper = PAPER_TABLE3[int(n)]
        lines.append(f"| {n} | {row['target_extrapolation']:.3f} | {row['uav_extrapolation']:.3f} | {row['gradient']:.3f} | "
                     f"{row['performance_function']:.3f} | {row['control_update']:.3f} | {row['total_numpy']:.3f} | "
                     f"{row['max_numpy']:.2f} | {row['total_default_kernel']:.3f} | {paper[5]} / {paper[6]} |")
    lines += ["", "The split is measured on the numpy kernel run one candidate at a time (the default kernel fuses "
                  "the pieces); the paper's machine and language differ, so only the proportions compare.", ""]
    return lines
