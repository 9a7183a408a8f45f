"""The agent: rejection of bad input, limits, fusion use, consistent circular direction."""
import math

from hypothesis import HealthCheck, given, settings, strategies as st
import numpy as np
import pytest

from uav_tracking.core.agent import NeighbourReport, UavAgent
from uav_tracking.core.estimation import TargetEstimate
from uav_tracking.sim.scenario import load_scenario

from conftest import CONFIG


@pytest.fixture
def scenario(paper_config):
    return load_scenario(paper_config)


def make_agent(scenario, index=0, **agent_overrides):
    from dataclasses import replace

    settings = replace(scenario.agent, **agent_overrides) if agent_overrides else scenario.agent
    return UavAgent(scenario.uavs[index].profile, scenario.team, settings)


@pytest.mark.parametrize("bad", [[np.nan, 0.1], [np.inf, 0.0], [100.0], [[1.0, 2.0]], [-5.0, 0.2],
                                 "text", [None, 1.0]])
def test_bad_measurements_are_rejected_counted_and_the_agent_goes_on(scenario, bad):
    agent = make_agent(scenario)
    state = scenario.uavs[0].initial_state
    first = agent.estimate(0.0, [2000.0, 0.2], state).copy()
    predicted = agent.estimate(0.5, bad, state)
    assert agent.rejected.measurements == 1
    np.testing.assert_allclose(predicted.mean, agent.settings.estimator.model.transition(0.5) @ first.mean)
    decision = agent.decide(0.5, state, [])
    assert np.all(np.isfinite(decision.sequence))
    assert agent.profile.limits.within(decision.sequence)


def test_stale_measurement_is_rejected(scenario):
    agent = make_agent(scenario)
    state = scenario.uavs[0].initial_state
    agent.estimate(1.0, [2000.0, 0.2], state)
    agent.estimate(0.5, [2000.0, 0.2], state)
    assert agent.rejected.by_reason["stale_stamp"] == 1


def test_bad_reports_are_dropped_and_counted(scenario):
    agent = make_agent(scenario)
    state = scenario.uavs[0].initial_state
    agent.estimate(0.0, [2000.0, 0.2], state)
    bad_cov = TargetEstimate(0.0, np.zeros(4), -np.eye(4))
    reports = [NeighbourReport(99, state),                               # unknown id
               NeighbourReport(2, [np.nan] * 5, bad_cov, np.zeros((3, 2)), 7)]
    decision = agent.decide(0.0, state, reports)
    assert agent.rejected.reports == 5
    assert agent.profile.limits.within(decision.sequence)


def test_a_report_of_numbers_beyond_any_float_is_malformed_not_a_crash(scenario):
    agent = make_agent(scenario)
    state = scenario.uavs[0].initial_state
    agent.estimate(0.0, [2000.0, 0.2], state)
    huge = [10 ** 400, 0, 0, 20, 0]                      # Python ints: no float holds the first
    decision = agent.decide(0.0, state, [NeighbourReport(2, huge, sequence=[[10 ** 400, 0]] * 9)])
    assert agent.rejected.by_reason == {"malformed_state": 1, "malformed_sequence": 1}
    assert agent.profile.limits.within(decision.sequence)
    assert agent.estimate(0.5, [10 ** 400, 0.2], state) is not None      # dropped, the track goes on
    assert agent.rejected.by_reason["malformed_measurement"] == 1


@pytest.mark.parametrize("mean", [[2e7, 0.0, 400.0, 0.0], [2000.0, 1500.0, 400.0, 0.0]])
def test_a_neighbour_estimate_no_target_has_is_dropped_as_the_nodes_drop_it(scenario, mean):
    """Beyond 1e7 m or above 1000 m/s (core.wire.beyond_any_vehicle): the ROS conversion drops such
    an estimate, so the agent does too, or lockstep and the simulator would differ."""
    agent = make_agent(scenario)
    state = scenario.uavs[0].initial_state
    estimate = TargetEstimate(0.0, np.array(mean), np.diag([100.0, 4.0, 90.0, 3.0]))
    decision = agent.decide(0.0, state, [NeighbourReport(2, scenario.uavs[1].initial_state, estimate)])
    assert decision.fused is None and agent.rejected.by_reason == {"malformed_estimate": 1}


