# The two commands of the README: `make pipeline` and `make test`. Both create .venv on first use.
SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp

export PATH := $(CURDIR)/$(VENV)/bin:$(PATH)
export PREFECT_HOME ?= $(CURDIR)/.prefect
export PREFECT_SERVER_ANALYTICS_ENABLED := false
export DVC_NO_ANALYTICS := 1
export JSBSIM_DEBUG := 0

.PHONY: install pipeline test lint bench clean

# torch first, so the local CPU wheel is taken; then everything else pinned by requirements.lock.
$(STAMP): pyproject.toml requirements.lock
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check torch==2.13.0
	$(PY) -m pip install --quiet --disable-pip-version-check -c requirements.lock -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

pipeline: install
	dvc pull --quiet datasets.dvc
	dvc repro

test: install
	dvc pull --quiet datasets.dvc
	$(PY) -m pytest -q

lint: install
	$(VENV)/bin/ruff check pilotcore flows tests
	$(VENV)/bin/mypy pilotcore flows

bench: install
	pilot bench sim

clean:
	rm -rf $(VENV) .prefect
