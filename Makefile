# Quickstart: `make demo` and `make test`; both create .venv and install dm1 on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
export MUJOCO_GL ?= egl
# Tests and benchmarks pin 1 intra-op thread (two pytest workers with 2 threads each oversubscribe 2 cores,
# 10-20x slower for small nets); recipes (make demo) train on every core (--threads).
test lint bench: export OMP_NUM_THREADS ?= 1

.PHONY: setup demo toy test lint bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

# The main job at a small default: demonstrations, training, evaluation at 1 NFE, MCAP logs (runs/).
demo: $(STAMP)
	$(BIN)/python recipes/mf_disp_lift.py --quick --out runs/demo --overwrite

# Sanity check: MF+Disp, MF and ReFlow on a 2-D multimodal toy.
toy: $(STAMP)
	$(BIN)/python -m dm1.toy

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks recipes studies conftest.py
	$(BIN)/ruff format --check src tests benchmarks recipes studies conftest.py

# One pytest worker per core; a test file stays on one worker (its module fixtures are built once).
TEST_WORKERS ?= auto
test: $(STAMP) lint
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile

bench: $(STAMP)
	$(BIN)/python -m pytest benchmarks --benchmark-enable --benchmark-only -q

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .benchmarks