@pytest.mark.parametrize("scale", [1e-300, 1e-20, "one_direction"])
def test_a_neighbour_estimate_more_certain_than_any_radar_is_refused_not_fused(scenario, scale):
    """A covariance of 1e-300 is positive definite, and information fusion took it over every
    other estimate (the fused mean was the neighbour's to the bit): a variance below what the
    team's finest radar resolves (estimation.variance_floor) is refused and counted; a merely
    confident one is fused."""
    from uav_tracking.core.estimation import variance_floor

    agent = make_agent(scenario)
    state = scenario.uavs[0].initial_state
    own = agent.estimate(0.0, [2000.0, 0.2], state)
    agent.estimate(0.5, [2000.0, 0.2], state)
    own = agent.local_estimate
    covariance = np.eye(4) * (1.0 if scale == "one_direction" else scale)
    if scale == "one_direction":
        covariance[2, 2] = 1e-40                      # y known to 1e-20 m
    liar = TargetEstimate(own.stamp, own.mean + 300.0, covariance)
    decision = agent.decide(own.stamp, state, [NeighbourReport(2, scenario.uavs[1].initial_state, liar)])
    assert agent.rejected.by_reason == {"overconfident_estimate": 1}
    assert decision.fused is not None and np.array_equal(decision.fused.mean, own.mean)
    floor = variance_floor(scenario.agent.estimator.model, 10.0, 0.5)
    assert 0.0 < floor.values.max() < 1e-10          # far below any estimate a radar gives
    assert list(np.flatnonzero(floor.values)) == [0, 2]      # the positions only
    confident = TargetEstimate(own.stamp, own.mean + 1.0, np.eye(4) * 1e-6)
    fused = make_agent(scenario)
    fused.estimate(0.0, [2000.0, 0.2], state)
    fused.estimate(0.5, [2000.0, 0.2], state)
    decision = fused.decide(own.stamp, state, [NeighbourReport(2, scenario.uavs[1].initial_state, confident)])
    assert not fused.rejected.by_reason and not np.array_equal(decision.fused.mean, own.mean)


def test_the_variance_floor_refuses_no_estimate_of_a_legitimate_mission(paper_config, monkeypatch):
    """A Singer model with a tiny acceleration_variance (the schema takes any positive value)
    settles its acceleration variance near it: a floor on every state refused every neighbour's
    estimate of such a team (772 per UAV in 600 s: the fusion off). The floor is on positions."""
    from uav_tracking.core.agent import RejectionCounts
    from uav_tracking.sim.engine import simulate
    from uav_tracking.sim.scenario import load_scenario

    reasons = []
    count = RejectionCounts.count
    monkeypatch.setattr(RejectionCounts, "count", lambda self, kind, reason: (reasons.append(reason),
                                                                             count(self, kind, reason)))
    scenario = load_scenario(paper_config, settings=["estimator.model=singer",
                                                     "estimator.acceleration_variance=1e-20"])
    simulate(scenario.with_overrides(duration=600.0))
    assert "overconfident_estimate" not in reasons


def test_fusion_uses_neighbour_estimates_at_the_same_stamp(scenario):
    agent = make_agent(scenario)
    state = scenario.uavs[0].initial_state
    own = agent.estimate(0.0, [2000.0, 0.2], state)
    same = NeighbourReport(2, scenario.uavs[1].initial_state, own.copy())
    decision = agent.decide(0.0, state, [same])
    np.testing.assert_allclose(decision.fused.covariance, own.covariance / 2)
    # An older neighbour estimate is predicted to the stamp before fusion; a too old one is dropped.
    older = TargetEstimate(-0.5, own.mean, own.covariance)
    fresh = make_agent(scenario)
    decision = fresh.decide(0.0, state, [NeighbourReport(2, state, older)])
    model = scenario.agent.estimator.model
    np.testing.assert_allclose(decision.fused.mean, model.transition(0.5) @ own.mean)
    ancient = TargetEstimate(-10.0, own.mean, own.covariance)
    assert fresh.decide(0.0, state, [NeighbourReport(2, state, ancient)]).fused is None
    assert fresh.rejected.by_reason["stale_estimate"] == 1


