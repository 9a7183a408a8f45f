"""Scenario files: validation with one clear line naming the file and the key, exit status 2."""
import subprocess
import sys

import pytest
import yaml

from uav_tracking.cli import main
from uav_tracking.sim.scenario import ConfigError, load_scenario


def write_variant(tmp_path, paper_config, edit):
    document = yaml.safe_load(paper_config.read_text())
    edit(document["/**"]["ros__parameters"])
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml.safe_dump(document))
    return path


def test_paper_scenario_loads(paper_config):
    scenario = load_scenario(paper_config)
    assert [u.profile.uav_id for u in scenario.uavs] == [1, 2]
    assert scenario.n_steps == 2000
    assert scenario.uavs[1].initial_state[0] == -100.0
    assert scenario.uavs[0].profile.noise.sigma_range == 60.0


def _delete(key):
    def edit(params):
        parent = params
        *path, last = key.split(".")
        for part in path:
            parent = parent[part]
        del parent[last]
    return edit


def _set(key, value):
    def edit(params):
        parent = params
        *path, last = key.split(".")
        for part in path:
            parent = parent[part]
        parent[last] = value
    return edit


BAD = [
    (_delete("time_step"), "time_step: missing"),
    (_delete("uav.sigma_range"), "uav.sigma_range: missing"),
    (_set("bogus", 1.0), "bogus: unknown key"),
    (_set("planner.horizn", 9), "planner.horizn: unknown key"),
    # rcl reads `safety: {}` as a parameter named safety, which every node then refuses
    (_set("safety", {}), "safety: an empty section"),
    (_set("wind", {}), "wind: an empty section"),
    (_set("time_step", "fast"), "time_step: expected a number"),
    (_set("time_step", 0.0), "time_step: must be positive"),
    (_set("time_step", 1), "time_step: write 1.0, not 1"),
    (_set("standoff_radius", -500.0), "standoff_radius: must be positive"),
    (_set("uav.sigma_bearing", 0.0), "uav.sigma_bearing: must be positive"),
    (_set("uav2", {"initial_state": [0.0, 0.0, 0.0, 20.0, 0.0], "sigma_range": -1.0}),
     "uav2.sigma_range: must be positive"),
    (_set("uav_ids", []), "uav_ids: the team needs at least one UAV"),
    (_set("uav_ids", [1, 2, 3]), "uav3: missing"),
    (_set("planner.horizon", 2.5), "planner.horizon: expected an integer"),
    (_set("method", "pid"), "method: must be one of"),
    (_set("uav1", {"initial_state": [0.0, 0.0]}), "uav1.initial_state: expected 5 numbers"),
]


@pytest.mark.parametrize("edit,message", BAD)
def test_bad_scenarios_name_file_and_key(tmp_path, paper_config, edit, message):
    path = write_variant(tmp_path, paper_config, edit)
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    assert str(info.value).startswith(str(path))
    assert message in str(info.value)


def test_cli_exits_2_with_one_line_and_no_traceback(tmp_path, paper_config, capsys):
    path = write_variant(tmp_path, paper_config, _set("uav.sigma_range", 0.0))
    assert main(["simulate", "--config", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0] and "uav.sigma_range" in err[0]


def test_cli_missing_file_and_not_yaml(tmp_path, capsys):
    assert main(["simulate", "--config", str(tmp_path / "nope.yaml")]) == 2
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**: [unclosed\n")
    assert main(["simulate", "--config", str(bad)]) == 2
    plain = tmp_path / "plain.yaml"
    plain.write_text("time_step: 0.5\n")
    assert main(["simulate", "--config", str(plain)]) == 2
    assert "'/**'" in capsys.readouterr().err


def test_cli_as_a_process(tmp_path, paper_config):
    path = write_variant(tmp_path, paper_config, _delete("uav_ids"))
    result = subprocess.run([sys.executable, "-m", "uav_tracking.cli", "simulate", "--config", str(path)],
                            capture_output=True, text=True, cwd=paper_config.parent.parent)
    assert result.returncode == 2
    assert "Traceback" not in result.stderr and "uav_ids: missing" in result.stderr
