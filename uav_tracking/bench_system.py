"""``uav-tracking bench --ros`` and ``--team-sizes``: where the time goes beyond the planner kernel.

- The ROS graph: lockstep ``system`` missions per team size, their wall time and the CPU time of
  every node process (the launcher's children, from ``getrusage``), per UAV-step in steady state;
  the nodes in one process (``system``'s default) and in a process each.
- Teams: ``simulate`` of the paper scenario with N UAVs in a line, the mission's wall time and
  the median time of one UAV's step (local track, fusion, planning, separation) from the agent's
  own clock, so that the growth with the team is seen per UAV.
- The paper mission: ``uav-tracking simulate`` of the 1000 s, 2-UAV scenario, the whole command.
- Start-up: ``uav-tracking --help`` in a fresh interpreter.
- Instructions (``--instructions``): ``simulate`` under valgrind's callgrind, the instructions
  per UAV-step; a count, not a time, so it repeats (to about 0.01% per UAV-step) whatever else
  the machine does, and an A/B of two versions needs one run each.

Every figure is a median or a total from this one run (the machine is shared and noisy).
"""
from __future__ import annotations

import os
import re
import resource
import shutil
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


def _system_run(config, duration, processes):
    """(wall s, CPU s of every node process, the steps' CPU s or None) of one lockstep ``system``
    run. The steps' CPU is what the orchestrator's process used from step 0's clock to the last
    step (its log's :data:`~.ros.orchestrator.STEPS_CPU_LINE`): with every node in that process,
    the graph's cost without start-up and bag close; None with a process per node."""
    from .ros.orchestrator import STEPS_CPU_LINE
    from .ros.system import run_system

    with tempfile.TemporaryDirectory() as folder:
        before, started = _children_cpu_s(), time.perf_counter()
        run_system(config, seed=1, duration=duration, bag=Path(folder) / "bag", progress=False,
                   processes=processes)
        wall, cpu = time.perf_counter() - started, _children_cpu_s() - before
        steps_cpu = None
        if processes == "one":
            found = re.search(re.escape(STEPS_CPU_LINE) + r" ([0-9.]+) s",
                              (Path(folder) / "bag.logs" / "mission.log").read_text(errors="replace"))
            steps_cpu = float(found.group(1)) if found else None
        return wall, cpu, steps_cpu


def ros_graph(config_for, sizes=(2, 5), duration=60.0, say=None, processes="one", repeats=3) -> dict:
    """{n: {...}} per team size: a lockstep ``system`` run of ``duration`` and one of twice it, its
    nodes in one process or a process each (``processes``, as ``system --processes``), each pair
    ``repeats`` times. The CPU per UAV-step is the difference of a pair over the difference of
    their UAV-steps: the steady cost of a step, without the processes' start-up (imports,
    discovery), which is reported apart (the short run's CPU less its steps at the steady rate);
    every figure is the median over the pairs (one pair moved by 10-20% from run to run here)."""
    from .sim.scenario import load_scenario

    out = {}
    for n_uavs in sizes:
        config = config_for(n_uavs)
        steps = [load_scenario(config).with_overrides(duration=d).n_steps for d in (duration, 2 * duration)]
        pairs = [[_system_run(config, d, processes) for d in (duration, 2 * duration)] for _ in range(repeats)]
        per_step = statistics.median((long[1] - short[1]) / (n_uavs * (steps[1] - steps[0])) for short, long in pairs)
        out[str(n_uavs)] = {"duration_s": 2 * duration, "repeats": repeats,
                            "wall_s": statistics.median(long[0] for _, long in pairs),
                            "cpu_s": statistics.median(long[1] for _, long in pairs),
                            "steps": steps[1], "cpu_ms_per_uav_step": 1e3 * per_step,
                            "cpu_ms_per_uav_step_runs": [1e3 * (long[1] - short[1]) / (n_uavs * (steps[1] - steps[0]))
                                                         for short, long in pairs],
                            "wall_ms_per_step": 1e3 * statistics.median(
                                (long[0] - short[0]) / (steps[1] - steps[0]) for short, long in pairs),
                            "startup_cpu_s": statistics.median(short[1] for short, _ in pairs)
                            - per_step * n_uavs * steps[0]}
        if all(run[2] is not None for pair in pairs for run in pair):
            # One process: its CPU over the steps, a pair's difference again (the first steps' one-off
            # work, the layouts and caches every node makes, cancels too), without the start-up's noise.
            steady = [1e3 * (long[2] - short[2]) / (n_uavs * (steps[1] - steps[0])) for short, long in pairs]
            out[str(n_uavs)].update(steps_cpu_ms_per_uav_step=statistics.median(steady),
                                    steps_cpu_ms_per_uav_step_runs=steady,
                                    steps_cpu_s_runs=[[short[2], long[2]] for short, long in pairs])
        if say:
            r = out[str(n_uavs)]
            steady = (f"; over the steps {r['steps_cpu_ms_per_uav_step']:.2f} ms CPU per UAV-step"
                      if "steps_cpu_ms_per_uav_step" in r else "")
            say(f"system --processes {processes}, {n_uavs} UAVs, {2 * duration:g} s (median of {repeats}): "
                f"{r['wall_s']:.1f} s wall, {r['cpu_s']:.1f} s CPU; "
                f"{r['cpu_ms_per_uav_step']:.2f} ms CPU per UAV-step, start-up {r['startup_cpu_s']:.1f} s CPU{steady}")
    return out