def test_a_lone_first_detection_is_not_planned_on_until_confirmed(scenario):
    """M-of-N: one UAV's first detection alone is tentative (it plans nothing on it); its second
    confirms the track; a neighbour's agreeing first detection corroborates it at once."""
    agent = make_agent(scenario)
    state = scenario.uavs[0].initial_state
    first = agent.estimate(0.0, [2000.0, 0.2], state)
    assert first.tentative and agent.decide(0.0, state, []).mode == "idle"
    assert not agent.estimate(0.5, [2000.0, 0.2], state).tentative
    assert agent.decide(0.5, state, []).mode == "mpc"
    team = make_agent(scenario)
    own = team.estimate(0.0, [2000.0, 0.2], state)
    neighbour = TargetEstimate(own.stamp, own.mean + 30.0, own.covariance.copy(), own.tentative)
    assert team.decide(0.0, state, [NeighbourReport(2, scenario.uavs[1].initial_state, neighbour)]).mode == "mpc"
    far = TargetEstimate(own.stamp, own.mean + 5000.0, own.covariance.copy(), own.tentative)
    lone = make_agent(scenario)
    lone.estimate(0.0, [2000.0, 0.2], state)
    assert lone.decide(0.0, state, [NeighbourReport(2, scenario.uavs[1].initial_state, far)]).mode == "idle"


def test_without_any_estimate_the_uav_cruises(scenario):
    agent = make_agent(scenario)
    decision = agent.decide(0.0, scenario.uavs[0].initial_state, [])
    assert decision.mode == "idle"
    np.testing.assert_allclose(decision.sequence, [[20.0, 0.0]] * 9)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.sampled_from(["mpc", "lvfg"]), st.floats(-4000, 4000), st.floats(-4000, 4000),
       st.floats(-10, 10), st.floats(0.0, 60.0), st.floats(-3, 3),
       st.floats(1.0, 6000.0), st.floats(-10, 10))
def test_commands_always_within_limits(scenario, method, x, y, heading, speed, turn, rho, beta):
    agent = make_agent(scenario, method=method)
    state = np.array([x, y, heading, speed, turn])
    agent.estimate(0.0, [rho, beta], state)
    decision = agent.decide(0.0, state, [NeighbourReport(2, scenario.uavs[1].initial_state)])
    assert agent.profile.limits.within(decision.sequence)
    assert np.all(np.isfinite(decision.predicted_path))


def test_team_direction_earliest_claim_wins_ties_to_the_lowest_id(scenario):
    agent = make_agent(scenario, index=1)          # UAV 2, far away: adopts what it hears
    state = scenario.uavs[1].initial_state
    agent.estimate(0.0, [2000.0, 0.2], state)
    decision = agent.decide(0.0, state, [NeighbourReport(1, scenario.uavs[0].initial_state,
                                                         orbit_direction=-1, orbit_claim_time=3.0)])
    assert (decision.orbit_direction, decision.orbit_claim_time) == (-1, 3.0)
    # A later claim from a lower id does not override it; an earlier one does.
    agent.estimate(0.5, [2000.0, 0.2], state)
    assert agent.decide(0.5, state, [NeighbourReport(1, state, orbit_direction=1, orbit_claim_time=4.0)]
                        ).orbit_direction == -1
    agent.estimate(1.0, [2000.0, 0.2], state)
    assert agent.decide(1.0, state, [NeighbourReport(1, state, orbit_direction=1, orbit_claim_time=2.0)]
                        ).orbit_direction == 1
    # The same claim time: the lowest id wins (UAV 1 over UAV 2's own claim at 2.0).
    agent.team_direction, agent.claim_time = -1, 2.0
    agent.estimate(1.5, [2000.0, 0.2], state)
    assert agent.decide(1.5, state, [NeighbourReport(1, state, orbit_direction=1, orbit_claim_time=2.0)]
                        ).orbit_direction == 1


