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
    text = bench_system.format_system({"ros_graph": {"2": out}})
    assert "ROS graph (lockstep system, one process)" in text and "   2 UAVs" in text
