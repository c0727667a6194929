# opdsynth: `make demo` renders the embedded demo, `make test` runs the tests. Both set up first.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.opdsynth-installed
DEMO_OUT ?= out/demo

.PHONY: setup system demo test test-fast lint format bench clean

setup: system $(STAMP)

system:
	bash scripts/setup_system.sh

# Reinstalled only when the pinned requirements or the package metadata change.
$(STAMP): requirements.lock pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip "setuptools>=77" wheel
	$(BIN)/pip install -q -r requirements.lock
	$(BIN)/pip install -q --no-deps --no-build-isolation -e .
	touch $(STAMP)

demo: setup
	$(BIN)/opdsynth render --objects demo --out $(DEMO_OUT)

test: setup
	$(BIN)/python -m pytest -q -ra

test-fast: setup
	$(BIN)/python -m pytest -q -ra -m "not slow"

lint: setup
	$(BIN)/ruff check opdsynth cli tests benchmarks scripts
	$(BIN)/ruff format --check opdsynth cli tests benchmarks scripts

format: setup
	$(BIN)/ruff format opdsynth cli tests benchmarks scripts
	$(BIN)/ruff check --fix opdsynth cli tests benchmarks scripts

bench: setup
	$(BIN)/python benchmarks/bench_render.py
	$(BIN)/python benchmarks/bench_train.py

clean:
	rm -rf out build *.egg-info
