# Set-up and the two commands of the README. Every target creates the virtual
# environment first if needed: the CPU torch wheel before anything that depends
# on torch, then the package with its extras.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
OUT    ?= results

.PHONY: install test test-fast test-cluster lint docs benchmark benchmark-full reproduce analyze train clean

install: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -e '.[control,train,distributed,dev,docs]'
	touch $(STAMP)

## The tests (the README's test command; .ci/run runs it), with the 15 slowest listed; one
## pytest-xdist worker per core, at most 4 (each test limits torch to one thread).
PYTEST := $(BIN)/python -m pytest -n auto --maxprocesses 4
test: $(STAMP)
	$(PYTEST) --durations=15 -m "not cluster"

## The tests without those marked slow (subprocesses, training, anything over a second).
test-fast: $(STAMP)
	$(PYTEST) -m "not slow and not cluster"

## The benchmark on a two-node Ray cluster that the test starts on this machine (about a minute).
test-cluster: $(STAMP)
	$(BIN)/python -m pytest -m cluster

lint: $(STAMP)
	$(BIN)/ruff check .

## The documentation site into docs/_build/html, warnings as errors (.ci/run runs it).
docs: $(STAMP)
	$(BIN)/sphinx-build -W --keep-going -b html docs docs/_build/html

## The main job: LQR versus PPO versus open loop (quick set, training included).
benchmark: $(STAMP)
	$(BIN)/flutter-env benchmark --set quick --resume --workers 2 --out $(OUT)/benchmark

benchmark-full: $(STAMP)
	$(BIN)/flutter-env benchmark --set full --resume --workers 2 --out $(OUT)/benchmark-full

## Train the default PPO (configs/ppo.yml) into runs/.
train: $(STAMP)
	$(BIN)/flutter-env train --out runs/TwoPlateWing-v0-seed0

## The paper's Figs. 2 and 3 with the comparison report.
reproduce: $(STAMP)
	$(BIN)/flutter-env reproduce --out $(OUT)/reproduce

analyze: $(STAMP)
	$(BIN)/flutter-env analyze --preset fig2
	$(BIN)/flutter-env analyze --preset fig3

clean:
	rm -rf $(VENV) build docs/_build *.egg-info .pytest_cache .ruff_cache .mypy_cache
