# Two commands do all set-up on a fresh machine:
#   make demo   -> creates .venv, runs pipelines/demo.yaml (SUMO data -> members -> teachers -> student -> table)
#   make test   -> creates .venv, installs Chromium where absent, runs lint, type checks and
#                  the test suite
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint venv clean bench browser

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[dev,cluster]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/teachers pipeline run pipelines/demo.yaml

lint: $(STAMP)
	$(BIN)/ruff check teachers tests bench examples
	$(BIN)/mypy

# tests/report opens the report in headless Chromium: installed (Debian's package) where absent.
browser:
	./.ci/install-browser

# The suite runs on TEST_WORKERS pytest-xdist workers (2: the CI machine's cores; most tests
# run one single-threaded CLI process at a time, so one worker leaves a core idle).
TEST_WORKERS ?= 2

test: lint browser
	$(BIN)/pytest -n $(TEST_WORKERS)

bench: $(STAMP)
	for f in bench/bench_*.py; do $(BIN)/python $$f || exit 1; done

clean:
	rm -rf $(VENV) runs
