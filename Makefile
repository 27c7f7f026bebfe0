# One-command set-up: `make test` and `make demo` install into .venv when it is missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEMO_DIR ?= build/demo

.PHONY: install test lint format demo bench clean

install: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --upgrade pip
	$(BIN)/python -m pip install torch==2.13.0
	$(BIN)/python -m pip install -e '.[dev]'
	touch $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest -q tests

lint: $(STAMP)
	$(BIN)/ruff check src tests bench
	$(BIN)/ruff format --check src tests bench
	$(BIN)/mypy src

format: $(STAMP)
	$(BIN)/ruff format src tests bench
	$(BIN)/ruff check --fix src tests bench

demo: $(STAMP)
	bash data_samples/run_demo.sh $(DEMO_DIR)

# The quick throughput scripts at small sizes (a smoke run of bench/throughput/, a few minutes); figures for docs/
# come from the full-size runs in docs/benchmarks.md. bench.throughput.optimizer is left out: its exact (MILP)
# reference takes up to --milp-time-limit (120 s) per heatmap.
bench: $(STAMP)
	$(BIN)/python -m bench.throughput.preprocess --repeat 2
	$(BIN)/python -m bench.throughput.goals --rounds 1 --repeat 1
	$(BIN)/python -m bench.throughput.av2_read --repeat 5 --rounds 1
	$(BIN)/python -m bench.throughput.waymo_read --copies 5 --rounds 1
	$(BIN)/python -m bench.throughput.synth --scenarios 40 --per-format 10 --workers 1

clean:
	rm -rf $(VENV) build .pytest_cache .mypy_cache .ruff_cache
