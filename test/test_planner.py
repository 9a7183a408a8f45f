"""Algorithm 1: costate gradient (eqs. 19-23, 29) against finite differences for every control of
the horizon, the sign switch (31)-(33), the normalised step (34), termination and warm start."""
import math

from hypothesis import HealthCheck, given, settings, strategies as st
import numpy as np
import pytest

from uav_tracking.core.kinematics import UavLimits
from uav_tracking.core.motion_models import ConstantVelocity
from uav_tracking.core.planner import (ObservationPlanner, PlannerSettings, PlanningProblem,
                                       initial_sequence, shift_sequence)
from uav_tracking.core import compiled, planner as planner_module
from uav_tracking.core.observability import standoff_terms
from uav_tracking.core.radar import RadarNoise

LIMITS = UavLimits()
NOISE = RadarNoise(60.0, math.radians(1.0))
TS = 0.5
RD = 500.0


def make_problem(target=(2000.0, 400.0), neighbours=((-100.0, 0.0),), horizon=9):
    model = ConstantVelocity()
    target_positions = model.extrapolate_positions(
        model.state_from_position_velocity(target, [4.0, 3.0]), TS, horizon)
    paths = [np.array(n) + np.outer(np.arange(horizon + 1), [10.0, 0.0]) for n in neighbours]
    return PlanningProblem.build(target_positions, paths, [NOISE] * len(paths))


def planner(**overrides):
    return ObservationPlanner(LIMITS, NOISE, PlannerSettings(**overrides), TS, RD)