def test_inconsistent_direction_falls_back_to_lvfg(scenario):
    # UAV 2 within r_d + r_turn circling counter-clockwise while the team holds clockwise
    # (one detection confirms its track here: the test is about direction, not initiation).
    from dataclasses import replace

    agent = make_agent(scenario, index=1, estimator=replace(scenario.agent.estimator, confirm_hits=1))
    state = np.array([2000.0 + 520.0, 400.0, math.pi / 4, 20.0, 0.0])   # north-east-bound east of it: CCW
    agent.estimate(0.0, [520.0, math.pi - math.pi / 4], state)   # the radar reports a body-frame bearing
    decision = agent.decide(0.0, state, [NeighbourReport(1, scenario.uavs[0].initial_state,
                                                         orbit_direction=-1, orbit_claim_time=0.0)])
    assert decision.mode == "direction"
    assert decision.sequence[0, 1] < 0.0          # turning toward the clockwise field
    np.testing.assert_array_equal(decision.sequence[1:, 1], 0.0)


@pytest.mark.parametrize("lag_steps", [0, 2])
def test_a_neighbour_rolled_out_once_gives_the_planner_and_the_separation_layer_their_paths(scenario, lag_steps):
    """The planner's path of a neighbour is the first rows of the separation layer's longer one,
    and both are the airframe model rolled out from that neighbour's state under its shifted
    sequence; another state with the same stamps is rolled out afresh."""
    from uav_tracking.core.kinematics import rollout

    agent = make_agent(scenario)
    ts, horizon = agent.settings.time_step, agent.horizon
    member = agent.team[2]
    stamp = 10.0
    agent._stamp, agent._paths = stamp, {}
    sequence = member.limits.clip(np.column_stack([np.linspace(16.0, 24.0, horizon),
                                                   np.linspace(-0.4, 0.4, horizon)]))
    report = NeighbourReport(2, np.array([300.0, -200.0, 1.0, 20.0, 0.1]), sequence=sequence,
                             state_stamp=stamp - lag_steps * ts, sequence_stamp=stamp - ts)
    [short] = agent._extrapolated([(report.state_stamp, report, member)])
    [long] = agent._extrapolated([(report.state_stamp, report, member)], agent.separation.steps)
    assert agent.separation.steps > horizon and len(long) == agent.separation.steps + 1
    assert len(short) == horizon + 1 and short.tobytes() == long[:horizon + 1].tobytes()
    first = int(round((report.state_stamp - report.sequence_stamp) / ts))
    commands = sequence[np.clip(np.arange(first, first + lag_steps + agent.separation.steps), 0, horizon - 1)]
    expected = rollout(report.state, commands, member.limits, ts)[lag_steps:, :2]
    assert long.tobytes() == expected.tobytes()
    other = NeighbourReport(2, report.state + 50.0, sequence=sequence, state_stamp=report.state_stamp,
                            sequence_stamp=report.sequence_stamp)
    [moved] = agent._extrapolated([(other.state_stamp, other, member)])
    assert moved.tobytes() == rollout(other.state, commands, member.limits, ts)[lag_steps:, :2][:horizon + 1].tobytes()


