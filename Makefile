# Two entry points for a fresh clone: `make demo` and `make test`.
# Each creates .venv/ and installs the pinned dependencies (constraints.txt) on first use.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
BENCH_STAMP := $(VENV)/.installed-bench
OUT ?= out

.PHONY: demo test bench venv clean soak

$(STAMP): pyproject.toml constraints.txt
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade "pip==26.3"
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[test,foxglove]"
	# MAVProxy, an independent client for the SITL tests: without its GUI dependencies (vtk,
	# opencv: ~650 MB), which its console-less daemon mode does not use
	$(BIN)/python -m pip install --quiet --no-deps -c constraints.txt MAVProxy pyserial fastcrc
	touch $(STAMP)

$(BENCH_STAMP): $(STAMP)
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[test,foxglove,bench]"
	touch $(BENCH_STAMP)

venv: $(STAMP)

SCENARIO ?= configs/scenarios/head_on.toml

# the service driving the SITL rover through a paper scenario (make demo SCENARIO=configs/scenarios/cross.toml)
demo: $(STAMP)
	$(BIN)/python -m rovernav.demo $(SCENARIO) --plot-dir $(OUT)/demo

test: $(STAMP)
	# one worker per CPU (pytest-xdist); a test file stays on one worker (its fixtures, its order)
	$(BIN)/python -m pytest -q -n auto --dist loadfile

bench: $(BENCH_STAMP)
	$(BIN)/python -m bench.planners
	$(BIN)/python -m bench.maps
	$(BIN)/python -m bench.coldstart
	$(BIN)/python -m bench.tracker
	$(BIN)/python -m bench.perception
	$(BIN)/python -m bench.dwa
	$(BIN)/python -m bench.core
	$(BIN)/python -m bench.sitl
	$(BIN)/python -m bench.service

soak: $(STAMP)
	$(BIN)/python -m bench.soak --sim-minutes 30 --speedup 5

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache .hypothesis
