"""The experiments: the noise-scaling invariance (exact), short runs of each, the GeoLife run."""
from pathlib import Path

import numpy as np
import pytest

from uav_tracking import experiments
from uav_tracking.sim.engine import simulate
from uav_tracking.sim.scenario import load_scenario

from conftest import CONFIG
from test_trajectory import GEOLIFE


def test_scaling_both_noises_leaves_the_trajectories_unchanged_without_measurement_noise():
    base = load_scenario(CONFIG / "paper_2uav.yaml").with_overrides(duration=150.0)
    reference = simulate(base, measurement_noise=False)
    scaled = simulate(experiments.scaled_scenario(base, 2.0), measurement_noise=False)
    np.testing.assert_array_equal(scaled.states, reference.states)
    # A factor that is not a power of two changes the rounding, not the trajectories.
    other = simulate(experiments.scaled_scenario(base, 3.0), measurement_noise=False)
    np.testing.assert_allclose(other.states[:, :, :2], reference.states[:, :, :2], atol=1e-3)
    # ...whereas a change of one noise alone changes them.
    skewed = simulate(experiments._with_noise(base, sigma_range=10.0), measurement_noise=False)
    assert np.abs(skewed.states[:, :, :2] - reference.states[:, :, :2]).max() > 10.0


def test_table2_quick_runs_and_summarises(tmp_path):
    result = experiments.experiment_table2(tmp_path, runs=2, workers=2, quick=True)
    for method in ("mpc", "lvfg"):
        summary = result["methods"][method]
        assert summary["runs"] == 2 and len(summary["uavs"]) == 2
        assert summary["arrival_time_s_all_uavs"]["n"] == 4
    assert result["methods"]["mpc"]["arrival_time_s_all_uavs"]["mean"] < 100.0
    assert (tmp_path / "fig8_rmse.png").stat().st_size > 10_000
    # The phase-keeping bound takes its points from this run's table2, in this run's mission length.
    bound = experiments.run_experiment("phase-bound", tmp_path, quick=True, table2=result)
    ours = {row["name"]: row for row in bound["rows"] if row["name"].startswith("ours")}
    assert set(ours) == {f"ours {m.upper()}" for m in result["methods"]}
    faithful = ours["ours MPC"]
    assert faithful["phase_error_deg"] == result["methods"]["mpc"]["mean_phase_error_deg"]["mean"]
    assert faithful["bound"]["duration_s"] == 400.0 and set(bound["curves"]) == {"1000", "400"}
    assert not faithful["below_bound"]
    assert (tmp_path / "phase_bound.json").exists() and (tmp_path / "phase_bound.png").exists()
    assert "| ours MPC |" in "\n".join(experiments.REPORTERS["phase-bound"](bound))


def test_iterations_histograms_count_every_planning_step(tmp_path):
    result = experiments.experiment_iterations(tmp_path, quick=True)
    counts = {name: sum(v["histogram"]) for name, v in result["variants"].items()}
    assert len(counts) == 4 and all(c > 500 for c in counts.values())


@pytest.mark.skipif(not GEOLIFE.exists(), reason="the GeoLife sample is not in ../shared/data/geolife "
                                                 "(its licence forbids shipping it with the project)")
def test_geolife_run_keeps_the_standoff_distance(tmp_path):
    result = experiments.experiment_geolife(tmp_path, GEOLIFE, quick=True)
    mpc = result["methods"]["mpc"]
    assert all(a is not None and a < 150.0 for a in mpc["arrival_time_s"])
    assert all(share >= 0.9 for share in mpc["share_within_5_percent_after_arrival"])
    # The near-round radar FIM at r_d (sigma_rho 10 m, sigma_beta 1 deg) leaves the faithful phase
    # free; the standoff-geometry option holds it, and is shown beside it.
    assert result["fim_anisotropy_at_standoff"] < 0.2
    geometry = result["methods"][experiments.GEOMETRY]
    assert geometry["mean_phase_error_deg"] < mpc["mean_phase_error_deg"]
    assert Path(tmp_path / "fig17_geolife_distance_crlb_ratio.png").exists()


def test_the_wind_experiment_reports_each_compensation_as_markdown_lines():
    from uav_tracking.experiments import report_wind

    row = {"arrival_time_s_max": 70.5, "arrived_fraction": 1.0, "mean_distance_error_m": 1.3,
           "mean_phase_error_deg": 9.2, "speed_consumption": 894.0}
    lines = report_wind({"wind": ["wind.velocity=[5.0, 0.0]"], "seeds": [1, 2],
                         "cases": {"mpc / none": dict(row, mean_distance_error_m=13.5), "mpc / estimated": row}})
    assert isinstance(lines, list) and lines[0].startswith("## Wind")
    assert any(line.startswith("| mpc / estimated | 70.5 | 1.30 |") for line in lines)
