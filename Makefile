# The two commands of the README: `make demo` (main job) and `make test` (tests + lint).
# Both create the virtual environment .venv on first use (Python 3.11, PyPI only).

PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export ROS_DOMAIN_ID ?= 37
export PYTHONHASHSEED = 0

.PHONY: venv demo test lint format bench clean

$(STAMP): requirements.txt requirements-dev.txt setup.py
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet -r requirements-dev.txt
	$(PY) -m pip install --quiet --no-deps -e .
	touch $(STAMP)

venv: $(STAMP)

## Main job: the closed-loop ROS 2 stack on the default scenario with the shipped weights.
demo: $(STAMP)
	$(VENV)/bin/intent-decision stack --config config/demo.yaml

## Tests: lint + format check + the whole pytest suite (what CI runs), in 3 workers (one
## test module per worker at a time; each DDS module has its own ROS_DOMAIN_ID).
test: $(STAMP) lint
	$(PY) -m pytest -q -n 3 --dist loadfile test

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: $(STAMP)
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

## Benchmarks quoted in the README (run on a quiet machine); outputs in results/bench/.
bench: $(STAMP)
	scripts/run_benches.sh

clean:
	rm -rf build install log .pytest_cache .ruff_cache
