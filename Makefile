# The two commands a new machine needs: `make demo` and `make test`.
# Both create .venv and install the project (and, for the vcan suite, the VM packages).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test test-host test-vcan lint bench venv clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/hil sim

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

test-host: $(STAMP)
	$(VENV)/bin/pytest tests --ignore=tests/vcan -q

test-vcan: $(STAMP)
	bash scripts/vcan_suite.sh

test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(MAKE) --no-print-directory test-host
	$(MAKE) --no-print-directory test-vcan

bench: $(STAMP)
	$(PY) -m bench.run_all

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .vcan-reports
