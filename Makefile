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

.PHONY: install pipeline pipeline-paper serve test lint bench clean

# torch first, so the local CPU wheel is taken; then everything else pinned by requirements.lock.
$(STAMP): pyproject.toml requirements.lock
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check torch==2.13.0
	$(PY) -m pip install --quiet --disable-pip-version-check -c requirements.lock -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

# One local Prefect server (127.0.0.1) for the whole run unless PREFECT_API_URL points at one.
pipeline: install
	dvc pull --quiet datasets.dvc
	infra/with-prefect-server dvc repro

# The paper profile (params-paper.yaml over params.yaml; see README).
pipeline-paper: install
	dvc pull --quiet datasets.dvc
	cp params.yaml .params-quick.yaml && cp params-paper.yaml params.yaml && \
	  (infra/with-prefect-server dvc repro; rc=$$?; cp .params-quick.yaml params.yaml; exit $$rc)

# Serve the deployments (retrain-scheduled, watch, readapt-on-change) against the server of PREFECT_API_URL.
serve: install
	pilot serve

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