CASES = {
    "outside": (np.array([0.0, 0.0, 0.3, 20.0, 0.05]), (2000.0, 400.0)),
    "inside": (np.array([1850.0, 420.0, 2.0, 18.0, -0.1]), (2000.0, 400.0)),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_costate_gradient_matches_finite_differences_for_every_control(case):
    state, target = CASES[case]
    problem = make_problem(target)
    plan = planner()
    rng = np.random.default_rng(3)
    sequence = initial_sequence(LIMITS, 9) + rng.normal(0, [1.0, 0.1], (9, 2))
    _, gradient = plan.cost_and_gradient(state, sequence, problem)
    h = 1e-5
    numeric = np.zeros_like(sequence)
    for l in range(9):
        for j in range(2):
            delta = np.zeros_like(sequence)
            delta[l, j] = h
            numeric[l, j] = (plan.cost(state, sequence + delta, problem)
                             - plan.cost(state, sequence - delta, problem)) / (2 * h)
    assert np.abs(numeric).max() > 0
    np.testing.assert_allclose(gradient, numeric, rtol=1e-4, atol=1e-6 * np.abs(numeric).max())


def test_sign_switch_reverses_direction_outside_the_box():
    plan = planner()
    sequence = np.array([[26.0, 0.0], [20.0, 0.6], [25.0, 0.5235987755982988]])
    gradient = np.array([[1.0, 1.0], [1.0, -1.0], [-2.0, 3.0]])
    direction = plan.search_direction(sequence, gradient)
    eta = LIMITS.max_speed_change / LIMITS.max_turn_rate
    np.testing.assert_allclose(direction, [[-eta, 1.0], [eta, 1.0], [-eta, 1.0]])


def test_unnormalised_direction_follows_the_gradient():
    plan = planner(gradient_normalization=False)
    sequence = np.array([[20.0, 0.0], [20.0, 0.0]])
    gradient = np.array([[2.0, -4.0], [1.0, 0.5]])
    np.testing.assert_allclose(plan.search_direction(sequence, gradient), gradient / 4.0)


@pytest.mark.parametrize("kernel", ["numpy", "auto"])
def test_solve_decreases_cost_and_terminates_on_step_length(kernel):
    state, target = CASES["outside"]
    problem = make_problem(target)
    plan = planner(kernel=kernel)
    warm = initial_sequence(LIMITS, 9)
    result = plan.solve(state, warm, problem)
    assert result.cost < plan.cost(state, warm, problem)
    # Terminates after the step was halved below epsilon: at least 5 rejections from 0.02.
    assert result.iterations - result.accepted >= 5
    assert result.iterations < plan.settings.max_iterations
    assert LIMITS.within(result.sequence)


@pytest.mark.parametrize("horizon", [1, 2, 9, 30])
def test_warm_start_shift(horizon):
    sequence = np.arange(2.0 * horizon).reshape(horizon, 2)
    shifted = shift_sequence(sequence)
    assert shifted.shape == sequence.shape and shifted.flags.writeable
    np.testing.assert_array_equal(shifted[:-1], sequence[1:])
    np.testing.assert_array_equal(shifted[-1], sequence[-1])
    shifted[0] = -1.0                        # a new array: the sequence it came from is untouched
    assert sequence.min() >= 0.0


@settings(max_examples=60, deadline=None)
@given(st.floats(-3000, 3000), st.floats(-3000, 3000), st.floats(-math.pi, math.pi),
       st.floats(15.0, 25.0), st.floats(-0.5, 0.5))
def test_solution_always_within_command_limits(x, y, heading, speed, turn):
    state = np.array([x, y, heading, speed, turn])
    problem = make_problem()
    if np.min(np.linalg.norm(problem.target_positions - state[:2], axis=1)) < 1.0:
        return
    result = planner().solve(state, initial_sequence(LIMITS, 9), problem)
    assert LIMITS.within(result.sequence)
    assert np.all(np.isfinite(result.sequence))


def test_geometry_gradient_matches_finite_differences_for_every_speed_command():
    state, target = CASES["outside"]
    problem = make_problem(target)
    problem = PlanningProblem.build(problem.target_positions,
                                    [np.array((-100.0, 0.0)) + np.outer(np.arange(10), [10.0, 0.0])],
                                    [NOISE], standoff_radius=RD)
    plan = planner(objective="standoff_geometry")
    sequence = initial_sequence(LIMITS, 9) + np.random.default_rng(5).normal(0, [1.0, 0.1], (9, 2))
    _, gradient = plan.evaluate_geometry(state, sequence[None], problem)
    h = 1e-5
    for l in range(9):
        for j in range(2):
            delta = np.zeros_like(sequence)
            delta[l, j] = h
            plus, _ = plan.evaluate_geometry(state, (sequence + delta)[None], problem, False)
            minus, _ = plan.evaluate_geometry(state, (sequence - delta)[None], problem, False)
            assert gradient[0, l, j] == pytest.approx((plus[0] - minus[0]) / (2 * h), rel=1e-4,
                                                       abs=1e-4 * np.abs(gradient).max())


def geometry_case():
    """The 'outside' UAV with one neighbour north of the target, set up for the geometry pass."""
    state, target = CASES["outside"]
    problem = PlanningProblem.build(make_problem(target).target_positions,
                                    [np.array((1900.0, 900.0)) + np.outer(np.arange(10), [0.0, 5.0])],
                                    [NOISE], standoff_radius=RD)
    return state, problem


def test_geometry_pass_lowers_its_cost_moves_only_speeds_and_stays_in_the_box():
    state, problem = geometry_case()
    plan = planner(objective="standoff_geometry")
    start = initial_sequence(LIMITS, 9)
    result = plan.geometry_pass(state, start, problem)
    before, _ = plan.evaluate_geometry(state, start[None], problem, False)
    assert result.cost < before[0]
    np.testing.assert_array_equal(result.sequence[:, 1], start[:, 1])
    assert LIMITS.within(result.sequence)


def test_geometry_pass_stops_once_the_arrangement_is_within_its_tolerance():
    state, problem = geometry_case()
    start = initial_sequence(LIMITS, 9)
    own = abs(standoff_terms(NOISE.range_information, NOISE.bearing_information, RD))

    def residual(cost):                       # sqrt(mean_l |Z_l|^2) / sum_j |s_j|
        return np.sqrt(cost / len(problem.target_positions)) / (own + problem.others_weight)

    for kernel in ("numpy", "compiled"):
        tight = planner(objective="standoff_geometry", geometry_tolerance=1e-12, kernel=kernel)
        start_residual = residual(tight.evaluate_geometry(state, start[None], problem, False)[0][0])
        polished = tight.geometry_pass(state, start, problem)
        halfway = (start_residual + residual(polished.cost)) / 2
        loose = planner(objective="standoff_geometry", geometry_tolerance=halfway, kernel=kernel)
        stopped = loose.geometry_pass(state, start, problem)
        assert residual(stopped.cost) <= halfway
        assert polished.cost <= stopped.cost          # the same iterates, carried on further
        assert 0 < stopped.iterations < polished.iterations
        met = planner(objective="standoff_geometry", geometry_tolerance=start_residual * 1.01, kernel=kernel)
        untouched = met.geometry_pass(state, start, problem)
        assert untouched.iterations == 0
        np.testing.assert_array_equal(untouched.sequence, start)


def test_geometry_pass_never_closes_in_on_a_neighbour_below_the_minimum_separation():
    """Two UAVs on the circle 100 deg apart: the pass speeds this one up towards 90 deg, i.e.
    towards its neighbour; with a minimum separation just below their distance it must stop short."""
    rate = 20.0 / RD                                           # both circle counter-clockwise
    times = TS * np.arange(10)
    neighbour = RD * np.column_stack([np.cos(np.radians(100.0) + rate * times),
                                      np.sin(np.radians(100.0) + rate * times)])
    problem = PlanningProblem.build(np.zeros((10, 2)), [neighbour], [NOISE], standoff_radius=RD)
    state = np.array([RD, 0.0, math.pi / 2, 20.0, rate])
    start = initial_sequence(LIMITS, 9)
    start[:, 1] = rate
    results = []
    for kernel in ("numpy", "compiled"):
        free = planner(objective="standoff_geometry", min_separation=0.0, kernel=kernel)
        at_start = free._closest_approach(state, start, problem)
        closer = free._closest_approach(state, free.geometry_pass(state, start, problem).sequence, problem)
        assert closer < at_start - 6.0                           # unconstrained, it closes in
        bound = at_start - 3.0
        kept = planner(objective="standoff_geometry", min_separation=bound, kernel=kernel)
        result = kept.geometry_pass(state, start, problem)
        assert kept._closest_approach(state, result.sequence, problem) >= bound
        assert result.accepted > 0                               # it still moved, up to the bound
        results.append(result)
    assert results[0].iterations == results[1].iterations        # the kernels agree while the rule binds
    np.testing.assert_allclose(results[0].sequence, results[1].sequence, atol=1e-9, rtol=0)


def test_geometry_pass_leaves_a_uav_without_neighbours_as_it_is():
    """Alone, the arrangement cost is constant: nothing to improve, and no step on rounding noise."""
    state, _ = CASES["outside"]
    problem = PlanningProblem.build(make_problem().target_positions, [], [], standoff_radius=RD)
    start = initial_sequence(LIMITS, 9) + np.linspace(-1.0, 1.0, 9)[:, None] * [1.0, 0.0]
    for kernel in ("numpy", "compiled"):
        result = planner(objective="standoff_geometry", kernel=kernel).geometry_pass(state, start, problem)
        assert result.iterations == 0
        np.testing.assert_array_equal(result.sequence, start)


def test_compiled_geometry_pass_gives_the_numbers_of_the_numpy_one():
    rng = np.random.default_rng(8)
    plan = planner(objective="standoff_geometry")
    for _ in range(20):
        state = np.array([2000.0 + 500.0 * np.cos(t := rng.uniform(0, 6.28)), 400.0 + 500.0 * np.sin(t),
                          t + np.pi / 2, rng.uniform(17, 23), 0.04])
        problem = PlanningProblem.build(make_problem().target_positions,
                                        [np.array((2000.0, 900.0)) + np.outer(np.arange(10), [-8.0, 0.0])],
                                        [NOISE], standoff_radius=RD)
        start = initial_sequence(LIMITS, 9) + rng.normal(0, [1.0, 0.05], (9, 2))
        fast = plan.geometry_pass(state, start, problem)
        reference = plan.geometry_pass_numpy(state, start, problem)
        assert fast.iterations == reference.iterations
        assert fast.cost == pytest.approx(reference.cost, rel=1e-9)
        np.testing.assert_allclose(fast.sequence, reference.sequence, atol=1e-9, rtol=0)


def test_with_the_geometry_option_the_solve_keeps_the_minimum_separation_too():
    """On the circle the faithful pass's turn rates can bring two UAVs together as well; with the
    standoff_geometry option the solve obeys the same separation rule (compiled == numpy), and the
    paper's method, which has no such rule, is left as it is."""
    rng = np.random.default_rng(11)
    bound_mattered = 0
    for _ in range(30):
        phase = rng.uniform(0, 2 * np.pi)
        state = np.array([2000.0 + 500.0 * np.cos(phase), 400.0 + 500.0 * np.sin(phase),
                          phase + np.pi / 2, rng.uniform(17, 23), 0.0])
        ahead = phase + rng.uniform(0.1, 0.3)                   # a neighbour 50-150 m ahead on the circle
        neighbour = (np.array([2000.0 + 500.0 * np.cos(ahead), 400.0 + 500.0 * np.sin(ahead)])
                     + np.outer(np.arange(10), rng.normal(0, 8.0, 2)))
        problem = PlanningProblem.build(make_problem().target_positions, [neighbour], [NOISE], standoff_radius=RD)
        start = initial_sequence(LIMITS, 9) + rng.normal(0, [1.0, 0.05], (9, 2))
        free = planner(objective="standoff_geometry", min_separation=0.0, kernel="numpy")
        at_start = free._closest_approach(state, start, problem)
        bound = at_start - 2.0
        unguarded = free._closest_approach(state, free.solve(state, start, problem).sequence, problem)
        bound_mattered += unguarded < bound
        paper = planner(min_separation=bound, kernel="numpy")
        np.testing.assert_array_equal(paper.solve(state, start, problem).sequence,
                                      free.solve(state, start, problem).sequence)
        results = []
        for kernel in ("numpy", "compiled"):
            guarded = planner(objective="standoff_geometry", min_separation=bound, kernel=kernel)
            result = guarded.solve(state, start, problem)
            assert guarded._closest_approach(state, result.sequence, problem) >= bound - 1e-9
            results.append(result)
        assert results[0].iterations == results[1].iterations
        assert results[0].cost == pytest.approx(results[1].cost, rel=1e-9)
        np.testing.assert_allclose(results[0].sequence, results[1].sequence, atol=1e-9, rtol=0)
    assert bound_mattered >= 3, bound_mattered                  # the rule was put to the test


def test_the_compiled_kernel_is_the_built_extension():
    """The default kernel is the Cython extension setup.py builds, not a silent numpy fallback."""
    from importlib.machinery import EXTENSION_SUFFIXES

    assert compiled.AVAILABLE, compiled.MISSING
    assert compiled._kernel.__file__.endswith(tuple(EXTENSION_SUFFIXES)), compiled._kernel.__file__
    assert compiled.solve_kernel is compiled._kernel.solve
    assert compiled.geometry_kernel is compiled._kernel.geometry_solve
    assert planner().compiled and planner(kernel="compiled").compiled and not planner(kernel="numpy").compiled


def test_an_extension_built_from_an_older_source_counts_as_not_built():
    """compiled.py's lists name every function the Python code calls of each extension (each
    def of its .pyx, `bound` a test's); one that lacks any is not used, and says which."""
    import re
    import types
    from pathlib import Path

    source = Path(compiled.__file__).parent
    for pyx, names in (("_kernel.pyx", compiled.KERNEL_FUNCTIONS), ("_estimation.pyx", compiled.ESTIMATION_FUNCTIONS)):
        defined = set(re.findall(r"^(?:def|cdef class) (\w+)", (source / pyx).read_text(), re.MULTILINE)) - {"bound"}
        assert defined == set(names), pyx
    assert compiled._stale(compiled._kernel, compiled.KERNEL_FUNCTIONS, "_kernel") == ""
    older = types.SimpleNamespace(**{name: None for name in compiled.KERNEL_FUNCTIONS if name != "plan"})
    assert compiled._stale(older, compiled.KERNEL_FUNCTIONS, "_kernel") == (
        "uav_tracking.core._kernel was built from an older source (it has no plan)")


def test_at_import_an_extension_built_from_an_older_source_is_not_used():
    """A fresh interpreter whose _kernel lacks plan and whose _estimation lacks nearest_update
    (copies of the built modules without them, in sys.modules before compiled.py imports): neither
    is used, MISSING and ESTIMATION_MISSING name what they lack, and a planner warns and runs numpy."""
    import subprocess
    import sys
    import textwrap

    code = textwrap.dedent("""
        import importlib, json, logging, sys, types
        logging.basicConfig(level=logging.WARNING, stream=sys.stdout, format="%(message)s")
        for name, dropped in (("_kernel", "plan"), ("_estimation", "nearest_update")):
            built = importlib.import_module("uav_tracking.core." + name)
            stale = types.ModuleType(built.__name__)
            stale.__dict__.update({k: v for k, v in vars(built).items() if k not in (dropped, "__name__")})
            sys.modules[built.__name__] = stale
            setattr(sys.modules["uav_tracking.core"], name, stale)
        from uav_tracking.core import compiled
        from uav_tracking.core.kinematics import UavLimits
        from uav_tracking.core.planner import ObservationPlanner, PlannerSettings
        from uav_tracking.core.radar import RadarNoise
        planner = ObservationPlanner(UavLimits(), RadarNoise(60.0, 0.0175), PlannerSettings(), 0.5, 500.0)
        print(json.dumps([compiled.AVAILABLE, compiled.estimation is None, compiled.MISSING,
                          compiled.ESTIMATION_MISSING, planner.compiled]))
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert len(out.stdout.strip().splitlines()) >= 2, out.stdout
    warning, report = out.stdout.strip().splitlines()[-2:]
    import json

    available, estimation_off, missing, estimation_missing, planner_compiled = json.loads(report)
    assert not available and estimation_off and not planner_compiled
    assert missing == "uav_tracking.core._kernel was built from an older source (it has no plan)"
    assert estimation_missing == "uav_tracking.core._estimation was built from an older source (it has no nearest_update)"
    assert "using the numpy kernel" in warning and "it has no plan" in warning


def test_an_agent_says_once_why_the_estimator_runs_numpy(monkeypatch, caplog, paper_config):
    from uav_tracking.core.agent import UavAgent
    from uav_tracking.sim.scenario import load_scenario

    scenario = load_scenario(paper_config)
    monkeypatch.setattr(compiled, "ESTIMATION_MISSING",
                        "uav_tracking.core._estimation was built from an older source (it has no gate)")
    monkeypatch.setattr(compiled, "_warned_estimation", False)
    with caplog.at_level("WARNING", logger=compiled.__name__):
        for uav in scenario.uavs:
            UavAgent(uav.profile, scenario.team, scenario.agent)
    messages = [r.getMessage() for r in caplog.records if r.name == compiled.__name__]
    assert len(messages) == 1 and "it has no gate" in messages[0] and "make venv" in messages[0]
    monkeypatch.setattr(compiled, "ESTIMATION_MISSING", "")           # in use: nothing to say
    monkeypatch.setattr(compiled, "_warned_estimation", False)
    caplog.clear()
    with caplog.at_level("WARNING", logger=compiled.__name__):
        UavAgent(scenario.uavs[0].profile, scenario.team, scenario.agent)
    assert not [r for r in caplog.records if r.name == compiled.__name__]


def test_the_separation_layers_held_rows_follow_each_sequence_length():
    """steps_for holds each sequence's last command up to the look-ahead, whatever its length."""
    from uav_tracking.core.safety import SafetySettings, SeparationLayer

    layer = SeparationLayer(LIMITS, SafetySettings(look_ahead=10.0), TS, 9)
    for length in (9, 3, 9, 1, 3):
        sequence = np.arange(2.0 * length).reshape(length, 2)
        held = layer.steps_for(sequence)
        assert held.shape == (layer.steps, 2)
        assert np.array_equal(held, sequence[np.minimum(np.arange(layer.steps), length - 1)])
        held[0, 0] = -1.0                       # the rows are the caller's own
        assert sequence[0, 0] == 0.0


def test_without_the_extension_auto_uses_numpy_with_one_warning_and_compiled_says_how_to_build(
        monkeypatch, caplog):
    from uav_tracking.core import planner as planner_module

    monkeypatch.setattr(compiled, "AVAILABLE", False)
    monkeypatch.setattr(compiled, "MISSING", "uav_tracking.core._kernel is not built (test)")
    monkeypatch.setattr(planner_module, "_warned_missing_kernel", False)
    with pytest.raises(ValueError, match=r"'compiled': uav_tracking.core._kernel is not built .*make venv"):
        planner(kernel="compiled")
    with caplog.at_level("WARNING", logger=planner_module.__name__):
        assert not planner().compiled
        assert not planner(kernel="auto").compiled
    assert [r.getMessage().count("numpy kernel") for r in caplog.records] == [1]


@pytest.mark.parametrize("normalised", [True, False])
def test_compiled_solve_gives_the_numbers_of_the_numpy_one(normalised):
    rng = np.random.default_rng(5)
    plan = planner(gradient_normalization=normalised)
    for _ in range(20):
        state = np.array([*rng.uniform(-800, 800, 2), rng.uniform(-3, 3), rng.uniform(17, 23), 0.02])
        problem = make_problem(target=(rng.uniform(-400, 400), rng.uniform(-400, 400)))
        start = initial_sequence(LIMITS, 9) + rng.normal(0, [1.0, 0.05], (9, 2))
        fast = plan._solve_compiled(state, start, problem)
        reference = plan.solve_numpy(state, start, problem)
        assert (fast.iterations, fast.accepted) == (reference.iterations, reference.accepted)
        assert fast.cost == pytest.approx(reference.cost, rel=1e-9)
        np.testing.assert_allclose(fast.sequence, reference.sequence, atol=1e-9, rtol=0)


def test_the_compiled_kernel_refuses_inconsistent_shapes():
    """Its loops run without bounds checks: the shapes are checked once at the call."""
    problem = make_problem()
    state = CASES["outside"][0]
    plan = planner()
    args = [state, initial_sequence(LIMITS, 9), problem.target_positions[:-1], problem.others_c,
            problem.others_x, problem.others_y, 1.0, 1.0, RD ** 2, TS, 0.5, 0.5, 20.0, 5.0, 0.5, True,
            0.02, 0.001, 10, np.zeros((0, 1, 2)), 0.0]
    with pytest.raises(ValueError, match="inconsistent shapes"):
        compiled.solve_kernel(*args)
    args[2] = problem.target_positions
    args[-2] = np.zeros((1, 9, 2))                      # one step short of the horizon's 10 positions
    with pytest.raises(ValueError, match="neighbour paths of 9 steps"):
        compiled.solve_kernel(*args)
    assert plan.compiled


@settings(max_examples=100, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])    # monkeypatch.context per example
@given(st.integers(0, 2 ** 32 - 1), st.integers(0, 6), st.integers(1, 25), st.booleans())
def test_compiled_neighbour_terms_give_the_numbers_of_the_numpy_broadcast(monkeypatch, seed, neighbours,
                                                                          steps, coincide):
    """PlanningProblem.build's FIM sums in C equal numpy's to the bit, a zero range included."""
    rng = np.random.default_rng(seed)
    targets = 1e3 * rng.standard_normal((steps, 2))
    paths = [1e3 * rng.standard_normal((steps, 2)) for _ in range(neighbours)]
    if coincide and paths:
        paths[0][0] = targets[0]                     # a neighbour on the target: inf or NaN terms
    noises = [RadarNoise(rng.uniform(1.0, 100.0), rng.uniform(1e-3, 0.1)) for _ in range(neighbours)]
    with np.errstate(all="ignore"):
        got = PlanningProblem.build(targets, paths, noises)
        with monkeypatch.context() as patch:
            patch.setattr(compiled, "neighbour_terms_kernel", None)
            expected = PlanningProblem.build(targets, paths, noises)
    for name in ("target_positions", "others_c", "others_x", "others_y"):
        a, b = getattr(got, name), getattr(expected, name)
        assert a.shape == b.shape and np.array_equal(a, b, equal_nan=True), name
    assert compiled.neighbour_terms_kernel is not None


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 2 ** 32 - 1), st.integers(0, 5), st.booleans(), st.floats(0.0, 12.0), st.booleans(),
       st.sampled_from([None, math.nan, math.inf, -math.inf, 0.0]))
