"""UAV kinematics (eqs. 1-3, 23) and target motion models (CV, Singer closed forms)."""
import math

from hypothesis import given, settings, strategies as st
import numpy as np
import pytest
from scipy.linalg import expm

from uav_tracking.core.kinematics import (UavLimits, command_jacobian, rollout, state_jacobian, step,
                                          wrap_angle)
from uav_tracking.core import lvfg
from uav_tracking.core.motion_models import ConstantVelocity, Singer

LIMITS = UavLimits()


def numeric_jacobian(function, point, h=1e-6):
    point = np.asarray(point, dtype=float)
    columns = []
    for index in range(len(point)):
        delta = np.zeros_like(point)
        delta[index] = h
        columns.append((function(point + delta) - function(point - delta)) / (2 * h))
    return np.column_stack(columns)


def test_step_is_the_euler_step_of_eq1():
    state = np.array([10.0, -5.0, 0.3, 18.0, 0.1])
    command = np.array([22.0, -0.2])
    ts = 0.5
    expected = state + ts * np.array([18.0 * math.cos(0.3), 18.0 * math.sin(0.3), 0.1,
                                      (22.0 - 18.0) / LIMITS.speed_time_constant,
                                      (-0.2 - 0.1) / LIMITS.turn_rate_time_constant])
    np.testing.assert_allclose(step(state, command, LIMITS, ts), expected, rtol=1e-14)


def test_rollout_chains_steps():
    state = np.array([0.0, 0.0, 0.0, 20.0, 0.0])
    commands = np.array([[25.0, 0.3], [15.0, -0.5], [20.0, 0.0]])
    states = rollout(state, commands, LIMITS, 0.5)
    manual = state
    for k, command in enumerate(commands):
        manual = step(manual, command, LIMITS, 0.5)
        np.testing.assert_allclose(states[k + 1], manual, rtol=1e-14)


@pytest.mark.parametrize("state", [[0.0, 0.0, 0.0, 20.0, 0.0], [100.0, -40.0, 2.5, 17.0, -0.3]])
def test_state_jacobian_eq23_matches_finite_differences(state):
    command = np.array([21.0, 0.1])
    numeric = numeric_jacobian(lambda x: step(x, command, LIMITS, 0.5), state)
    np.testing.assert_allclose(state_jacobian(np.array(state), LIMITS, 0.5), numeric, atol=1e-7)


def test_command_jacobian_matches_finite_differences():
    state = np.array([3.0, 4.0, 1.0, 19.0, 0.05])
    numeric = numeric_jacobian(lambda u: step(state, u, LIMITS, 0.5), [20.0, 0.0])
    np.testing.assert_allclose(command_jacobian(LIMITS, 0.5), numeric, atol=1e-8)


@settings(max_examples=200, deadline=None)
@given(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3))
def test_clip_keeps_commands_within_eqs_2_and_3(speed, turn):
    clipped = LIMITS.clip(np.array([speed, turn]))
    assert LIMITS.within(clipped)
    if LIMITS.within(np.array([speed, turn])):
        np.testing.assert_array_equal(clipped, [speed, turn])


def test_wrap_angle_range():
    angles = np.linspace(-20, 20, 2001)
    wrapped = wrap_angle(angles)
    assert np.all(wrapped > -math.pi) and np.all(wrapped <= math.pi)
    np.testing.assert_allclose(np.cos(wrapped), np.cos(angles), atol=1e-12)
    assert wrap_angle(-math.pi) == math.pi


@given(st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                 st.sampled_from([k * math.pi for k in range(-9, 10)] + [-0.0, 5e-324, -5e-324, 1e300])))
def test_wrap_angle_of_one_float_is_the_array_wrap_bit_for_bit(angle):
    """The scalar path (Python's %) returns the array path's (np.mod's) number, and a float."""
    with np.errstate(invalid="ignore"):            # an infinite angle: NaN, as numpy's
        expected = wrap_angle(np.array([angle]))[0]
        got_both = [wrap_angle(value) for value in (angle, np.float64(angle))]
    for got in got_both:
        assert type(got) is float
        assert np.array_equal(np.float64(got), expected, equal_nan=True)
        assert math.copysign(1.0, got) == math.copysign(1.0, expected)


