"""The separation layer (core/safety.py) on constructed encounters: head-on, crossing at 90 deg,
overtaking, three UAVs converging on one point, a neighbour whose messages stopped 2 s ago;
closest approach between samples; commands always within eqs. 2-3."""
from __future__ import annotations

import math

from hypothesis import given, settings, strategies as st
import numpy as np
import pytest

from uav_tracking.core.kinematics import UavLimits, rollout, step
from uav_tracking.core.safety import (SafetySettings, SeparationLayer, closest_approach,
                                      closest_approach_numpy, rollout_positions,
                                      rollout_positions_numpy)

LIMITS = UavLimits()
TS = 0.5
HORIZON = 9
BOUND = 100.0


def heading_to(position, goal):
    return math.atan2(goal[1] - position[1], goal[0] - position[0])


def goal_seeking(state, goal, speed=LIMITS.cruise_speed):
    """A 'planner' that flies toward a goal at ``speed``, turning at most w_max."""
    error = math.atan2(math.sin(heading_to(state[:2], goal) - state[2]),
                       math.cos(heading_to(state[:2], goal) - state[2]))
    turn = float(np.clip(2.0 * error, -LIMITS.max_turn_rate, LIMITS.max_turn_rate))
    return np.tile([speed, turn], (HORIZON, 1))


def fly(starts, goals, seconds=60.0, settings=SafetySettings(), stale=None, speeds=None):
    """Fly UAVs toward their goals with the layer; each sees the others' newest states and
    published sequences (``stale``: {(seer, seen): age in s} of frozen information).
    Returns (minimum distance, commands flown, interventions)."""
    layer = SeparationLayer(LIMITS, settings, TS, HORIZON)
    states = [np.array(s, dtype=float) for s in starts]
    published = [np.tile([LIMITS.cruise_speed, 0.0], (HORIZON, 1)) for _ in states]
    history = []
    closest, commands, interventions = math.inf, [], 0
    for k in range(int(seconds / TS)):
        history.append(([s.copy() for s in states], [p.copy() for p in published]))
        chosen = []
        for i, state in enumerate(states):
            neighbours = []
            for j in range(len(states)):
                if j == i:
                    continue
                age = 0.0 if stale is None else stale.get((i, j), 0.0)
                lag = int(round(age / TS))
                old_states, old_sequences = history[max(0, len(history) - 1 - lag)]
                index = np.minimum(np.arange(lag + layer.steps), HORIZON - 1)
                path = rollout(old_states[j], old_sequences[j][index], LIMITS, TS)[lag:, :2]
                neighbours.append((path, LIMITS.cruise_speed + LIMITS.max_speed_change, age))
            speed = LIMITS.cruise_speed if speeds is None else speeds[i]
            outcome = layer.choose(state, goal_seeking(state, goals[i], speed), neighbours)
            assert LIMITS.within(outcome.sequence)
            interventions += outcome.changed
            chosen.append(outcome.sequence)
        for i in range(len(states)):
            published[i] = chosen[i]
            commands.append(chosen[i][0])
            states[i] = step(states[i], chosen[i][0], LIMITS, TS)
        for i in range(len(states)):
            for j in range(i + 1, len(states)):
                closest = min(closest, float(np.hypot(*(states[i][:2] - states[j][:2]))))
    return closest, np.array(commands), interventions


def test_without_the_layer_these_encounters_collide():
    """The constructed encounters are real conflicts: the goal-seeking 'planner' alone collides."""
    off = SafetySettings(enabled=True, min_separation=0.0, age_margin_rate=0.0)
    closest, _, _ = fly([[-1000, 0, 0, 20, 0], [1000, 0, math.pi, 20, 0]], [[1000, 0], [-1000, 0]],
                        settings=off)
    assert closest < 5.0


