# opdsynth: `make demo` renders the embedded demo, `make test` runs the tests. Both set up first.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.opdsynth-installed
DEMO_OUT ?= out/demo

.PHONY: setup system demo test test-fast lint format bench overfit clean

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
	$(BIN)/python benchmarks/bench_merge.py

# Overfit check of the trainer on a tiny rendered set (slow: about 7 minutes on 2 CPU cores).
overfit: setup
	rm -rf out/overfit && mkdir -p out/overfit/objects
	ln -sfn $(abspath ../shared/partnet_mobility_samples/20279) out/overfit/objects/20279
	ln -sfn $(abspath ../shared/partnet_mobility_samples/7236) out/overfit/objects/7236
	$(BIN)/opdsynth render --data-root out/overfit/objects --objects all --out out/overfit/data --size 128 \
		--views 2 --random-states 1 --backgrounds-per-image 1 --workers 0
	$(BIN)/python benchmarks/overfit.py out/overfit/data --steps 600 --model opdrcnn-c --input rgb

clean:
	rm -rf out build *.egg-info

# `opdsynth train --steps 20` with default options on the demo render (rendered first if missing), its output
# piped to a file: wall time (target <= 3 minutes on 2 CPU cores) and the progress lines it printed.
.PHONY: bench-train-steps bench-transfer
bench-train-steps: setup
	test -f $(DEMO_OUT)/report.json || $(BIN)/opdsynth render --objects demo --out $(DEMO_OUT)
	$(BIN)/python benchmarks/bench_train.py --demo $(DEMO_OUT) --demo-steps 20

# Transfer: OpdRcnn-O RGBD trained on the 30 real objects of ../shared, on opdsynth's own objects and on both,
# evaluated on the real objects' test split (slow: about an hour on 2 CPU cores; results in out/transfer/).
bench-transfer: setup
	$(BIN)/python benchmarks/transfer.py --out out/transfer