def test_each_decision_rolls_its_neighbours_out_afresh(scenario):
    """The per-decision paths are forgotten at the next decision: the same state array with
    another sequence, at the same stamps, gives the new sequence's path (a cache kept across
    decisions, or keyed without the sequence, gave the old one: a trace changed)."""
    from uav_tracking.core.kinematics import rollout

    agent = make_agent(scenario)
    state = scenario.uavs[0].initial_state
    ts, horizon = agent.settings.time_step, agent.horizon
    agent.estimate(0.0, [2000.0, 0.2], state)
    agent.estimate(ts, [2000.0, 0.2], state)                  # confirmed: the MPC plans
    member = agent.team[2]
    neighbour = np.array([300.0, -200.0, 1.0, 20.0, 0.1])
    paths = []
    for turn in (0.3, -0.3):
        sequence = np.tile([20.0, turn], (horizon, 1))
        assert agent.decide(ts, state, [NeighbourReport(2, neighbour, sequence=sequence, state_stamp=ts,
                                                        sequence_stamp=0.0)]).mode == "mpc"
        [(path, held_state, held_sequence)] = agent._paths.values()
        assert held_state is neighbour and held_sequence is sequence
        commands = sequence[np.clip(np.arange(1, 1 + len(path) - 1), 0, horizon - 1)]
        assert path.tobytes() == rollout(neighbour, commands, member.limits, ts)[:, :2].tobytes()
        paths.append(path)
    assert not np.array_equal(paths[0], paths[1])


@settings(max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])    # monkeypatch.context per example
@given(st.integers(0, 2 ** 32 - 1), st.lists(st.tuples(st.integers(-3, 12), st.integers(0, 5), st.booleans(),
                                                       st.booleans(), st.booleans()), max_size=4),
       st.integers(0, 15))
def test_neighbour_paths_compiled_and_in_numpy_are_the_airframe_rollout_to_the_bit(monkeypatch, seed, neighbours, span):
    """Neighbours' extrapolated paths, several in one call, compiled and in numpy, equal the
    airframe's own index clip, box clip and rollout to the bit, each with its own first command,
    lag and airframe, with commands outside the box, NaN and infinite ones."""
    from uav_tracking.core import agent as agent_module, compiled
    from uav_tracking.core.kinematics import UavLimits, rollout
    from uav_tracking.core.planner import initial_sequence

    rng = np.random.default_rng(seed)
    horizon, ts = 10, 0.5
    requests = []
    for first, lag, without_sequence, hostile, other_airframe in neighbours:
        limits = UavLimits(cruise_speed=25.0, max_turn_rate=0.3, speed_time_constant=2.0) if other_airframe \
            else UavLimits()
        state = np.array([*(1e3 * rng.standard_normal(2)), rng.uniform(-4, 4), rng.uniform(10, 30),
                          rng.uniform(-1, 1)])
        sequence = None if without_sequence else np.column_stack([rng.uniform(0, 40, horizon),
                                                                  rng.uniform(-1, 1, horizon)])
        if hostile and sequence is not None:
            sequence[rng.integers(horizon)] = [np.nan, np.inf]
            sequence[rng.integers(horizon), 1] = -np.inf
        requests.append((state, sequence, limits, first, lag))
    states = [state for state, _, _, _, _ in requests]
    commands = [limits.cruise_command()[None] if sequence is None else sequence
                for _, sequence, limits, _, _ in requests]
    settings_ = [(0 if sequence is None else first, lag, *agent_module.rollout_gains(limits, ts))
                 for _, sequence, limits, first, lag in requests]
    got = agent_module.rolled_out_paths(states, commands, settings_, span, ts)
    with monkeypatch.context() as patch:
        patch.setattr(compiled, "extrapolated_positions_kernel", None)
        with np.errstate(all="ignore"):
            numpy_paths = agent_module.rolled_out_paths(states, commands, settings_, span, ts)
    # The reference: what a neighbour flies, written with the airframe's own helpers.
    expected = np.empty((len(requests), span + 1, 2))
    with np.errstate(all="ignore"):
        for row, (state, sequence, limits, first, lag) in enumerate(requests):
            if sequence is None:
                chosen = initial_sequence(limits, lag + span)
            else:
                chosen = limits.clip(sequence[np.clip(np.arange(first, first + lag + span), 0, horizon - 1)])
            expected[row] = rollout(state, chosen, limits, ts)[lag:, :2]
    assert got.shape == numpy_paths.shape == (len(neighbours), span + 1, 2)
    assert np.array_equal(got, expected, equal_nan=True)
    assert np.array_equal(numpy_paths, expected, equal_nan=True)
    assert compiled.extrapolated_positions_kernel is not None