@pytest.mark.parametrize("name,starts,goals,speeds", [
    ("head-on", [[-1000, 0, 0, 20, 0], [1000, 0, math.pi, 20, 0]], [[1500, 0], [-1500, 0]], None),
    ("crossing 90 deg", [[-1000, 0, 0, 20, 0], [0, -1000, math.pi / 2, 20, 0]], [[1500, 0], [0, 1500]], None),
    ("overtaking", [[-300, 0, 0, 25, 0], [0, 0, 0, 15, 0]], [[3000, 0], [3000, 0]], [25.0, 15.0]),
    ("three converging", [[-800, 0, 0, 20, 0], [400, 693, -2 * math.pi / 3, 20, 0],
                          [400, -693, 2 * math.pi / 3, 20, 0]], [[800, 0], [-400, -693], [-400, 693]], None),
])
def test_encounters_keep_the_separation(name, starts, goals, speeds):
    closest, commands, interventions = fly(starts, goals, speeds=speeds)
    assert closest >= 0.9 * BOUND, f"{name}: closest approach {closest:.1f} m"
    assert interventions > 0
    assert LIMITS.within(commands)


def test_without_the_layer_the_overtaking_collides():
    off = SafetySettings(enabled=True, min_separation=0.0, age_margin_rate=0.0)
    closest, _, _ = fly([[-300, 0, 0, 25, 0], [0, 0, 0, 15, 0]], [[3000, 0], [3000, 0]],
                        settings=off, speeds=[25.0, 15.0])
    assert closest < 5.0


def test_a_neighbour_whose_messages_stopped_two_seconds_ago_is_still_avoided():
    starts = [[-1000, 0, 0, 20, 0], [1000, 0, math.pi, 20, 0]]
    goals = [[1500, 0], [-1500, 0]]
    closest, _, interventions = fly(starts, goals, stale={(0, 1): 2.0})
    assert closest >= 0.9 * BOUND and interventions > 0


def test_both_turn_right_in_a_head_on_encounter():
    """The rule of the road: the first intervention of each UAV turns it clockwise (right)."""
    layer = SeparationLayer(LIMITS, SafetySettings(), TS, HORIZON)
    a = np.array([-120.0, 0.0, 0.0, 20.0, 0.0])
    b = np.array([120.0, 0.0, math.pi, 20.0, 0.0])
    straight = np.tile([20.0, 0.0], (HORIZON, 1))

    def path(state):
        return rollout(state, straight[np.minimum(np.arange(layer.steps), HORIZON - 1)], LIMITS, TS)[:, :2]

    for own, other in ((a, b), (b, a)):
        outcome = layer.choose(own, straight, [(path(other), 25.0, 0.0)])
        assert outcome.changed and outcome.sequence[0, 1] < 0.0


def test_far_apart_nothing_changes():
    layer = SeparationLayer(LIMITS, SafetySettings(), TS, HORIZON)
    planned = np.tile([22.0, 0.1], (HORIZON, 1))
    far = np.tile([5000.0, 5000.0], (layer.steps + 1, 1))
    outcome = layer.choose(np.array([0.0, 0, 0, 20, 0]), planned, [(far, 25.0, 0.0)])
    assert not outcome.changed and outcome.sequence is planned


def test_below_the_bound_the_layer_steers_apart():
    """Already 60 m apart and converging: the chosen command increases the distance."""
    layer = SeparationLayer(LIMITS, SafetySettings(), TS, HORIZON)
    own = np.array([0.0, 0.0, 0.0, 20.0, 0.0])
    other = np.array([0.0, 60.0, 0.0, 20.0, 0.0])
    toward = np.tile([20.0, LIMITS.max_turn_rate], (HORIZON, 1))          # turning left, into it
    other_path = rollout(other, np.tile([20.0, 0.0], (layer.steps, 1)), LIMITS, TS)[:, :2]
    outcome = layer.choose(own, toward, [(other_path, 25.0, 0.0)])
    assert outcome.changed
    flown = rollout(own, outcome.sequence, LIMITS, TS)[:, :2]
    distance = np.hypot(*(flown - other_path[:HORIZON + 1]).T)
    assert distance[-1] > 60.0 and outcome.sequence[0, 1] < 0.0


def test_closest_approach_between_samples():
    """Two UAVs crossing at 40 m/s relative pass within 1 m between two 0.5 s samples."""
    own = np.array([[[-10.0, 0.0], [10.0, 0.0]]])
    other = np.array([[0.0, -10.0], [0.0, 10.0]])
    assert closest_approach(own, other)[0] == pytest.approx(0.0, abs=1e-12)
    sampled = min(np.hypot(*(own[0, k] - other[k])) for k in range(2))
    assert sampled > 14.0