def _guidance_field_numpy(position, standoff_radius, direction):
    """lvfg.guidance_field as it was written on numpy arrays (bbdbafb): the reference."""
    x, y = position
    r = math.hypot(x, y)
    if r < 1e-9:
        return np.array([1.0, 0.0])
    r2, rd2 = r * r, standoff_radius * standoff_radius
    return -1.0 / (r * (r2 + rd2)) * np.array([x * (r2 - rd2) + direction * 2.0 * y * r * standoff_radius,
                                               y * (r2 - rd2) - direction * 2.0 * x * r * standoff_radius])


def _guidance_command_numpy(state, target_position, target_velocity, standoff_radius, direction, limits,
                            heading_gain, relative_speed=None):
    """lvfg.guidance_command as it was written on numpy arrays (bbdbafb): the reference."""
    x, y, heading, speed, _ = state
    target_velocity = np.asarray(target_velocity, dtype=float)
    s = limits.cruise_speed if relative_speed is None else relative_speed
    relative = np.array([x - target_position[0], y - target_position[1]])

    def desired_velocity(position):
        return s * _guidance_field_numpy(position, standoff_radius, direction) + target_velocity

    def heading_of(position):
        v = desired_velocity(position)
        return math.atan2(v[1], v[0])

    wanted = desired_velocity(relative)
    psi_d = math.atan2(wanted[1], wanted[0])
    relative_velocity = speed * np.array([math.cos(heading), math.sin(heading)]) - target_velocity
    h = 1e-3
    psi_d_rate = _wrap_array(heading_of(relative + h * relative_velocity)
                             - heading_of(relative - h * relative_velocity)) / (2.0 * h)
    turn = heading_gain * _wrap_array(psi_d - heading) + psi_d_rate
    return limits.clip(np.array([math.hypot(wanted[0], wanted[1]), turn]))


def _wrap_array(angle):
    return float(wrap_angle(np.array([angle]))[0])      # numpy's np.mod, not the one-float path


_coordinate = st.floats(-3e3, 3e3)
_WIDE = UavLimits(cruise_speed=1e3, max_speed_change=999.0, max_turn_rate=1e3)


@settings(max_examples=300)
@given(st.tuples(_coordinate, _coordinate, st.floats(-10, 10), st.floats(0, 30), st.floats(-1, 1)),
       st.tuples(_coordinate, _coordinate), st.tuples(st.floats(-15, 15), st.floats(-15, 15)),
       st.floats(50, 1000), st.sampled_from([-1, 1]), st.floats(0, 2), st.none() | st.floats(0, 40))
def test_lvfg_guidance_on_floats_is_the_numpy_law_bit_for_bit(state, target, velocity, radius, direction,
                                                             gain, relative_speed):
    """guidance_command (Python floats) gives the numbers of the same law on numpy arrays."""
    state, target = np.array(state), np.array(target)
    relative = state[:2] - target
    np.testing.assert_array_equal(lvfg.guidance_field(relative, radius, direction),
                                  _guidance_field_numpy(relative, radius, direction))
    for limits in (LIMITS, _WIDE):            # _WIDE: no clip, the law's own numbers compared
        args = (state, target, np.array(velocity), radius, direction, limits, gain, relative_speed)
        np.testing.assert_array_equal(lvfg.guidance_command(*args), _guidance_command_numpy(*args))


def van_loan(a, g_q_gt, dt):
    """Discretise dx = A x dt + noise (G q G^T) by Van Loan's method: (F, Q)."""
    n = a.shape[0]
    block = np.zeros((2 * n, 2 * n))
    block[:n, :n] = -a
    block[:n, n:] = g_q_gt
    block[n:, n:] = a.T
    e = expm(block * dt)
    f = e[n:, n:].T
    return f, f @ e[:n, n:]


