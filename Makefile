# The two README commands: `make demo` and `make test`. Both create .venv when it is missing.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python

.PHONY: test check bench demo lint clean

$(VENV)/.installed-dev: pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	touch $@

$(VENV)/.installed-bench: $(VENV)/.installed-dev
	# torch first, pinned to the CPU wheel on disk: a plain `torch` would pull a CUDA build of several GB.
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[bench]'
	touch $@

# The whole suite; the 15 slowest tests are listed at the end (it has a ~25-minute budget in CI). Its test files
# run in TEST_WORKERS processes (pytest-xdist), each file whole in one of them (its module fixtures built once):
# most tests are one busy core (an XLA compile, a subprocess starting), so two workers fill a 2-core machine.
TEST_WORKERS ?= 2
test: $(VENV)/.installed-dev
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile --durations=15

# The edit loop's subset: every test but those that run whole sweeps, pipelines, clusters or many processes
# (minutes each); make test runs them all.
HEAVY := test_sweep test_pipeline test_two_nodes test_many_writers test_tracking_contention test_explore_platform \
         test_represent_platform test_represent_wall test_gpu_check
check: $(VENV)/.installed-dev
	$(PY) -m pytest -q -x -n $(TEST_WORKERS) --dist loadfile $(foreach t,$(HEAVY),--ignore=tests/$(t).py)

bench: $(VENV)/.installed-bench
	$(PY) benchmarks/tqc_throughput.py
	$(PY) benchmarks/dataset_io.py

# A fresh sweep name each time, so `make demo` can be run again into the same ./gcpi-runs ledger.
demo: $(VENV)/.installed-dev
	$(VENV)/bin/gcpi sweep sweeps/demo.yaml --set name=demo-$$(date +%Y%m%d-%H%M%S)

lint: $(VENV)/.installed-dev
	$(PY) -m ruff check gcpi tests benchmarks

clean:
	rm -rf $(VENV) .pytest_cache
