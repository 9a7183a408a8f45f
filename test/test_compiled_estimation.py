"""The estimator's compiled arithmetic (uav_tracking/core/_estimation.pyx) gives numpy's numbers
to the bit: every function against the numpy code it replaces, on random and hostile inputs."""
import contextlib
import math

from hypothesis import given, settings, strategies as st
import numpy as np
import pytest

from uav_tracking.core import agent, association, compiled, estimation, fusion, motion_models, tracking
from uav_tracking.core.estimation import TargetEstimate
from uav_tracking.core.motion_models import ConstantVelocity, Singer

MODULES = (agent, association, estimation, fusion, motion_models)


@contextlib.contextmanager
def numpy_only():
    """Run the numpy code (the reference) inside ``with numpy_only():``."""
    held = [module._compiled for module in MODULES], tracking._compiled_gate, tracking._compiled_nearest_update
    try:
        for module in MODULES:
            module._compiled = None
        tracking._compiled_gate = tracking._compiled_nearest_update = None
        yield
    finally:
        for module, value in zip(MODULES, held[0]):
            module._compiled = value
        tracking._compiled_gate, tracking._compiled_nearest_update = held[1:]


def same(a, b) -> bool:
    """Equal to the bit (NaNs where the other has NaNs)."""
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True) and \
        np.array_equal(np.signbit(a[~np.isnan(a)]), np.signbit(b[~np.isnan(b)]))


def random_covariance(rng, n, scale):
    a = rng.standard_normal((n, n)) * scale
    c = a @ a.T + 1e-6 * scale ** 2 * np.eye(n)
    return 0.5 * (c + c.T)


problems = st.tuples(st.integers(0, 2 ** 32 - 1), st.sampled_from([4, 6]), st.floats(-3.0, 4.0))


def test_the_estimator_arithmetic_is_bound_to_numpys_blas():
    """Here numpy is the wheel with its own OpenBLAS: the compiled functions are in use."""
    assert compiled.estimation is not None, compiled.ESTIMATION_MISSING
    assert compiled.estimation.bound()
    assert all(module._compiled is compiled.estimation for module in MODULES)
    assert compiled.numpy_trigonometry_is_libm() and tracking._compiled_gate is compiled.estimation.gate
    assert tracking._compiled_nearest_update is compiled.estimation.nearest_update
    assert compiled.NUMPY_BLAS_LIBRARY in compiled.numpy_blas_path()


def test_the_binding_check_refuses_functions_that_differ_from_numpy():
    class OffByOneUlp:
        def predict(self, mean, covariance, transition, noise):
            out_mean, out_cov = compiled.estimation.predict(mean, covariance, transition, noise)
            return np.nextafter(out_mean, np.inf), out_cov

        kalman_update = staticmethod(compiled.estimation.kalman_update)

    assert compiled._agrees_with_numpy(OffByOneUlp()) == "predict"
    assert compiled._agrees_with_numpy(compiled.estimation) == ""


@settings(max_examples=150, deadline=None)
@given(problems, st.floats(0.01, 30.0))
def test_prediction_and_update_give_numpys_numbers(problem, dt):
    seed, n, exponent = problem
    rng = np.random.default_rng(seed)
    model = ConstantVelocity() if n == 4 else Singer()
    scale = 10.0 ** exponent
    estimate = TargetEstimate(1.0, 10 * scale * rng.standard_normal(n), random_covariance(rng, n, scale))
    jacobian = rng.standard_normal((2, n))
    noise = np.diag(rng.uniform(0.01, 100.0, 2))
    innovation = rng.standard_normal(2)
    got = [estimation.predicted(estimate, model, 1.0 + dt),
           estimation.kalman_update(estimate.mean, estimate.covariance, innovation, jacobian, noise),
           estimation.innovation_covariance(estimate.covariance, jacobian, noise),
           model.extrapolate_positions(estimate.mean, dt, 12)]
    with numpy_only():
        expected = [estimation.predicted(estimate, model, 1.0 + dt),
                    estimation.kalman_update(estimate.mean, estimate.covariance, innovation, jacobian, noise),
                    estimation.innovation_covariance(estimate.covariance, jacobian, noise),
                    model.extrapolate_positions(estimate.mean, dt, 12)]
    assert same(got[0].mean, expected[0].mean) and same(got[0].covariance, expected[0].covariance)
    assert got[0].stamp == expected[0].stamp and got[0].tentative == expected[0].tentative
    assert all(same(g, e) for g, e in zip(got[1], expected[1]))
    assert same(got[2], expected[2]) and same(got[3], expected[3])