def test_the_compiled_plan_is_build_then_solve_then_the_clip_bit_for_bit(seed, neighbours, normalised, spread,
                                                                         held_information, special):
    """ObservationPlanner.plan's one call: PlanningProblem.build's sums, the solve and the projection
    onto the box, the numbers of those calls; a warm start far outside the box is clipped the same,
    and a NaN, an infinity or a neighbour on the target gives what the calls give."""
    rng = np.random.default_rng(seed)
    plan = planner(gradient_normalization=normalised)
    state = np.array([*rng.uniform(-1500, 1500, 2), rng.uniform(-3, 3), rng.uniform(15, 25), rng.uniform(-0.5, 0.5)])
    model = ConstantVelocity()
    targets = model.extrapolate_positions(model.state_from_position_velocity(rng.uniform(-500, 500, 2),
                                                                             rng.uniform(-5, 5, 2)), TS, 9)
    paths = 1e3 * rng.standard_normal((neighbours, 10, 2))
    noises = [RadarNoise(rng.uniform(5.0, 100.0), rng.uniform(1e-3, 0.05)) for _ in range(neighbours)]
    warm = initial_sequence(LIMITS, 9) + rng.normal(0, [spread, spread / 20], (9, 2))
    if special is not None:          # one entry of one input: a NaN, an infinity, or a neighbour on the target
        if special == 0.0 and neighbours:
            paths[0, rng.integers(10)] = targets[rng.integers(10)]
        elif special != 0.0:
            chosen = [state, warm, targets] + ([paths] if neighbours else [])
            where = chosen[rng.integers(len(chosen))]
            where.flat[rng.integers(where.size)] = special
    information = planner_module.radar_information(noises) if held_information else None
    assert compiled.plan_kernel is not None and plan.compiled, compiled.MISSING
    outcomes = []
    for way in (plan.plan, plan.plan_by_calls):
        try:
            with np.errstate(all="ignore"):
                outcomes.append(way(state, warm, targets, paths, noises, information))
        except ZeroDivisionError as error:
            outcomes.append(type(error))
    if outcomes[1] is ZeroDivisionError:
        assert outcomes[0] is ZeroDivisionError
        return
    (sequence, iterations), (expected, expected_iterations) = outcomes
    assert iterations == expected_iterations and type(iterations) is int
    assert sequence.shape == expected.shape and sequence.tobytes() == expected.tobytes()
    if special is None:
        assert LIMITS.within(sequence)


