# rovctl: set-up and everyday targets. Every target creates the virtual environment on first use
# and is quick on a second run (the install step is skipped while pyproject.toml is unchanged).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-test
BENCH_STAMP := $(VENV)/.installed-bench
OUT    ?= results
# pytest workers (pytest-xdist): one per core; JOBS=0 runs the suite in one process. Work stealing: each worker
# runs a contiguous half of the tests (a module's fixtures built once) and takes the other's last pending tests
# when it runs out, which evens out the uneven durations (seconds to minutes)
JOBS   ?= $(shell nproc 2>/dev/null || echo 2)

.PHONY: all test survey bench clean venv

all: test

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[test,pandas]'
	touch $@

$(BENCH_STAMP): pyproject.toml $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[test,pandas,bench]'
	touch $@

venv: $(STAMP)

test: $(STAMP)
	MPLBACKEND=Agg $(BIN)/python -m pytest -q -n $(JOBS) --dist worksteal

survey: $(STAMP)
	MPLBACKEND=Agg $(BIN)/rovctl survey --out $(OUT)/survey

bench: $(BENCH_STAMP)
	MPLBACKEND=Agg $(BIN)/python benchmarks/run.py --out bench-results

clean:
	rm -rf $(VENV) results bench-results .pytest_cache
