# The two commands of the README:  make demo  and  make test.
# Both create .venv from requirements.txt if it is missing (plain pip, no ROS install needed).
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# DDS stays on this host; each make invocation picks its own domain.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_DOMAIN_ID ?= 42
export MPLBACKEND := Agg

.PHONY: venv demo offline test bench soak clean

venv: $(STAMP)

$(STAMP): requirements.txt setup.py
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -r requirements.txt
	$(BIN)/python -m pip install --quiet --no-deps -e .
	touch $(STAMP)

# The planar circle (27) through the four ROS nodes in real time (60 s), recorded as
# bags/<run>/, then the bag analysed into out/<run>/ (metrics.json, summary.md, figures).
demo: $(STAMP)
	@run=demo_$$(date +%Y%m%d_%H%M%S); \
	$(BIN)/soft-arm-launch planar_circle --duration 60 --run-name $$run && \
	$(BIN)/soft-arm-analyze bags/$$run --out out/$$run && \
	echo "figures and metrics: out/$$run"

# The same experiment offline (no ROS), with the paper-style figures in out/planar_circle.
offline: $(STAMP)
	$(BIN)/soft-arm-experiment planar_circle --out out/planar_circle

test: $(STAMP)
	$(BIN)/python -m pytest -q -n auto --dist loadgroup test

bench: $(STAMP)
	$(BIN)/soft-arm-benchmark --accuracy --tables
	$(BIN)/soft-arm-bench-stack
	$(BIN)/python -m pytest -q -m timing test

# 10 minutes of the stack in real time: RSS per node, losses, the simulator's counters,
# the analysis's wall time and peak memory (SOAK_S=120 for a shorter run).
SOAK_S ?= 600
soak: $(STAMP)
	$(BIN)/python -m soft_arm_control.benchmarks.soak --duration $(SOAK_S)

clean:
	rm -rf out build *.egg-info