def test_an_input_the_plan_kernel_refuses_takes_the_calls(monkeypatch):
    """Where the compiled plan refuses its input (NOT_COMPILED), plan makes the calls it stands for."""
    refused = []

    def refusing(*args):
        refused.append(len(args))
        raise TypeError("not float64")

    problem_target = make_problem().target_positions
    paths = [np.array([-100.0, 0.0]) + np.outer(np.arange(10), [10.0, 0.0])]
    state, warm = CASES["outside"][0], initial_sequence(LIMITS, 9)
    expected = planner().plan(state, warm, problem_target, paths, [NOISE])
    monkeypatch.setattr(compiled, "plan_kernel", refusing)
    got = planner().plan(state, warm, problem_target, paths, [NOISE])
    assert refused and got[1] == expected[1] and got[0].tobytes() == expected[0].tobytes()


def test_plan_is_the_paper_objectives():
    """The standoff-geometry objective plans with the standoff radius and its second pass."""
    with pytest.raises(ValueError, match="standoff_geometry"):
        planner(objective="standoff_geometry").plan(CASES["outside"][0], initial_sequence(LIMITS, 9),
                                                    make_problem().target_positions, [], [])


def test_the_compiled_plan_raises_where_the_solve_raises():
    """A UAV exactly on the target's first position: the solve's ZeroDivisionError, both ways."""
    targets = np.tile([100.0, 50.0], (10, 1))
    state = np.array([100.0, 50.0, 0.0, 20.0, 0.0])
    for way in (planner().plan, planner().plan_by_calls):
        with pytest.raises(ZeroDivisionError):
            way(state, initial_sequence(LIMITS, 9), targets, np.zeros((0, 10, 2)), [])
