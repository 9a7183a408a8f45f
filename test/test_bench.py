"""The benchmark's baselines: the plain reference reaches the planner's iterates (numpy and
compiled kernels), its gradient matches finite differences, and the scipy baseline runs."""
from functools import lru_cache

import numpy as np
import pytest

from uav_tracking.benchmark import (capture_instances, reference_cost_and_gradient, reference_solve,
                                    scipy_solve)
from uav_tracking.sim.scenario import load_scenario

from conftest import CONFIG


@lru_cache(maxsize=None)
def instances(n_uavs):
    scenario = load_scenario(CONFIG / f"paper_{n_uavs}uav.yaml").with_overrides(duration=150.0)
    return capture_instances(scenario, every=7)


@pytest.mark.parametrize("n_uavs", [2, 3])
def test_reference_and_planner_take_the_same_iterates(n_uavs):
    chosen = instances(n_uavs)
    assert len(chosen) > 20
    for instance in chosen:
        sequence, cost, iterations = reference_solve(instance.planner, instance)
        fast = instance.planner.solve_numpy(instance.state, instance.warm_start, instance.problem)
        assert fast.iterations == iterations
        assert fast.cost == pytest.approx(cost, rel=1e-9)
        np.testing.assert_allclose(fast.sequence, sequence, rtol=0, atol=1e-9)


def test_the_compiled_kernel_gives_the_numbers_of_the_numpy_kernel():
    for instance in instances(2) + instances(3):
        numpy_result = instance.planner.solve_numpy(instance.state, instance.warm_start, instance.problem)
        compiled_result = instance.planner._solve_compiled(instance.state, instance.warm_start, instance.problem)
        assert compiled_result.iterations == numpy_result.iterations
        assert compiled_result.accepted == numpy_result.accepted
        assert compiled_result.cost == pytest.approx(numpy_result.cost, rel=1e-9)
        np.testing.assert_allclose(compiled_result.sequence, numpy_result.sequence, rtol=0, atol=1e-9)


def test_reference_gradient_matches_finite_differences():
    instance = instances(2)[5]
    args = (instance.problem.target_positions, instance.neighbour_positions, instance.neighbour_noises)
    sequence = instance.warm_start + np.random.default_rng(2).normal(0, [0.5, 0.05], instance.warm_start.shape)
    _, gradient = reference_cost_and_gradient(instance.planner, instance.state, sequence, *args)
    h = 1e-5
    numeric = np.zeros_like(sequence)
    for index in np.ndindex(*sequence.shape):
        delta = np.zeros_like(sequence)
        delta[index] = h
        plus, _ = reference_cost_and_gradient(instance.planner, instance.state, sequence + delta, *args, False)
        minus, _ = reference_cost_and_gradient(instance.planner, instance.state, sequence - delta, *args, False)
        numeric[index] = (plus - minus) / (2 * h)
    np.testing.assert_allclose(gradient, numeric, rtol=1e-4, atol=1e-6 * np.abs(numeric).max())


def test_scipy_baseline_stays_in_the_box_and_does_not_do_worse_than_its_start():
    for instance in instances(2)[:5]:
        sequence, cost, _ = scipy_solve(instance.planner, instance)
        assert instance.planner.limits.within(sequence)
        assert cost <= instance.planner.cost(instance.state, instance.warm_start, instance.problem)
