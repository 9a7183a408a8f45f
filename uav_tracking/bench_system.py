"""``uav-tracking bench --ros`` and ``--team-sizes``: where the time goes beyond the planner kernel.

- The ROS graph: lockstep ``system`` missions per team size, their wall time and the CPU time of
  every node process (the launcher's children, from ``getrusage``), per UAV-step in steady state.
- Teams: ``simulate`` of the paper scenario with N UAVs in a line, the mission's wall time and
  the median time of one UAV's step (local track, fusion, planning, separation) from the agent's
  own clock, so that the growth with the team is seen per UAV.
- Start-up: ``uav-tracking --help`` in a fresh interpreter.

Every figure is a median or a total from this one run (the machine is shared and noisy).
"""
from __future__ import annotations

import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _system_run(config, duration):
    """(wall s, CPU s of every node process) of one lockstep ``system`` run."""
    from .ros.system import run_system

    with tempfile.TemporaryDirectory() as folder:
        before, started = _children_cpu_s(), time.perf_counter()
        run_system(config, seed=1, duration=duration, bag=Path(folder) / "bag", progress=False)
        return time.perf_counter() - started, _children_cpu_s() - before


def ros_graph(config_for, sizes=(2, 5), duration=60.0, say=None) -> dict:
    """{n: {...}} per team size: a lockstep ``system`` run of ``duration`` and one of twice it.
    The CPU per UAV-step is the difference of the two over the difference of their UAV-steps:
    the steady cost of a step, without the processes' start-up (imports, discovery), which is
    reported apart (the short run's CPU less its steps at the steady rate)."""
    from .sim.scenario import load_scenario

    out = {}
    for n_uavs in sizes:
        config = config_for(n_uavs)
        steps = [load_scenario(config).with_overrides(duration=d).n_steps for d in (duration, 2 * duration)]
        (wall_short, cpu_short), (wall_long, cpu_long) = (_system_run(config, d) for d in (duration, 2 * duration))
        per_step = (cpu_long - cpu_short) / (n_uavs * (steps[1] - steps[0]))
        out[str(n_uavs)] = {"duration_s": 2 * duration, "wall_s": wall_long, "cpu_s": cpu_long,
                            "steps": steps[1], "cpu_ms_per_uav_step": 1e3 * per_step,
                            "wall_ms_per_step": 1e3 * (wall_long - wall_short) / (steps[1] - steps[0]),
                            "startup_cpu_s": cpu_short - per_step * n_uavs * steps[0]}
        if say:
            r = out[str(n_uavs)]
            say(f"system, {n_uavs} UAVs, {2 * duration:g} s: {wall_long:.1f} s wall, {cpu_long:.1f} s CPU; "
                f"{r['cpu_ms_per_uav_step']:.2f} ms CPU per UAV-step, start-up {r['startup_cpu_s']:.1f} s CPU")
    return out


def team_sizes(config_for, sizes, duration=1000.0, say=None) -> dict:
    """{n: {wall_s, step_ms_per_uav, solve_ms_median}} of ``simulate`` with n UAVs."""
    from .sim.engine import simulate
    from .sim.scenario import load_scenario

    out = {}
    for n_uavs in sizes:
        scenario = load_scenario(config_for(n_uavs)).with_overrides(duration=duration, seed=1)
        started = time.perf_counter()
        record = simulate(scenario)
        wall = time.perf_counter() - started
        solve = record.solve_times[np.isfinite(record.solve_times)]
        out[str(n_uavs)] = {"wall_s": wall, "step_ms_per_uav": 1e3 * wall / (n_uavs * scenario.n_steps),
                            "solve_ms_median": float(1e3 * np.median(solve)) if solve.size else None}
        if say:
            say(f"simulate, {n_uavs} UAVs, {duration:g} s: {wall:.1f} s wall, "
                f"{out[str(n_uavs)]['step_ms_per_uav']:.3f} ms per UAV-step")
    return out


def startup(repeats=5) -> dict:
    """Median wall time of ``uav-tracking --help`` in a fresh interpreter."""
    walls = []
    for _ in range(repeats):
        started = time.perf_counter()
        subprocess.run([sys.executable, "-m", "uav_tracking.cli", "--help"], capture_output=True, check=True)
        walls.append(time.perf_counter() - started)
    return {"median_s": statistics.median(walls), "runs": walls}


def format_system(results) -> str:
    lines = []
    if "ros_graph" in results:
        lines.append("ROS graph (lockstep system): team  mission (s)  wall (s)  CPU (s)  CPU per UAV-step (ms)  "
                     "wall per step (ms)  start-up CPU (s)")
        for n, r in results["ros_graph"].items():
            lines.append(f"  {n:>4} UAVs {r['duration_s']:11.0f} {r['wall_s']:9.1f} {r['cpu_s']:8.1f} "
                         f"{r['cpu_ms_per_uav_step']:14.2f} {r['wall_ms_per_step']:19.1f} {r['startup_cpu_s']:17.1f}")
    if "team_sizes" in results:
        lines.append("simulate by team size:       team   wall (s)   per UAV-step (ms)   solve median (ms)")
        for n, r in results["team_sizes"].items():
            solve = "-" if r["solve_ms_median"] is None else f"{r['solve_ms_median']:.3f}"
            lines.append(f"  {n:>4} UAVs {r['wall_s']:10.1f} {r['step_ms_per_uav']:12.3f} {solve:>18}")
    if "startup" in results:
        lines.append(f"start-up (uav-tracking --help): {results['startup']['median_s']:.2f} s median")
    return "\n".join(lines)
