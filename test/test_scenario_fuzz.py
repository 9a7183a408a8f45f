"""Fuzzing every scenario key (issue 11): config/paper_2uav.yaml with one key, nested or per-UAV,
replaced by a value of random type and magnitude. `simulate --duration 20` must exit 0 or 2 (one
line on stderr), never a traceback, never take more than 30 s. The bulk runs in-process through
cli.main (the same code path, much faster); a few examples run as real processes."""
from __future__ import annotations

import contextlib
import copy
import io
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from hypothesis import HealthCheck, given, settings, strategies as st
import yaml

from uav_tracking.cli import main
from uav_tracking.sim.scenario import PER_UAV_KEYS, SCHEMA

from conftest import CONFIG, ROOT

PAPER = CONFIG / "paper_2uav.yaml"
BASE = yaml.safe_load(PAPER.read_text())
LIMIT_S = 30.0


def _keys(schema, prefix=""):
    for key, spec in schema.items():
        yield prefix + key                       # a whole section replaced, too
        if isinstance(spec, dict):
            yield from _keys(spec, f"{prefix}{key}.")


KEYS = sorted(set(_keys(SCHEMA)) | {f"uav{i}" for i in (1, 2)}
              | {f"uav{i}.{key}" for i in (1, 2) for key in PER_UAV_KEYS}
              | {"uav1.initial_state.0", "uav2.initial_state.3", "target.initial_position.1", "uav_ids.1",
                 "faults.lost_uavs.0", "faults.loss_times.0"})

FLOATS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e308, -1e308, 5e-324, 1e-300, 1e-10, 0.5, 1.0, 2.0, 5.0, 1e6, 1e9,
                     math.nan, math.inf, -math.inf, 20.0, 500.0, 0.01]),
    st.floats(min_value=-1e4, max_value=1e4),
)
INTS = st.one_of(st.integers(min_value=-10, max_value=300), st.integers(min_value=-2 ** 70, max_value=2 ** 70),
                 st.sampled_from([0, 1, 2, 3, -1, 2 ** 31, 2 ** 63 - 1, 2 ** 63, 2 ** 64, 10 ** 30, 10 ** 100]))
SCALARS = st.one_of(FLOATS, INTS, st.booleans(), st.none(),
                    st.text(max_size=20), st.sampled_from(["", "mpc", "lvfg", "singer", "recorded", "auto",
                                                           "../../x", "1.0e308", "\u00e9", "nan"]))
VALUES = st.one_of(
    SCALARS,
    st.lists(SCALARS, max_size=6),
    st.lists(FLOATS, min_size=2, max_size=6),
    st.lists(INTS, min_size=1, max_size=4),
    st.dictionaries(st.text(max_size=8), SCALARS, max_size=3),
)


def variant(key: str, value) -> dict:
    document = copy.deepcopy(BASE)
    parent = document["/**"]["ros__parameters"]
    *path, last = key.split(".")
    for part in path:
        if isinstance(parent, list):
            parent = parent[int(part)]
        else:
            parent = parent.setdefault(part, {})
            if not isinstance(parent, (dict, list)):
                return document
    if isinstance(parent, list):
        parent[int(last)] = value
    else:
        parent[last] = value
    return document


def check_outcome(code: int, stderr: str, elapsed: float, key, value) -> None:
    context = f"{key} = {value!r}: exit {code}, stderr {stderr[-800:]!r}"
    assert "Traceback" not in stderr, context
    assert code in (0, 2), context
    if code == 2:
        lines = stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("uav-tracking: error: "), context
    assert elapsed < LIMIT_S, context


def run_in_process(path: Path):
    err = io.StringIO()
    started = time.monotonic()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(["simulate", "--config", str(path), "--duration", "20.0"])
    return code, err.getvalue(), time.monotonic() - started


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(key=st.sampled_from(KEYS), value=VALUES)
def test_any_value_for_any_key_exits_0_or_2(key, value):
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "fuzz.yaml"
        path.write_text(yaml.safe_dump(variant(key, value), sort_keys=False))
        code, stderr, elapsed = run_in_process(path)
    check_outcome(code, stderr, elapsed, key, value)


@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(key=st.sampled_from(KEYS), value=VALUES)
def test_as_a_process(key, value):
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "fuzz.yaml"
        path.write_text(yaml.safe_dump(variant(key, value), sort_keys=False))
        started = time.monotonic()
        result = subprocess.run([sys.executable, "-m", "uav_tracking.cli", "simulate", "--config", str(path),
                                 "--duration", "20.0"], capture_output=True, text=True, cwd=ROOT,
                                timeout=LIMIT_S + 30.0)
    check_outcome(result.returncode, result.stderr, time.monotonic() - started, key, value)


def test_every_key_is_fuzzed():
    """Every key of the schema (and every per-UAV key) is among the candidates."""
    assert {"planner.horizon", "uav.sigma_range", "uav2.max_speed_change", "faults.lost_uavs", "name",
            "uav_ids", "target.trajectory_file", "estimator.initial_covariance_diagonal"} <= set(KEYS)