@settings(max_examples=150, deadline=None)
@given(problems, st.integers(2, 6), st.booleans())
def test_fusion_and_agreement_give_numpys_numbers(problem, count, tentative):
    seed, n, exponent = problem
    rng = np.random.default_rng(seed)
    scale = 10.0 ** exponent
    centre = 100 * scale * rng.standard_normal(n)
    estimates = [TargetEstimate(2.0, centre + scale * rng.standard_normal(n) * rng.uniform(0, 5),
                                random_covariance(rng, n, scale), tentative and k == 0) for k in range(count)]
    index = (0, n // 2)
    got = (estimation.fuse(estimates), fusion.consistent_estimates(estimates, 0.99, index),
           estimation.valid_estimates(estimates, n))
    with numpy_only():
        expected = (estimation.fuse(estimates), fusion.consistent_estimates(estimates, 0.99, index),
                    estimation.valid_estimates(estimates, n))
    assert same(got[0].mean, expected[0].mean) and same(got[0].covariance, expected[0].covariance)
    assert [id(e) for e in got[1]] == [id(e) for e in expected[1]]
    assert got[2] == expected[2]


@settings(max_examples=200, deadline=None)
@given(problems, st.integers(2, 6), st.sampled_from(["agree", "spread", "tentative", "stamps", "singular",
                                                      "singular_pair", "float32", "sizes", "fortran"]))
def test_fusing_when_all_agree_in_one_call_gives_the_agreement_test_and_fuse(problem, count, case):
    """fuse_if_all_agree: fuse's numbers where consistent_estimates keeps every estimate, False
    where fuse raises LinAlgError, consistent_estimates' LinAlgError where it raises one, and None
    (the general way) wherever consistent_estimates would drop one or the call cannot take them."""
    seed, n, exponent = problem
    rng = np.random.default_rng(seed)
    scale = 10.0 ** exponent
    centre = 100 * scale * rng.standard_normal(n)
    spread = 1e3 if case == "spread" else 1e-3
    estimates = [TargetEstimate(2.0, centre + spread * scale * rng.standard_normal(n), random_covariance(rng, n, scale))
                 for _ in range(count)]
    last = estimates[-1]
    if case == "tentative":
        estimates[-1] = TargetEstimate(2.0, last.mean, last.covariance, True)
    elif case == "stamps":
        estimates[-1] = TargetEstimate(2.5, last.mean, last.covariance)
    elif case == "singular":                          # no velocity information anywhere: fuse's inverse fails
        covariances = [e.covariance.copy() for e in estimates]
        for cov in covariances:
            cov[1, :] = cov[:, 1] = 0.0
        estimates = [TargetEstimate(2.0, e.mean, cov) for e, cov in zip(estimates, covariances)]
    elif case == "singular_pair":                     # zero position blocks: the pair's S is singular
        covariances = [e.covariance.copy() for e in estimates]
        for cov in covariances:
            cov[np.ix_([0, n // 2], [0, n // 2])] = 0.0
        estimates = [TargetEstimate(2.0, e.mean, cov) for e, cov in zip(estimates, covariances)]
    elif case == "float32":
        estimates[-1] = TargetEstimate(2.0, last.mean.astype(np.float32), last.covariance)
    elif case == "sizes":
        estimates[-1] = TargetEstimate(2.0, last.mean[:-1], last.covariance[:-1, :-1])
    elif case == "fortran":
        estimates[-1] = TargetEstimate(2.0, last.mean, np.asfortranarray(last.covariance + 0.0 * np.arange(n)))
    index, gamma = (0, n // 2), fusion.gate_threshold(0.99)

    def general():
        try:
            kept = fusion.consistent_estimates(estimates, 0.99, index)
        except np.linalg.LinAlgError:
            return "agreement raises"
        except ValueError:                          # estimates of two sizes (the agent's checks refuse them)
            return "fuse refuses"
        if [id(e) for e in kept] != [id(e) for e in estimates]:
            return None
        try:
            return estimation.fuse(kept)
        except np.linalg.LinAlgError:
            return False
        except ValueError:
            return "fuse refuses"
    with np.errstate(all="ignore"):
        expected = general()
        try:
            got = compiled.estimation.fuse_if_all_agree(estimates, *index, gamma)
        except np.linalg.LinAlgError:
            got = "agreement raises"
    if case in ("float32", "sizes", "fortran", "tentative", "stamps") or expected is None or expected == "fuse refuses":
        assert got is None                        # the general way, which then does what it does
    elif expected is False or isinstance(expected, str):
        assert got == expected
    else:
        assert isinstance(got, tuple) and same(got[0], expected.mean) and same(got[1], expected.covariance)
    if case == "agree":
        assert isinstance(got, tuple)             # the common case does take the one call
        # At the gate: d^2 = gamma agrees, the next float below it does not (position_agreement's
        # rule; a pair of estimates, d^2 as _pair_solve computes it).
        pair = estimates[:2]
        d = pair[0].mean[list(index)] - pair[1].mean[list(index)]
        block = np.ix_(index, index)
        x = np.linalg.solve(pair[0].covariance[block] + pair[1].covariance[block], d)
        distance = (0.0 + d[0] * x[0]) + d[1] * x[1]
        for gate, agrees in ((distance, True), (np.nextafter(distance, -np.inf), False)):
            stacked = (np.array([e.mean for e in pair]), np.array([e.covariance for e in pair]))
            assert bool(compiled.estimation.position_agreement(*stacked, *index, gate).all()) is agrees
            assert isinstance(compiled.estimation.fuse_if_all_agree(pair, *index, gate), tuple) is agrees
    if case == "singular":
        assert got is False
    if case == "singular_pair":
        assert got == "agreement raises"


def _hostile_estimate(rng, kind, n, axis):
    """One neighbour estimate of a kind the checks must tell apart (see the test below)."""
    mean = rng.uniform(-30.0, 30.0, n)                 # velocities (and accelerations) of a target
    mean[0], mean[axis] = rng.uniform(-5e3, 5e3, 2)    # its position
    covariance = random_covariance(rng, n, rng.uniform(0.5, 50.0))
    stamp = 3.0
    if kind == "negative":
        covariance = covariance - 2.0 * np.linalg.eigvalsh(covariance).max() * np.eye(n)
    elif kind == "asymmetric":
        covariance[0, 1] += 1e-3 * abs(covariance[0, 1]) + 1e-3
    elif kind == "nan_mean":
        mean[rng.integers(n)] = np.nan
    elif kind == "inf_cov":
        covariance[0, 0] = np.inf
    elif kind == "below_floor":
        covariance = covariance * 1e-30
    elif kind in ("far", "at_edge"):
        mean[axis * rng.integers(2)] = (1e7 if kind == "at_edge" else np.nextafter(1e7, 2e7)) * rng.choice([-1, 1])
    elif kind in ("fast", "at_speed"):                 # hypot(600, 800) is 1000 exactly
        north = 800.0 if kind == "at_speed" else np.nextafter(800.0, 1e4)
        mean[1], mean[axis + 1] = (600.0 * rng.choice([-1, 1]), north * rng.choice([-1, 1]))[::rng.choice([-1, 1])]
    elif kind == "float32":
        mean = mean.astype(np.float32)
    elif kind == "fortran":
        covariance = np.asfortranarray(covariance + 0.0 * np.arange(n)[None, :])
    elif kind == "strided":
        mean = np.repeat(mean, 2)[::2]
    elif kind == "shape":
        mean = mean[:-1]
    elif kind == "list":
        mean = mean.tolist()
    elif kind == "int_stamp":
        stamp = 3
    elif kind == "nan_stamp":
        stamp = math.nan
    elif kind == "numpy_stamp":
        stamp = np.float64(3.0)
    elif kind == "read_only":
        mean.flags.writeable = covariance.flags.writeable = False
    return TargetEstimate(stamp, mean, covariance)


KINDS = ["valid", "negative", "asymmetric", "nan_mean", "inf_cov", "below_floor", "far", "at_edge", "fast",
         "at_speed", "float32", "fortran", "strided", "shape", "list", "int_stamp", "nan_stamp", "numpy_stamp",
         "read_only"]


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2 ** 32 - 1), st.lists(st.sampled_from(KINDS), max_size=12), st.sampled_from(["", "singer"]))
def test_a_neighbours_estimate_checks_in_one_compiled_pass_give_the_python_checks(seed, kinds, model):
    """UavAgent._estimate_checks (estimate_checks: validity, variance floor, the bounds of
    wire.beyond_any_vehicle, at and just beyond them) answers as _estimate_check does for each, and
    leaves to it only what it cannot take (not C-ordered float64 arrays, a stamp not a float)."""
    from conftest import CONFIG
    from uav_tracking.sim.engine import build_agents
    from uav_tracking.sim.scenario import load_scenario

    agent = build_agents(load_scenario(CONFIG / "paper_2uav.yaml", None,
                                       ("estimator.model=singer",) if model else ()))[0]
    n, axis = agent.settings.estimator.model.dim, agent.settings.estimator.model.axis_size
    rng = np.random.default_rng(seed)
    estimates = [_hostile_estimate(rng, kind, n, axis) for kind in kinds]
    with np.errstate(all="ignore"):
        expected = [agent._estimate_check(e, n) for e in estimates]
        got = agent._estimate_checks(estimates, n)
        codes = compiled.estimation.estimate_checks(estimates, n, agent._variance_floor.compiled, axis,
                                                    1e7, 1000.0)
    assert got == expected
    python_only = {"float32", "fortran", "strided", "list", "int_stamp"}
    assert [code is None for code in codes] == [kind in python_only for kind in kinds]
    meaning = {"negative": 1, "asymmetric": 1, "nan_mean": 1, "inf_cov": 1, "below_floor": 1, "shape": 1,
               "nan_stamp": 1, "far": 2, "fast": 2, "valid": 0, "at_edge": 0, "at_speed": 0, "numpy_stamp": 0,
               "read_only": 0}
    assert [code for code, kind in zip(got, kinds) if kind in meaning] == [meaning[k] for k in kinds if k in meaning]


@settings(max_examples=150, deadline=None)
@given(problems, st.integers(1, 8))
def test_gate_distances_give_numpys_numbers(problem, count):
    seed, _, exponent = problem
    rng = np.random.default_rng(seed)
    innovations = 10.0 ** exponent * rng.standard_normal((count, 2))
    s = random_covariance(rng, 2, 10.0 ** exponent)
    got = tracking.mahalanobis_squared(innovations, s)
    with numpy_only():
        expected = tracking.mahalanobis_squared(innovations, s)
    assert same(got, expected)


def hostile_covariances(n):
    """Covariances the validity test must judge as numpy does: asymmetric at the tolerance,
    indefinite, singular, non-finite, huge."""
    rng = np.random.default_rng(n)
    base = random_covariance(rng, n, 10.0)
    out = [base]
    for factor in (0.5, 0.999, 1.0, 1.001, 2.0):           # around the symmetry tolerance
        c = base.copy()
        c[0, 1] += factor * 1e-9 * (np.abs(base).max() + np.abs(base[1, 0]))
        out.append(c)
    for value in (np.nan, np.inf, -np.inf, 1e308, -1e308, 0.0, -1.0):
        c = base.copy()
        c[1, 1] = value
        out.append(c)
    out += [np.zeros((n, n)), -base, np.ones((n, n)), np.full((n, n), 1e308), base * 1e-300]
    return out


@pytest.mark.parametrize("n", [4, 6])
def test_validity_is_numpys_on_hostile_covariances(n):
    means = [np.zeros(n), np.full(n, np.nan), np.full(n, 1e300)]
    cases = [(m, c) for m in means for c in hostile_covariances(n)]
    got = [estimation.is_valid_estimate(TargetEstimate(0.0, m, c), n) for m, c in cases]
    with numpy_only():
        expected = [estimation.is_valid_estimate(TargetEstimate(0.0, m, c), n) for m, c in cases]
    assert got == expected
    assert True in got and False in got


@pytest.mark.parametrize("n", [4, 6])
def test_non_finite_and_singular_inputs_give_numpys_numbers_or_its_error(n):
    model = ConstantVelocity() if n == 4 else Singer()
    jacobian = np.zeros((2, n))
    noise = np.zeros((2, 2))
    errors = nans = 0
    for covariance in hostile_covariances(n):
        estimate = TargetEstimate(0.0, np.arange(n, dtype=float), covariance)
        outcomes = []
        for reference in (False, True):
            with numpy_only() if reference else contextlib.nullcontext():
                with np.errstate(all="ignore"):
                    results = []
                    for call in (lambda: estimation.predicted(estimate, model, 0.5),
                                 lambda: estimation.kalman_update(estimate.mean, covariance, np.ones(2),
                                                                  jacobian + covariance[:2, :n], noise),
                                 lambda: estimation.fuse([estimate, estimate]),
                                 lambda: tracking.mahalanobis_squared(np.ones((2, 2)), covariance[:2, :2])):
                        try:
                            value = call()
                        except np.linalg.LinAlgError as error:
                            results.append(("LinAlgError", str(error)))
                            continue
                        if isinstance(value, TargetEstimate):
                            value = (value.mean, value.covariance)
                        results.append([np.asarray(v) for v in (value if isinstance(value, tuple) else (value,))])
            outcomes.append(results)
        got, expected = outcomes
        for g, e in zip(got, expected):
            if isinstance(e, tuple):
                assert g == e
            else:
                assert len(g) == len(e) and all(same(a, b) for a, b in zip(g, e))
        errors += sum(isinstance(e, tuple) for e in expected)
        nans += sum(np.isnan(a).any() for e in expected if not isinstance(e, tuple) for a in e)
    assert errors and nans            # both kinds of outcome were compared


def test_inputs_the_compiled_code_does_not_take_run_the_numpy_code():
    """Fortran order, other dtypes, a state larger than the buffers: the numpy code runs."""
    rng = np.random.default_rng(3)
    big = 2 * compiled.estimation.MAX_STATE
    cases = [np.asfortranarray(random_covariance(rng, 4, 3.0)), random_covariance(rng, 4, 3.0).astype(np.float32),
             np.eye(4, dtype=int) * 7]
    for covariance in cases:
        estimate = TargetEstimate(0.0, np.ones(4), covariance)
        got = estimation.predicted(estimate, ConstantVelocity(), 1.0)
        with numpy_only():
            expected = estimation.predicted(estimate, ConstantVelocity(), 1.0)
        assert same(got.mean, expected.mean) and same(got.covariance, expected.covariance)
    covariance = random_covariance(rng, big, 1.0)
    estimate = TargetEstimate(0.0, np.ones(big), covariance)
    assert estimation.is_valid_estimate(estimate, big)
    fused = estimation.fuse([estimate, estimate])
    with numpy_only():
        assert same(fused.covariance, estimation.fuse([estimate, estimate]).covariance)
    with pytest.raises(ValueError):
        compiled.estimation.fuse(np.ones((2, big)), np.stack([covariance, covariance]))
    assert math.isfinite(float(fused.mean[0]))


def _track_problem(problem, on_the_target):
    """(rng, n, model, mean, covariance, UAV position) of a random track: the UAV on the
    estimate's position (zero range) or about a kilometre from it."""
    seed, n, exponent = problem
    rng = np.random.default_rng(seed)
    model = ConstantVelocity() if n == 4 else Singer()
    mean = 10.0 ** exponent * rng.standard_normal(n)
    covariance = random_covariance(rng, n, 10.0 ** (exponent / 2))
    position = mean[[0, n // 2]].copy() if on_the_target else mean[[0, n // 2]] + 1e3 * rng.standard_normal(2)
    return rng, n, model, mean, covariance, position


@settings(max_examples=150, deadline=None)
@given(problems, st.integers(0, 6), st.booleans())
def test_the_gate_and_the_ekf_update_give_numpys_numbers(problem, count, on_the_target):
    """Tracker._gate (H, S, wrapped innovations, d^2, the gated ones) and TargetEkf.update, a UAV
    on the estimate's position (zero range) included."""
    from uav_tracking.core.estimation import TargetEkf
    from uav_tracking.core.radar import RadarNoise

    rng, n, model, mean, covariance, position = _track_problem(problem, on_the_target)
    detections = np.column_stack([rng.uniform(1.0, 5e3, count), rng.uniform(-7.0, 7.0, count)])
    noise = RadarNoise(rng.uniform(1.0, 100.0), rng.uniform(1e-3, 0.1))

    def run():
        ekf = TargetEkf(model, noise)
        ekf.estimate = TargetEstimate(1.0, mean.copy(), covariance.copy())
        tracker = tracking.Tracker(lambda: ekf, tracking.TrackerSettings(gate_probability=0.9))
        with np.errstate(all="ignore"):
            gated = tracker._gate(ekf, 1.5, detections, list(range(count)), position)
            try:
                updated = ekf.update(detections[0] if count else np.array([100.0, 0.5]), position)
                updated = (updated.mean, updated.covariance)
            except np.linalg.LinAlgError as error:
                updated = str(error)
        return gated, updated

    got = run()
    with numpy_only():
        expected = run()
    assert got[0][0] == expected[0][0]                           # the gated indices
    assert all(same(a, b) for a, b in zip(got[0][1:], expected[0][1:]))
    if isinstance(expected[1], str):
        assert got[1] == expected[1]
    else:
        assert same(got[1][0], expected[1][0]) and same(got[1][1], expected[1][1])


@settings(max_examples=150, deadline=None)
@given(problems, st.lists(st.tuples(st.sampled_from([0.0, 0.5, 1.0, 2.5, -0.25]), st.integers(0, 4)), min_size=1,
                          max_size=6),
       st.sampled_from(["nearest", "pda"]), st.sampled_from([0.0, 1e-6]), st.sampled_from([0.9, 0.999999, 1.0]),
       st.booleans(), st.booleans())
def test_a_confirmed_tracks_scans_in_one_compiled_call_give_numpys_numbers(problem, scans, association, clutter,
                                                                          gate_probability, on_the_target,
                                                                          tentative):
    """Tracker._update_confirmed through nearest_update (predict, gate, update in one call): the
    estimates, gated and used detections and counts of the numpy tracker, scan after scan, with
    scans at the track's own stamp (no prediction), without detections, with none gated, several
    gated, no gate at all, and the UAV on the estimate's position (and one before the track's
    stamp, which the tracker's own order never hands it)."""
    from uav_tracking.core.estimation import TargetEkf
    from uav_tracking.core.radar import RadarNoise

    rng, n, model, mean, covariance, position = _track_problem(problem, on_the_target)
    noise = RadarNoise(rng.uniform(1.0, 100.0), rng.uniform(1e-3, 0.1))
    # Each scan's detections: near the estimate's own range and bearing (some gated) or anywhere.
    dx, dy = mean[0] - position[0], mean[n // 2] - position[1]
    batches = [np.column_stack([np.abs(math.hypot(dx, dy) + rng.normal(0.0, 3.0 * noise.sigma_range, count)) + 1.0,
                                math.atan2(dy, dx) + rng.normal(0.0, 3.0 * noise.sigma_bearing, count)])
               if rng.random() < 0.7 else np.column_stack([rng.uniform(1.0, 5e3, count), rng.uniform(-7.0, 7.0, count)])
               for _, count in scans]
    for detections in batches:
        if len(detections) >= 2 and rng.random() < 0.5:
            detections[-1] = detections[0]            # equal d^2: the first of them is the one used
    settings_ = tracking.TrackerSettings(gate_probability=gate_probability, association=association,
                                         clutter_density=clutter, max_misses=100)

    def run():
        ekf = TargetEkf(model, noise)
        ekf.estimate = TargetEstimate(1.0, mean.copy(), covariance.copy(), tentative)   # (flag: kept or dropped)
        tracker = tracking.Tracker(lambda: ekf, settings_)
        tracker.track, out, stamp = ekf, [], 1.0
        with np.errstate(all="ignore"):
            for (step, _), detections in zip(scans, batches):
                stamp += step
                try:
                    unused = tracker._update_confirmed(stamp, detections, position)
                except np.linalg.LinAlgError as error:
                    out.append(str(error))
                    break
                estimate = ekf.estimate
                out.append((unused, tracker.last_used, tracker.counts.gated, tracker.counts.updates,
                            tracker.consecutive_misses, estimate.stamp, estimate.tentative, estimate.mean,
                            estimate.covariance))
        return out

    calls = []
    held = tracking._compiled_nearest_update
    tracking._compiled_nearest_update = lambda *args: calls.append(1) or held(*args)
    try:
        got = run()
    finally:
        tracking._compiled_nearest_update = held
    with numpy_only():
        expected = run()
    # The compiled step ran for each scan it applies to, and only for those.
    assert len(calls) == sum(association == "nearest" or clutter == 0.0 and count <= 1
                             for _, count in scans[:len(got)])
    assert len(got) == len(expected)
    for g, e in zip(got, expected):
        if isinstance(e, str):
            assert g == e
            continue
        assert g[:7] == e[:7]
        assert same(g[7], e[7]) and same(g[8], e[8])


def test_nearest_update_refuses_what_it_cannot_take_and_changes_nothing():
    """A shape it does not take raises NOT_COMPILED (the tracker then runs the numpy code)."""
    update = compiled.estimation.nearest_update
    mean, covariance, transition = np.zeros(4), np.eye(4), np.eye(4)
    good = dict(mean=mean, covariance=covariance, transition=transition, process_noise=np.eye(4), x_index=0,
                y_index=2, uav_position=np.array([100.0, 0.0]), detections=np.array([[100.0, 3.0]]),
                noise_covariance=np.eye(2), gamma=10.0)
    assert update(**good)[3] in (-1, 0)
    for key, value in (("transition", np.eye(3)), ("process_noise", None), ("x_index", 4),
                       ("detections", np.zeros((2, 3))), ("noise_covariance", np.eye(3)),
                       ("detections", np.zeros((4, 2))[::2]), ("mean", np.zeros(4, dtype=np.float32))):
        with pytest.raises(compiled.NOT_COMPILED):
            update(**{**good, key: value})
    assert np.array_equal(mean, np.zeros(4)) and np.array_equal(covariance, np.eye(4))


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2 ** 32 - 1), st.integers(0, 6),
       st.one_of(st.floats(-20.0, 20.0), st.sampled_from([0.0, -0.0, math.pi, -math.pi, np.nan, np.inf])))
def test_turning_bearings_gives_numpys_numbers(seed, count, angle):
    """radar.world_to_body / body_to_world (the bearing wrap in C where numpy's trigonometry is
    libm's) against the numpy code."""
    from uav_tracking.core import radar

    rng = np.random.default_rng(seed)
    detections = np.column_stack([rng.uniform(0.0, 5e3, count), rng.uniform(-10.0, 10.0, count)])
    if count:
        detections[0, 1] = rng.choice([np.nan, np.inf, math.pi, -math.pi, 0.0])
    held = compiled.turned_kernel
    with np.errstate(all="ignore"):
        got = [radar.world_to_body(detections, angle), radar.body_to_world(detections.tolist(), angle)]
        try:
            compiled.turned_kernel = None
            expected = [radar.world_to_body(detections, angle), radar.body_to_world(detections.tolist(), angle)]
        finally:
            compiled.turned_kernel = held
    assert held is not None
    assert all(same(g, e) for g, e in zip(got, expected))


@pytest.mark.parametrize("name, sets", [("paper_3uav.yaml", ()), ("imperfect_radar_2uav.yaml", ()),
                                        ("paper_2uav.yaml", ("estimator.model=singer",))])
def test_a_mission_with_the_estimators_compiled_code_is_the_numpy_missions_bit_for_bit(name, sets):
    """Every compiled estimator call in its place (the tracker's one-call scan, the neighbour
    estimate checks, the fusion's one call) gives a mission the numpy code's numbers."""
    from conftest import CONFIG
    from uav_tracking.sim.engine import simulate
    from uav_tracking.sim.scenario import load_scenario

    scenario = load_scenario(CONFIG / name, None, sets).with_overrides(duration=120.0)
    got = simulate(scenario)
    with numpy_only():
        expected = simulate(scenario)
    for field in ("states", "commands", "estimates", "local_estimates", "local_covariances", "fused_covariances",
                  "iterations"):
        assert same(getattr(got, field), getattr(expected, field)), field
    assert got.tracking == expected.tracking and got.rejected_measurements == expected.rejected_measurements

