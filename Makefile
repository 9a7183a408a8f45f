# uav_tracking: every target builds its own pinned virtual environment first.
PYTHON ?= python3.11
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: venv test lint demo bench clean

venv: $(STAMP)

# The editable install also compiles the planner kernel and the estimator's arithmetic (Cython) in
# place: rebuilt when they change.
$(STAMP): requirements.txt constraints.txt setup.py uav_tracking/core/_kernel.pyx uav_tracking/core/_estimation.pyx
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -r requirements.txt -c constraints.txt
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e .
	touch $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest -q test

# Pyflakes rules only (ruff.toml); test/test_lint.py runs the same check.
lint: $(STAMP)
	$(BIN)/ruff check uav_tracking

DEMO := bags/demo_$(shell date +%Y%m%d-%H%M%S)

# The full ROS graph on the paper scenario (2 UAVs, 1000 s), lockstep, its nodes in one process (system's default).
demo: $(STAMP)
	$(BIN)/uav-tracking system --config config/paper_2uav.yaml --seed 1 --bag $(DEMO) \
	    --json $(DEMO).metrics.json --trace $(DEMO).trace.csv --plots $(DEMO).plots
	@echo "metrics: $(DEMO).metrics.json  trace: $(DEMO).trace.csv  figures: $(DEMO).plots/"

# The planner beside its references, then the ROS graph's CPU per UAV-step and the team sizes.
bench: $(STAMP)
	$(BIN)/uav-tracking bench --json bags/bench.json
	$(BIN)/uav-tracking bench --ros --team-sizes 2,5,10,20,50 --json bags/bench_system.json

clean:
	rm -rf $(VENV) build install log *.egg-info uav_tracking/core/_kernel.c uav_tracking/core/_kernel.*.so \
		uav_tracking/core/_estimation.c uav_tracking/core/_estimation.*.so