@pytest.mark.parametrize("tau,variance,dt", [(20.0, 1.0, 0.5), (0.9, 4.0, 0.5), (5.0, 0.3, 2.0)])
def test_singer_f_and_q_match_the_continuous_model(tau, variance, dt):
    alpha = 1.0 / tau
    a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -alpha]])
    noise = np.zeros((3, 3))
    noise[2, 2] = 2.0 * alpha * variance          # white-noise PSD of the Singer acceleration
    f, q = van_loan(a, noise, dt)
    model = Singer(tau, variance)
    np.testing.assert_allclose(model.axis_transition(dt), f, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(model.axis_process_noise(dt), q, rtol=1e-6, atol=1e-12)


def test_singer_stationary_acceleration_variance():
    # With a long step the acceleration forgets its past: Q_33 -> sigma_m^2.
    model = Singer(1.0, 2.5)
    assert model.axis_process_noise(50.0)[2, 2] == pytest.approx(2.5, rel=1e-9)


def test_constant_velocity_q_matches_the_continuous_model():
    a = np.array([[0.0, 1.0], [0.0, 0.0]])
    noise = np.array([[0.0, 0.0], [0.0, 0.7]])
    f, q = van_loan(a, noise, 0.5)
    model = ConstantVelocity(0.7)
    np.testing.assert_allclose(model.axis_transition(0.5), f, atol=1e-14)
    np.testing.assert_allclose(model.axis_process_noise(0.5), q, rtol=1e-10)


def test_extrapolation_of_a_constant_velocity_target():
    model = ConstantVelocity()
    state = model.state_from_position_velocity([2000.0, 400.0], [4.0, 3.0])
    positions = model.extrapolate_positions(state, 0.5, 9)
    expected = np.array([[2000.0 + 2.0 * k, 400.0 + 1.5 * k] for k in range(10)])
    np.testing.assert_allclose(positions, expected, rtol=1e-14)


@pytest.mark.parametrize("model", [ConstantVelocity(noise_density=0.3), Singer(12.0, 2.0)])
def test_cached_f_and_q_are_the_fresh_block_diagonal_matrices_and_read_only(model):
    for dt in (0.5, 0.125, 0.5, 3.0):
        size = model.axis_size
        for cached, block in ((model.transition(dt), model.axis_transition(dt)),
                              (model.process_noise(dt), model.axis_process_noise(dt))):
            expected = np.zeros((2 * size, 2 * size))
            expected[:size, :size] = expected[size:, size:] = block
            assert np.array_equal(cached, expected)
            with pytest.raises(ValueError):
                cached[0, 0] = 1.0                 # shared between callers: nobody may change it
    other = ConstantVelocity(noise_density=0.4)    # another model's Q is its own
    assert not np.array_equal(other.process_noise(0.5), ConstantVelocity(noise_density=0.3).process_noise(0.5))


@pytest.mark.parametrize("model", [ConstantVelocity(), Singer(12.0, 2.0)])
def test_the_entries_pick_what_the_index_arrays_pick_as_views(model):
    state = np.arange(model.dim, dtype=float) * 1.5 - 2.0
    covariance = np.arange(model.dim ** 2, dtype=float).reshape(model.dim, model.dim)
    for entries, selector in ((model.position_entries, model.position_selector),
                              (model.velocity_entries, model.velocity_selector)):
        assert isinstance(entries, slice)
        assert np.array_equal(state[entries], state[selector]) and np.shares_memory(state[entries], state)
    block = covariance[model.position_block_entries]
    assert np.array_equal(block, covariance[model.position_block]) and np.shares_memory(block, covariance)


def test_a_model_whose_positions_no_slice_takes_picks_them_with_index_arrays():
    class Reversed(ConstantVelocity):          # [x, vx, y, vy] with y read first: descending entries
        @property
        def position_index(self):
            return (2, 0)

    model = Reversed()
    covariance = np.arange(16.0).reshape(4, 4)
    assert not isinstance(model.position_entries, slice)
    assert list(np.arange(4.0)[model.position_entries]) == [2.0, 0.0]
    assert np.array_equal(covariance[model.position_block_entries], [[10.0, 8.0], [2.0, 0.0]])


def test_pair_entries_keeps_the_order_of_an_index_no_slice_can_take():
    from uav_tracking.core.motion_models import pair_entries

    vector = np.array([10.0, 11.0, 12.0, 13.0])
    assert pair_entries((0, 2)) == slice(0, 3, 2) and list(vector[pair_entries((1, 3))]) == [11.0, 13.0]
    for index in ((2, 0), (1, 1), (-1, 2)):         # descending, repeated, negative: the index array
        picked = pair_entries(index)
        assert not isinstance(picked, slice) and list(vector[picked]) == list(vector[list(index)])


@given(st.floats(-100, 100), st.floats(-2, 2))
def test_clip_equals_numpy_clip_nan_included(speed, turn):
    limits = UavLimits()
    commands = np.array([[speed, turn], [math.nan, turn], [speed, math.nan]])
    expected = np.stack([np.clip(commands[:, 0], 15.0, 25.0),
                         np.clip(commands[:, 1], -limits.max_turn_rate, limits.max_turn_rate)], axis=1)
    assert np.array_equal(limits.clip(commands), expected, equal_nan=True)


_ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from(
    [0.0, -0.0, 15.0, 25.0, math.radians(30.0), -math.radians(30.0), math.nan, -math.inf])


_LIMITS = st.sampled_from([LIMITS, UavLimits(25.0, 3.0, 0.4)]) | st.builds(    # valid, and not (review)
    UavLimits, st.sampled_from([20.0, 5.0, 0.0, -0.0, math.nan, math.inf]),
    st.sampled_from([5.0, 0.0, 20.0, math.nan, math.inf]), st.sampled_from([0.5, 0.0, -0.0, math.nan, math.inf]))


@settings(max_examples=400, deadline=None)
@given(st.lists(st.tuples(_ANY_FLOAT, _ANY_FLOAT), min_size=0, max_size=12),
       st.sampled_from([(-1, 2), (2,), (-1, 1, 2), (1, -1, 2)]), st.booleans(), _LIMITS)
def test_the_compiled_clip_is_numpys_bit_for_bit_and_says_what_changed(pairs, shape, strided, limits):
    """UavLimits.clip_changed in C: numpy's numbers to the bit (NaN kept, signed zeros kept,
    infinities to the bounds) and its 'changed' flag as ``(clipped != commands).any()``, for any
    limits (a zero or NaN bound is clipped by numpy, whose choice there is its own)."""
    from uav_tracking.core import compiled

    assert compiled.clip_commands_kernel is not None, compiled.MISSING
    assert LIMITS._compiled_box is not None          # a valid airframe takes the compiled clip
    flat = np.array(pairs, dtype=float).reshape(-1, 2)
    if shape == (2,):
        flat = flat[:1] if len(flat) else np.array([[math.nan, -0.0]])
    commands = flat.reshape(shape)
    if strided:               # a view that is not C-contiguous
        commands = np.repeat(commands, 2, axis=-1)[..., ::2]
    got, changed = limits.clip_changed(commands)
    expected, expected_changed = limits.clip_numpy(commands)
    assert got.shape == commands.shape and got.tobytes() == expected.tobytes()
    assert changed == expected_changed == bool(np.count_nonzero(expected != commands))


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(-1e4, 1e4), min_size=5, max_size=5),
       st.lists(st.tuples(st.floats(-50, 50), st.floats(-2, 2)), min_size=0, max_size=12),
       st.sampled_from([0.1, 0.5, 1.0]))
def test_the_compiled_rollout_is_the_python_one_bit_for_bit(state, commands, time_step):
    from uav_tracking.core import compiled
    from uav_tracking.core.kinematics import rollout_python

    assert compiled.rollout_kernel is not None, compiled.MISSING
    commands = np.array(commands, dtype=float).reshape(-1, 2)
    expected = rollout_python(state, commands, time_step / LIMITS.speed_time_constant,
                              time_step / LIMITS.turn_rate_time_constant, time_step)
    assert rollout(np.array(state), commands, LIMITS, time_step).tobytes() == expected.tobytes()
