# Two commands on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin
STAMP   = $(VENV)/.installed
# The installed package's layout (pepper_pomdp/ with schemas/, bridge_naoqi/ and deploy/
# inside), made of links to the folders, for the checkers that read files.
VIEW    = build/view

.PHONY: demo test test-fast lint view bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(STAMP)

# e.g. make demo DEMO_FLAGS=--keep-view: the live view stays up after the scenario.
demo: $(STAMP)
	$(BIN)/pepper-pomdp demo $(DEMO_FLAGS)

view:
	rm -rf $(VIEW) && mkdir -p $(VIEW)/pepper_pomdp
	for f in service/*; do ln -s ../../../$$f $(VIEW)/pepper_pomdp/; done
	ln -s ../../../schemas $(VIEW)/pepper_pomdp/schemas
	ln -s ../../../bridge_naoqi $(VIEW)/pepper_pomdp/bridge_naoqi
	ln -s ../../../deploy $(VIEW)/pepper_pomdp/deploy

lint: $(STAMP) view
	$(BIN)/ruff check service schemas bridge_naoqi deploy tests benchmarks
	$(BIN)/ruff format --check service schemas bridge_naoqi deploy tests benchmarks
	cd $(VIEW) && PYTHONPATH=. ../../$(BIN)/lint-imports ../../pyproject.toml
	$(BIN)/mypy

# The unit tier is pure code, so it runs on every core. The other tiers run on two
# workers, a test file each at a time (--dist loadfile): most of their time is spent
# waiting on processes and the bus, and the tests of one file share its fixtures and
# timings. Measured on 2 cores: 7.5 min for both tiers, against 14 min in one process.
test-fast: $(STAMP)
	$(BIN)/python -m pytest tests/unit -q -n auto

# The unit tier's line coverage may not fall below COVERAGE (the other tiers run the code
# in child processes, which coverage does not follow here).
COVERAGE = 68

test: $(STAMP) lint
	$(BIN)/python -m pytest tests/unit -q -n auto --cov=pepper_pomdp --cov-report= --cov-fail-under=$(COVERAGE)
	$(BIN)/python -m pytest tests/integration tests/system -n 2 --dist loadfile

bench: $(STAMP)
	$(BIN)/python benchmarks/belief_update.py
	$(BIN)/python benchmarks/startup.py
	$(BIN)/python benchmarks/wildcard_routes.py
	$(BIN)/python benchmarks/turn_cpu.py
	$(BIN)/python benchmarks/put_cost.py
	$(BIN)/python benchmarks/serve_breakdown.py
	$(BIN)/python -m pepper_pomdp --log-level warning bench
	$(BIN)/python benchmarks/view_latency.py
	$(BIN)/python benchmarks/recording_overhead.py
	$(BIN)/python benchmarks/learning_accuracy.py
	$(BIN)/python benchmarks/human_pace.py

clean:
	rm -rf $(VENV) build .pytest_cache .ruff_cache .mypy_cache .hypothesis .coverage
