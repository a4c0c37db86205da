# The two set-up commands of the README: `make run` (the main job) and `make test`.
# Each creates or updates the local virtual environment first.
PYTHON ?= python3
VENV ?= .venv
# installed before the package so that no multi-GB CUDA build is pulled on a CPU machine
TORCH ?= torch==2.13.0
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install run quick evaluate test bench clean

install: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet "$(TORCH)"
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	touch $@

# the main job: train GITSR on the default scenario at paper scale (3000 episodes), W&B offline in runs/
run: $(STAMP)
	$(BIN)/gitsr fit --config gitsr

# a few minutes of GITSR training that shows learning
quick: $(STAMP)
	$(BIN)/gitsr fit --config quick

# the reference policies every learned one is compared with
evaluate: $(STAMP)
	$(BIN)/gitsr evaluate --policy random --episodes 20 --seed 0 --output runs/eval-random.json
	$(BIN)/gitsr evaluate --policy sumo --episodes 20 --seed 0 --output runs/eval-sumo.json
	$(BIN)/gitsr evaluate --policy keep --episodes 20 --seed 0 --output runs/eval-keep.json

# lint, type-check, then the tests (CI runs this)
test: $(STAMP)
	$(BIN)/ruff check gitsr tests benchmarks scripts
	$(BIN)/mypy
	$(BIN)/python -m pytest -q -n 2 --dist loadgroup --durations=25

bench: $(STAMP)
	$(BIN)/python benchmarks/env_step.py
	$(BIN)/python benchmarks/graph_layers.py
	$(BIN)/python benchmarks/train_step.py
	$(BIN)/python benchmarks/training_loop.py
	$(BIN)/python benchmarks/scale.py

clean:
	rm -rf $(VENV) runs
