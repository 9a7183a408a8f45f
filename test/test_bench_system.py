"""``bench --team-sizes``' figures: the agent step the simulator times, the team table and the
whole ``simulate`` command, on short missions (the speed itself is measured by ``make bench``,
not asserted here)."""
from __future__ import annotations

import numpy as np
import pytest

from uav_tracking import bench_system
from uav_tracking.benchmark import _team_config
from uav_tracking.sim.engine import simulate
from uav_tracking.sim.scenario import load_scenario

from conftest import CONFIG
from ros_helpers import short_scenario


def test_simulate_times_each_live_uavs_agent_step_and_nothing_else():
    scenario = load_scenario(CONFIG / "paper_2uav.yaml").with_overrides(duration=20.0, seed=1)
    record = simulate(scenario)
    assert record.agent_steps.shape == (scenario.n_steps, 2)
    assert np.all(np.isfinite(record.agent_steps)) and np.all(record.agent_steps > 0.0)
    # observe + decide is a part of the planner's solve's caller: never less than the solve it contains
    assert np.all(record.agent_steps >= record.solve_times)


def test_a_lost_uav_has_no_agent_step_after_its_loss():
    scenario = load_scenario(CONFIG / "paper_2uav.yaml", faults=CONFIG / "faults" / "lose_uav2_at_300s.yaml")
    record = simulate(scenario.with_overrides(duration=310.0, seed=1))
    lost = record.modes[:, 1] == "lost"
    assert lost.any() and np.all(np.isnan(record.agent_steps[lost, 1]))
    assert np.all(np.isfinite(record.agent_steps[:, 0]))


def test_the_team_table_reports_the_agent_step_and_the_1000_s_projection():
    results = {"team_sizes": bench_system.team_sizes(lambda n: _team_config(CONFIG, n), [2, 3], duration=10.0)}
    for n in ("2", "3"):
        row = results["team_sizes"][n]
        assert row["agent_step_us_median"] > 0.0 and row["solve_ms_median"] > 0.0
        assert row["projected_1000s_wall_s"] == row["wall_s"] * 100     # 2000 steps against 20
        assert row["step_ms_per_uav"] * 1e3 >= row["agent_step_us_median"]   # the step includes the agent's
    text = bench_system.format_system(results)
    assert "agent step median (us)" in text and "   3 UAVs" in text


def test_the_paper_mission_figure_is_the_whole_command(tmp_path):
    config = short_scenario(CONFIG / "paper_2uav.yaml", tmp_path / "short.yaml", duration=5.0)
    out = bench_system.paper_mission(config, repeats=1)
    assert len(out["runs"]) == 1 and out["median_s"] == out["runs"][0] > 0.0
    assert "whole command" in bench_system.format_system({"paper_mission": out})


def test_every_team_of_the_bench_is_a_scenario_the_check_accepts():
    """`make bench` stopped at its 50-UAV team: 100 m of separation does not fit 50 UAVs on the
    500 m standoff circle (63 m apart), which the scenario check refuses since 369c1b6."""
    import math

    import yaml

    from uav_tracking.ros.host import check_params_file

    for n in (2, 5, 10, 20, 31, 32, 50):
        path = _team_config(CONFIG, n)
        check_params_file(path)                   # what the nodes accept too (an empty safety: {} was not)
        assert yaml.safe_load(open(path))["/**"]["ros__parameters"].get("safety", {"x": 1}) != {}
        scenario = load_scenario(path)
        spacing = 2.0 * scenario.standoff_radius * math.sin(math.pi / n)
        assert len(scenario.uavs) == n and scenario.agent.safety.min_separation < spacing
        assert scenario.agent.safety.min_separation == (100.0 if n <= 31 else float(math.floor(spacing / 2.0)))