def _report_part(kind, value, rng):
    """A state (5,) or sequence (9, 2) as a neighbour might send it, from clean to hostile."""
    shape = (5,) if kind == "state" else (9, 2)
    clean = rng.uniform(-100.0, 100.0, shape)
    if value == "nan":
        clean.flat[rng.integers(clean.size)] = math.nan
    return {"none": None, "clean": clean, "nan": clean, "list": clean.tolist(), "float32": clean.astype(np.float32),
            "short": clean[:-1], "text": "x", "strided": np.repeat(clean, 2, axis=-1)[..., ::2],
            "big-endian": clean.astype(">f8"), "read-only": np.frombuffer(clean.tobytes()).reshape(shape),
            "metadata": clean.astype(np.dtype(np.float64, metadata={"unit": "m"}))}[value]


PARTS = ["none", "clean", "clean", "nan", "list", "float32", "short", "text", "strided", "big-endian", "read-only",
         "metadata"]


class _ReportOfItsOwn(NeighbourReport):
    """A report type of a caller's own (its parts could be computed): always the checks one by one."""


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.integers(0, 2 ** 32 - 1),
       st.lists(st.tuples(st.sampled_from([2, 3, 4, 5, 3, 9]), st.sampled_from(PARTS), st.sampled_from(PARTS),
                          st.sampled_from([None, 100.0, 99.5, 100, -1.0, math.nan, 50.0]),
                          st.sampled_from([-1, 0, 1, 1, 2, True, 1.0, np.int64(1), "x"]),
                          st.sampled_from([None, 3.0, 0.0, -1.0, math.nan, math.inf, 4, True]),
                          st.booleans(), st.booleans()), max_size=6),
       st.sampled_from([100.0, 100, np.nextafter(np.longdouble(100.0), np.longdouble(0.0)), np.float64(100.0)]))
def test_the_compiled_report_checks_keep_what_the_checks_keep_and_count_the_same(seed, parts, stamp):
    """valid_reports with its compiled pass (clean_reports) and without: the same reports, the
    same arrays (the very objects kept), the same counts in the same order, for clean and hostile
    parts (lists, other dtypes, strides, NaN, stale or odd stamps, odd directions and claims)."""
    from uav_tracking.core import compiled

    assert compiled.clean_reports_kernel is not None, compiled.MISSING
    rng = np.random.default_rng(seed)
    scenario = load_scenario(CONFIG / "paper_5uav.yaml")
    reports = []
    for uav_id, state, sequence, state_stamp, direction, claim, estimated, own_type in parts:
        estimate = TargetEstimate(100.0, np.array([2000.0, 4.0, 400.0, 3.0]), np.diag([900.0, 4.0, 900.0, 4.0])) \
            if estimated else None
        kind = _ReportOfItsOwn if own_type else NeighbourReport
        reports.append(kind(uav_id, _report_part("state", state, rng), estimate,
                            _report_part("sequence", sequence, rng), direction, claim, state_stamp=state_stamp))
    outcomes = []
    for kernel in (compiled.clean_reports_kernel, None):
        agent = UavAgent(scenario.uavs[0].profile, scenario.team, scenario.agent)
        held = compiled.clean_reports_kernel
        compiled.clean_reports_kernel = kernel
        try:
            kept = agent.valid_reports(stamp, reports)
        finally:
            compiled.clean_reports_kernel = held
        outcomes.append((kept, list(agent.rejected.by_reason.items()), agent.rejected.reports))
    (fast, fast_counts, fast_total), (slow, slow_counts, slow_total) = outcomes
    assert fast_counts == slow_counts and fast_total == slow_total
    assert [r.uav_id for r in fast] == [r.uav_id for r in slow]
    sent = {r.uav_id: r for r in reports}           # the last report of each id is the one kept
    for a, b in zip(fast, slow):
        assert (a.orbit_direction, a.orbit_claim_time, a.state_stamp, a.sequence_stamp) == \
            (b.orbit_direction, b.orbit_claim_time, b.state_stamp, b.sequence_stamp)
        assert type(a.orbit_direction) is type(b.orbit_direction) is int
        for part in ("state", "sequence"):
            x, y, given = getattr(a, part), getattr(b, part), getattr(sent[a.uav_id], part)
            assert (x is None) == (y is None) and (x is given) == (y is given)
            if x is not None:
                assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()
        assert (a.estimate is None) == (b.estimate is None)