PAPER_STEPS = 2000       # the paper mission: 1000 s at Ts = 0.5 s


def team_sizes(config_for, sizes, duration=1000.0, say=None) -> dict:
    """{n: {...}} of ``simulate`` with n UAVs: the mission's wall time and its time per UAV-step
    (everything: radars, vehicles, links, records), the median agent step (one UAV's observe +
    decide, from the simulator's clock: local track, fusion, planning, separation), the median
    planner solve, and the wall time a 1000 s mission would take at this run's rate per step."""
    from .sim.engine import simulate
    from .sim.scenario import load_scenario

    out = {}
    for n_uavs in sizes:
        scenario = load_scenario(config_for(n_uavs)).with_overrides(duration=duration, seed=1)
        started = time.perf_counter()
        record = simulate(scenario)
        wall = time.perf_counter() - started
        solve = record.solve_times[np.isfinite(record.solve_times)]
        agent = record.agent_steps[np.isfinite(record.agent_steps)]
        out[str(n_uavs)] = {"duration_s": duration, "wall_s": wall,
                            "step_ms_per_uav": 1e3 * wall / (n_uavs * scenario.n_steps),
                            "agent_step_us_median": float(1e6 * np.median(agent)) if agent.size else None,
                            "solve_ms_median": float(1e3 * np.median(solve)) if solve.size else None,
                            "projected_1000s_wall_s": wall * PAPER_STEPS / scenario.n_steps}
        if say:
            r = out[str(n_uavs)]
            say(f"simulate, {n_uavs} UAVs, {duration:g} s: {wall:.1f} s wall, "
                f"{r['step_ms_per_uav']:.3f} ms per UAV-step, agent step median {r['agent_step_us_median']:.0f} us")
    return out


def paper_mission(config, repeats=3) -> dict:
    """Median wall time of the whole command ``uav-tracking simulate --config CONFIG --seed 1``
    (the 1000 s paper mission, start-up included) in a fresh interpreter."""
    walls = []
    for _ in range(repeats):
        started = time.perf_counter()
        subprocess.run([sys.executable, "-m", "uav_tracking.cli", "simulate", "--config", str(config), "--seed", "1"],
                       capture_output=True, check=True)
        walls.append(time.perf_counter() - started)
    return {"median_s": statistics.median(walls), "runs": walls}


def startup(repeats=5) -> dict:
    """Median wall time of ``uav-tracking --help`` in a fresh interpreter."""
    walls = []
    for _ in range(repeats):
        started = time.perf_counter()
        subprocess.run([sys.executable, "-m", "uav_tracking.cli", "--help"], capture_output=True, check=True)
        walls.append(time.perf_counter() - started)
    return {"median_s": statistics.median(walls), "runs": walls}


# One BLAS thread, a fixed hash seed, and no progress bar: tqdm redraws by wall time, so under
# callgrind (fifty times slower) a loaded machine counts more of its work. count_instructions of
# `simulate --config config/paper_2uav.yaml --seed 1 --duration 120` at load 20, twice each:
# 1367.8 / 1366.2 M with the bar, 1346.7 / 1346.1 M with TQDM_DISABLE=1 (fifteenth speed sitting).
CALLGRIND_ENV = {"OPENBLAS_NUM_THREADS": "1", "PYTHONHASHSEED": "0", "TQDM_DISABLE": "1"}


def count_instructions(command, env=None) -> int:
    """Instructions executed by ``command`` and its children, counted by valgrind's callgrind
    (the sum of every process's ``totals:``), with one BLAS thread (an idle OpenBLAS thread's
    spinning is counted too), a fixed hash seed and tqdm's bars off (:data:`CALLGRIND_ENV`): the
    same count run after run, give or take a few ten thousand instructions (seen: 40-70 thousand,
    on 34 million and on 1.5 billion).
    Raises FileNotFoundError without valgrind, CalledProcessError if the command fails."""
    valgrind = shutil.which("valgrind")
    if valgrind is None:
        raise FileNotFoundError("valgrind is not on PATH (Debian: apt install valgrind)")
    with tempfile.TemporaryDirectory() as folder:
        subprocess.run([valgrind, "--tool=callgrind", "--trace-children=yes",
                        f"--callgrind-out-file={folder}/callgrind.%p", *command],
                       env={**os.environ, **CALLGRIND_ENV, **(env or {})}, capture_output=True, check=True)
        return sum(int(line.split()[1]) for out in Path(folder).glob("callgrind.*")
                   for line in out.read_text().splitlines() if line.startswith("totals:"))