def test_the_ros_graph_figure_is_the_median_over_repeated_pairs_of_missions():
    import statistics

    out = bench_system.ros_graph(lambda n: _team_config(CONFIG, n), (2,), 5.0, processes="one", repeats=2)["2"]
    assert out["repeats"] == 2 and len(out["cpu_ms_per_uav_step_runs"]) == 2
    assert out["cpu_ms_per_uav_step"] == pytest.approx(statistics.median(out["cpu_ms_per_uav_step_runs"]), rel=1e-12)
    assert out["steps"] == 20 and out["wall_s"] > 0.0 and out["cpu_s"] > 0.0
    # Every run's CPU over its steps (the orchestrator's log, every node in its process): a part of
    # the run's CPU, which also holds the start-up and the bag's close; the figure is the pairs'
    # difference per UAV-step, as the other.
    runs, seconds = out["steps_cpu_ms_per_uav_step_runs"], out["steps_cpu_s_runs"]
    assert len(runs) == len(seconds) == 2
    assert out["steps_cpu_ms_per_uav_step"] == pytest.approx(statistics.median(runs), rel=1e-12)
    assert all(0.0 < short and 0.0 < long < out["cpu_s"] * 1.5 for short, long in seconds)
    assert runs == [pytest.approx(1e3 * (long - short) / (2 * 10)) for short, long in seconds]
    text = bench_system.format_system({"ros_graph": {"2": out}})
    assert "ROS graph (lockstep system, one process)" in text and "   2 UAVs" in text
    assert f"{out['steps_cpu_ms_per_uav_step']:.2f}" in text and "over the steps" in text


needs_valgrind = pytest.mark.skipif(__import__("shutil").which("valgrind") is None, reason="no valgrind on PATH")


@needs_valgrind
def test_callgrind_counts_repeat_and_include_the_children():
    """The count is what makes an A/B meaningful on a loaded machine: the same command twice gives
    the same count give or take a fixed few ten thousand instructions (of 1.3 billion for a
    `simulate`), more work gives more, and a child process is counted with its parent."""
    import sys

    python = [sys.executable, "-I", "-S"]                       # no site: a short start
    loop = "sum(i * i for i in range({}))"
    small = [bench_system.count_instructions([*python, "-c", loop.format(10 ** 4)]) for _ in range(2)]
    large = bench_system.count_instructions([*python, "-c", loop.format(10 ** 5)])
    assert abs(small[0] - small[1]) < 500_000                  # seen: 40-70 thousand, whatever the command
    assert large - small[0] > 5 * (10 ** 5 - 10 ** 4)           # at least a few instructions per iteration
    busy = bench_system.count_instructions([*python, "-c", loop.format(3 * 10 ** 5)])
    child = f"import subprocess, sys; subprocess.run([sys.executable, '-I', '-S', '-c', {loop.format(3 * 10 ** 5)!r}])"
    both = bench_system.count_instructions([*python, "-c", child])
    assert both > busy + small[0] / 2          # the busy child's count and its parent's start


@needs_valgrind
def test_the_instruction_figure_is_the_difference_of_two_missions_per_uav_step():
    out = bench_system.instructions(lambda n: _team_config(CONFIG, n), (2,), (1.0, 3.0))["2"]
    short, long = out["instructions"]
    assert long > short > 0
    assert out["instructions_per_uav_step"] == (long - short) / (2 * 4)    # 4 more steps of 0.5 s, 2 UAVs
    assert out["startup_instructions"] == pytest.approx(short - out["instructions_per_uav_step"] * 2 * 2)
    assert "instructions per UAV-step" in bench_system.format_system({"instructions": {"2": out}})


def test_bench_instructions_without_valgrind_exits_2_before_any_bench(tmp_path):
    import subprocess
    import sys

    empty = tmp_path / "bin"
    empty.mkdir()
    done = subprocess.run([sys.executable, "-m", "uav_tracking.cli", "bench", "--instructions"],
                          env={"PATH": str(empty), "HOME": str(tmp_path)}, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done.stderr
    assert "valgrind is not on PATH" in done.stderr and "Traceback" not in done.stderr
