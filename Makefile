# Thin wrappers. Every target depends on the virtual environment, which
# `make install` builds from nothing (pinned by requirements.lock).
PYTHON_BOOT ?= python3
VENV        := .venv
PY          := $(VENV)/bin/python
STAMP       := $(VENV)/.installed

EXPERIMENT ?= default
WORKDIR    ?= workdirs/$(EXPERIMENT)
ARGS       ?=
CHECKPOINT ?=
SUITE      ?= corl2017
SWEEP      ?= paper_tables
PYTEST_ARGS ?=

.PHONY: install train eval test test-fast lint bench data collect sim-pictures explain sweep report clean

install: $(STAMP)

$(STAMP): pyproject.toml requirements.lock
	test -x $(PY) || $(PYTHON_BOOT) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip==26.1
	$(PY) -m pip install --quiet -c requirements.lock -e '.[dev]'
	touch $(STAMP)

train: $(STAMP)
	$(PY) -m jaxdrive.main --mode=train --config=experiments/$(EXPERIMENT).py --workdir=$(WORKDIR) $(ARGS)

eval: $(STAMP)
	$(PY) -m jaxdrive.main --mode=eval --workdir=$(WORKDIR) --suite=$(SUITE) $(if $(CHECKPOINT),--checkpoint=$(CHECKPOINT)) $(ARGS)

test: $(STAMP)
	$(PY) -m pytest $(PYTEST_ARGS)

test-fast: $(STAMP)
	$(PY) -m pytest -m 'not slow' $(PYTEST_ARGS)

lint: $(STAMP)
	$(VENV)/bin/ruff check jaxdrive experiments data_pipelines tests benchmarks

bench: $(STAMP)
	$(PY) -m benchmarks.run $(ARGS)

clean:
	rm -rf workdirs benchmarks/results/*.json