def instructions(config_for, sizes=(2, 5), durations=(20.0, 120.0), say=None) -> dict:
    """{n: {...}} per team size: the instructions of ``uav-tracking simulate --seed 1`` of the two
    ``durations``, and their difference per UAV-step (the steady cost of one UAV's step with its
    share of the simulator: truth, radar, links, records; start-up cancels out, when both runs
    find the same bytecode cache: an uncounted run first writes it)."""
    from .sim.scenario import load_scenario

    out = {}
    for n_uavs in sizes:
        config = config_for(n_uavs)
        steps = [load_scenario(config).with_overrides(duration=d).n_steps for d in durations]
        commands = [[sys.executable, "-m", "uav_tracking.cli", "simulate", "--config", str(config), "--seed", "1",
                     "--duration", f"{d:g}"] for d in durations]
        # One uncounted run first: the first after an edit compiles the changed modules and writes
        # their bytecode, which only the short count would pay (2.945 M per UAV-step came out
        # 1.428 M with a cold cache, review).
        subprocess.run(commands[0], capture_output=True, check=True)
        counts = [count_instructions(command) for command in commands]
        per_step = (counts[1] - counts[0]) / (n_uavs * (steps[1] - steps[0]))
        out[str(n_uavs)] = {"durations_s": list(durations), "instructions": counts,
                            "instructions_per_uav_step": per_step,
                            "startup_instructions": counts[0] - per_step * n_uavs * steps[0]}
        if say:
            say(f"simulate under callgrind, {n_uavs} UAVs, {durations[0]:g} and {durations[1]:g} s: "
                f"{per_step / 1e6:.3f} M instructions per UAV-step")
    return out


def format_system(results) -> str:
    lines = []
    for key, layout in (("ros_graph", "one process"), ("ros_graph_per_node", "a process per node")):
        if key not in results:
            continue
        lines.append(f"ROS graph (lockstep system, {layout}): team  mission (s)  wall (s)  CPU (s)  "
                     "CPU per UAV-step (ms): over the steps  by difference  wall per step (ms)  start-up CPU (s)")
        for n, r in results[key].items():
            steady = r.get("steps_cpu_ms_per_uav_step")
            lines.append(f"  {n:>4} UAVs {r['duration_s']:11.0f} {r['wall_s']:9.1f} {r['cpu_s']:8.1f} "
                         f"{'-' if steady is None else format(steady, '.2f'):>36} {r['cpu_ms_per_uav_step']:14.2f} "
                         f"{r['wall_ms_per_step']:19.1f} {r['startup_cpu_s']:17.1f}")
    if "team_sizes" in results:
        lines.append("simulate by team size:  team  mission (s)  wall (s)  per UAV-step (ms)  agent step median (us)  "
                     "solve median (ms)  1000 s mission at this rate (s)")
        for n, r in results["team_sizes"].items():
            solve = "-" if r["solve_ms_median"] is None else f"{r['solve_ms_median']:.3f}"
            agent = "-" if r.get("agent_step_us_median") is None else f"{r['agent_step_us_median']:.0f}"
            lines.append(f"  {n:>4} UAVs {r.get('duration_s', float('nan')):11.0f} {r['wall_s']:9.1f} "
                         f"{r['step_ms_per_uav']:18.3f} {agent:>23} {solve:>18} "
                         f"{r.get('projected_1000s_wall_s', float('nan')):31.1f}")
    if "paper_mission" in results:
        lines.append(f"uav-tracking simulate of the 1000 s paper mission (2 UAVs), whole command: "
                     f"{results['paper_mission']['median_s']:.2f} s median of {len(results['paper_mission']['runs'])}")
    if "instructions" in results:
        lines.append("simulate under callgrind:  team  instructions per UAV-step (M)  start-up (M)")
        for n, r in results["instructions"].items():
            lines.append(f"  {n:>4} UAVs {r['instructions_per_uav_step'] / 1e6:31.3f} {r['startup_instructions'] / 1e6:13.0f}")
    if "startup" in results:
        lines.append(f"start-up (uav-tracking --help): {results['startup']['median_s']:.2f} s median")
    return "\n".join(lines)
