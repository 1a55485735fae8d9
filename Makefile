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

.PHONY: install browser pipeline pipeline-paper pipeline-t38 pipeline-fmu seeds serve test lint bench clean docs ui

# torch first, so the local CPU wheel is taken; then everything else pinned by requirements.lock.
$(STAMP): pyproject.toml requirements.lock
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check torch==2.13.0
	$(PY) -m pip install --quiet --disable-pip-version-check -c requirements.lock -e '.[dev]'
	$(PY) -m flows.view
	touch $(STAMP)

install: $(STAMP)

# One local Prefect server (127.0.0.1) for the whole run unless PREFECT_API_URL points at one.
pipeline: install
	dvc pull --quiet datasets.dvc
	infra/with-prefect-server dvc repro

# The paper profile: params-paper.yaml as the DVC experiment paper-seed-<SEED> in a temporary workspace
# (params.yaml is never rewritten); its tables, metrics, command, machine and stage times go to
# reports/paper-profile/seed-<SEED>/. `make pipeline-paper SEED=1` runs the next seed.
SEED ?= 0
pipeline-paper: install
	dvc pull --quiet datasets.dvc
	infra/with-prefect-server pilot profile-run params-paper.yaml --seed $(SEED)

# The T-38 profile: the same pipeline with JSBSim's T-38 as the target (params-t38.yaml, its demonstrations in
# datasets/demos-t38), as a DVC experiment in a temporary workspace.
pipeline-t38: install
	dvc pull --quiet datasets.dvc
	set -f; infra/with-prefect-server dvc exp run --temp --name t38-$$(date +%Y%m%d-%H%M%S) \
	  $$(pilot profile params-t38.yaml)

# The FMU profile: the pipeline with the F-16 FMU that the fmu stage builds as the target (params-fmu.yaml, its
# demonstrations in datasets/demos-fmu), as the DVC experiment fmu-seed-<SEED>; its tables, metrics, command,
# machine and stage times go to reports/fmu-profile/seed-<SEED>/.
pipeline-fmu: install
	dvc pull --quiet datasets.dvc
	infra/with-prefect-server pilot profile-run params-fmu.yaml --seed $(SEED)

# The quick profile over SEEDS as DVC experiments seed-<n> (`dvc exp show` lists them; a seed already run on this
# commit is kept), then the aggregate: reports/seeds.md, reports/seeds.json and the README's seeds block.
# KERNELS=native also runs the first seed on this CPU's native kernels, to show what they move.
SEEDS ?= 0,1,2
seeds: install
	dvc pull --quiet datasets.dvc
	infra/with-prefect-server pilot seeds --seeds $(SEEDS) $(if $(KERNELS),--kernels $(KERNELS)) --page README.md

# Serve the deployments (retrain-scheduled, watch, readapt-on-change) against the server of PREFECT_API_URL.
serve: install
	pilot serve

# The browser tests drive the system's Chromium (Debian's package; none is downloaded); without one they skip.
browser:
	@command -v chromium >/dev/null || command -v chromium-browser >/dev/null || [ -n "$$PILOT_CHROMIUM" ] || \
	  { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null && \
	    { apt-get install -y -qq chromium >/dev/null 2>&1 || \
	      { apt-get update -qq >/dev/null 2>&1 && apt-get install -y -qq chromium >/dev/null 2>&1; }; }; } || \
	  echo "chromium: not installed (apt-get install -y chromium as root); the browser tests will be skipped"

test: install browser
	dvc pull --quiet datasets.dvc
	$(VENV)/bin/lint-imports
	$(PY) -m pytest -q

lint: install
	$(VENV)/bin/ruff check pilotcore flows tests
	$(VENV)/bin/mypy pilotcore flows

bench: install
	pilot bench sim

clean:
	rm -rf $(VENV) .prefect

# docs/cli.md from the typer app (a test keeps it equal to the app).
docs: install
	$(VENV)/bin/typer flows.cli utils docs --name pilot --output docs/cli.md

# The Prefect UI on the runs `make pipeline` recorded (its database is in $(PREFECT_HOME)): http://127.0.0.1:4200
ui: install
	PREFECT_UI_ENABLED=true prefect server start --host 127.0.0.1 --port 4200