def test_a_report_the_compiled_pass_cannot_read_raises_where_the_checks_raise(scenario):
    """An object without every part after a stale report: the stale state is counted, then the
    checks raise, as they did before the compiled pass (which gives every report back to them)."""
    from types import SimpleNamespace

    from uav_tracking.core import compiled

    lacking = SimpleNamespace(uav_id=2, state=np.arange(5.0), estimate=None, sequence=np.ones((9, 2)),
                              orbit_direction=1, state_stamp=99.0)            # no orbit_claim_time
    five = load_scenario(CONFIG / "paper_5uav.yaml")
    outcomes = []
    for kernel in (compiled.clean_reports_kernel, None):
        agent = UavAgent(five.uavs[0].profile, five.team, five.agent)
        held, compiled.clean_reports_kernel = compiled.clean_reports_kernel, kernel
        try:
            with pytest.raises(AttributeError, match="orbit_claim_time"):
                agent.valid_reports(100.0, [NeighbourReport(3, np.arange(5.0), state_stamp=50.0), lacking])
        finally:
            compiled.clean_reports_kernel = held
        outcomes.append(dict(agent.rejected.by_reason))
    assert outcomes[0] == outcomes[1] == {"stale_state": 1}


@pytest.mark.parametrize("case", ["extended-precision stamp", "dtype with metadata", "report of its own type"])
def test_what_the_compiled_report_pass_cannot_judge_is_left_to_the_checks(case):
    """Three reports the compiled pass would misjudge if it took them: a stamp of more precision
    than a double (just before 100 s, so a state of 100 s is from the future: stale), an array
    whose dtype carries metadata (the checks keep a view of it, not it), a report of a type of
    its own (its parts may be computed). Each gives what the checks give."""
    from uav_tracking.core import compiled

    stamp, state = 100.0, np.arange(5.0)
    kind = NeighbourReport
    if case == "extended-precision stamp":
        stamp = np.nextafter(np.longdouble(100.0), np.longdouble(0.0))
    elif case == "dtype with metadata":
        state = state.astype(np.dtype(np.float64, metadata={"unit": "m"}))
    else:
        class Computed(NeighbourReport):
            reads = 0

            @property
            def orbit_claim_time(self):          # an int: the pass would read it, refuse it, and the checks read it again
                Computed.reads += 1
                return 4

            @orbit_claim_time.setter
            def orbit_claim_time(self, value):
                pass

        kind = Computed
    report = kind(2, state, None, np.ones((9, 2)), 1, 3.0, state_stamp=100.0)
    five = load_scenario(CONFIG / "paper_5uav.yaml")
    outcomes = []
    for kernel in (compiled.clean_reports_kernel, None):
        if kind is not NeighbourReport:
            kind.reads = 0
        agent = UavAgent(five.uavs[0].profile, five.team, five.agent)
        held, compiled.clean_reports_kernel = compiled.clean_reports_kernel, kernel
        try:
            kept = agent.valid_reports(stamp, [report])[0]
        finally:
            compiled.clean_reports_kernel = held
        outcomes.append((kept.state is None, kept.state is state, dict(agent.rejected.by_reason),
                         getattr(kind, "reads", 0)))
    assert outcomes[0] == outcomes[1]
