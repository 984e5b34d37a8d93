# The two Quick-start commands: `make demo` and `make test`.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
export MUJOCO_GL ?= egl

.PHONY: demo test serve faults lint format benchmarks clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --quiet --upgrade pip
	$(PY) -m pip install --quiet --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(PY) manage.py demo

test: $(STAMP)
	$(VENV)/bin/mypy
	$(PY) -m pytest -p no:cacheprovider --timeout=900 tests

# The production layout on this machine: PostgreSQL, Redis, gunicorn, a
# Celery worker per queue and beat (config/serve.py). Ctrl-C stops it.
serve: $(STAMP)
	$(PY) -m config.serve

# Labels and jobs under a web restart and killed workers (one JSON line).
faults: $(STAMP)
	$(PY) benchmarks/faults.py

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy

format: $(STAMP)
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

benchmarks: $(STAMP)
	$(PY) benchmarks/render.py
	$(PY) benchmarks/data_quality.py

clean:
	rm -rf var test-artifacts