def test_batched_rollout_equals_the_airframe_model():
    rng = np.random.default_rng(2)
    sequences = LIMITS.clip(np.column_stack([rng.uniform(10, 30, 12), rng.uniform(-1, 1, 12)]))[None]
    state = np.array([10.0, -5.0, 0.3, 19.0, 0.05])
    np.testing.assert_allclose(rollout_positions(state, sequences, LIMITS, TS)[0],
                               rollout(state, sequences[0], LIMITS, TS)[:, :2], atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1e4, 1e4), min_size=5, max_size=5),
       st.integers(0, 5), st.integers(0, 12), st.sampled_from([0.1, 0.5, 1.0]), st.integers(0, 2**32 - 1))
def test_the_compiled_batched_rollout_is_the_numpy_one_bit_for_bit(state, count, steps, time_step, seed):
    """The separation layer's rollouts in C (the default) give the numpy loop's numbers exactly."""
    from uav_tracking.core import compiled

    assert compiled.rollout_positions_kernel is not None, compiled.MISSING
    rng = np.random.default_rng(seed)
    sequences = np.stack([rng.uniform(-50, 50, (count, steps)), rng.uniform(-2, 2, (count, steps))], axis=-1)
    expected = rollout_positions_numpy(np.array(state), sequences, time_step / LIMITS.speed_time_constant,
                                       time_step / LIMITS.turn_rate_time_constant, time_step)
    got = rollout_positions(np.array(state), sequences, LIMITS, time_step)
    assert got.shape == (count, steps + 1, 2) and got.tobytes() == expected.tobytes()


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 4), st.integers(2, 12), st.integers(0, 2**32 - 1),
       st.sampled_from([None, math.nan, math.inf, -math.inf, 1e300, 0.0]))
def test_the_compiled_closest_approach_is_the_numpy_one_bit_for_bit(count, samples, seed, special):
    """Crossing, parallel, coincident (|d|^2 = 0) and absurd paths (NaN, inf, overflow) alike."""
    from uav_tracking.core import compiled

    assert compiled.closest_approach_kernel is not None, compiled.MISSING
    rng = np.random.default_rng(seed)
    own = rng.normal(0.0, 100.0, (count, samples, 2))
    other = rng.normal(0.0, 100.0, (samples, 2))
    if count:
        own[0] = other + rng.normal(0.0, 1.0, 2)          # parallel to the other path
        own[-1, 1:] = own[-1, 0]                           # a path standing still against ...
    other[-2:] = other[-3] if samples > 2 else other[-2:]  # ... one that stops
    if special is not None:
        if count:
            own.reshape(-1)[rng.integers(own.size)] = special
        other.reshape(-1)[rng.integers(other.size)] = special
    with np.errstate(all="ignore"):                         # inf - inf in the reference
        expected = closest_approach_numpy(own, other)
    assert closest_approach(own, other).tobytes() == expected.tobytes()


def test_the_layer_runs_its_rollouts_and_approaches_in_the_compiled_kernel(monkeypatch):
    """The bit-for-bit tests above go through the dispatch: it must reach C when C is built."""
    from uav_tracking.core import compiled, safety

    calls = []
    for name in ("rollout_positions_kernel", "closest_approach_kernel"):
        kernel = getattr(compiled, name)
        assert kernel is not None, compiled.MISSING
        monkeypatch.setattr(compiled, name, lambda *args, kernel=kernel, name=name: calls.append(name) or kernel(*args))
    layer = SeparationLayer(LIMITS, SafetySettings(), TS, HORIZON)
    own = np.array([0.0, 0.0, 0.0, 20.0, 0.0])
    head_on = rollout(np.array([150.0, 0.0, math.pi, 20.0, 0.0]), np.tile([20.0, 0.0], (layer.steps, 1)), LIMITS, TS)
    outcome = layer.choose(own, np.tile([20.0, 0.0], (HORIZON, 1)), [(head_on[:, :2], 25.0, 0.0)])
    assert outcome.changed and safety.compiled is compiled
    assert calls.count("rollout_positions_kernel") == 2 and calls.count("closest_approach_kernel") >= 2


def test_closest_approach_of_overflowing_paths_is_the_largest_double_as_in_numpy():
    own = np.full((1, 4, 2), 1e200)                     # |r|^2 overflows on every segment
    other = np.zeros((4, 2))
    with np.errstate(all="ignore"):
        expected = closest_approach_numpy(own, other)
    assert expected[0] == np.finfo(float).max
    assert closest_approach(own, other).tobytes() == expected.tobytes()


# -- missions (a short version of `uav-tracking experiment separation`) ----------------------------
@pytest.mark.parametrize("method", ["mpc", "mpc+geometry", "lvfg"])
def test_crowded_team_keeps_the_separation_with_every_method(method):
    """Eight UAVs starting 120 m apart: without the layer they come within metres of each other
    (seed 1: 1.6 m MPC, 1.0 m LVFG); with it, never below 90% of the bound."""
    from uav_tracking.experiments import _separation_scenario
    from uav_tracking.sim.engine import simulate
    from uav_tracking.sim.metrics import compute_metrics

    scenario = _separation_scenario("crowded_8uav", method, "none", duration=150.0)
    metrics = compute_metrics(simulate(scenario), scenario)
    assert metrics["min_separation_m"] >= 0.9 * scenario.agent.safety.min_separation
    assert metrics["safety_interventions"] > 0
    flown = np.array([u["safety_interventions"] for u in metrics["uavs"]])
    assert flown.sum() == metrics["safety_interventions"]


@pytest.mark.parametrize("fault", ["30% link loss", "3-step delay", "UAV 2 lost at 300 s"])
def test_faults_do_not_break_the_separation(fault):
    from uav_tracking.experiments import _separation_scenario
    from uav_tracking.sim.engine import simulate
    from uav_tracking.sim.metrics import compute_metrics

    scenario = _separation_scenario("paper_5uav", "mpc", fault, duration=350.0)
    metrics = compute_metrics(simulate(scenario), scenario)
    assert metrics["min_separation_m"] >= 0.9 * scenario.agent.safety.min_separation


def test_without_the_layer_the_crowded_team_collides():
    from uav_tracking.experiments import _separation_scenario, with_safety
    from uav_tracking.sim.engine import simulate
    from uav_tracking.sim.metrics import compute_metrics

    scenario = with_safety(_separation_scenario("crowded_8uav", "mpc", "none", duration=150.0), False)
    metrics = compute_metrics(simulate(scenario), scenario)
    assert metrics["min_separation_m"] < 50.0 and metrics["separation_violations_s"] > 0.0
    assert metrics["safety_interventions"] == 0


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 2 ** 32 - 1), st.integers(0, 25), st.booleans())
def test_the_compiled_conflict_screen_answers_as_may_conflict_each_time(seed, count, special):
    """may_conflict_each (one compiled call for the team) gives each neighbour may_conflict's
    answer, near the bound too, with huge, infinite and NaN positions and zero or odd ages."""
    from uav_tracking.core import compiled

    assert compiled.may_conflict_kernel is not None
    rng = np.random.default_rng(seed)
    layer = SeparationLayer(UavLimits(), SafetySettings(), 0.5, 10)
    own = rng.normal(size=5) * 1e3
    reach = layer.required(0.0) + (layer.fastest * 2 + 2.0) * layer.steps * layer.time_step
    states = [np.concatenate([own[:2] + rng.normal(size=2) * reach * rng.choice([0.5, 1.0, 2.0]),
                              rng.normal(size=3)]) for _ in range(count)]
    ages = [float(rng.choice([0.0, -0.0, 0.5, 3.0, 9.99])) for _ in range(count)]
    fastest = [float(rng.uniform(0.0, 40.0)) for _ in range(count)]
    if special and count:
        states[rng.integers(count)][:2] = rng.choice([np.inf, -np.inf, np.nan, 1e308], size=2)
        ages[rng.integers(count)] = math.nan
    expected = [layer.may_conflict(own, state, f, a) for state, f, a in zip(states, fastest, ages)]
    assert layer.may_conflict_each(own, states, fastest, ages) == expected
