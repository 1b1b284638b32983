# The two commands a new machine needs: `make demo` and `make test`.
# Both create .venv and install the project (and, for the vcan suite, the VM packages).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test test-host test-vcan test-faults lint bench venv clean mutation soak experiments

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
	bash scripts/install_host_packages.sh && HIL_REQUIRE_SYSTEMD=1 HIL_REQUIRE_PYPI=1 $(VENV)/bin/pytest tests --ignore=tests/vcan -q

test-vcan: $(STAMP)
	bash scripts/vcan_suite.sh

# The fault-injection suite on vcan (docs/faults.md) alone, with its FAULT-ROW lines (`make test`
# runs it with the rest of tests/vcan in one VM; HIL_VCAN_FAULTS=0 leaves it out there).
test-faults: $(STAMP)
	bash scripts/vcan_suite.sh -v -s tests/vcan/test_faults_vcan.py

test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(MAKE) --no-print-directory test-host
	$(MAKE) --no-print-directory test-vcan

# Every benchmark (bench/run_all.py, budget 15 min): the tables print, and the generated part
# of docs/benchmarks.md is rewritten with the date, the machine and the load average.
bench: $(STAMP)
	$(PY) -m bench.run_all

# Mutation testing (docs/testing.md), not part of `make test`: mutmut from the `mutation` extra,
# each module against its own tests on a copy of the tree outside the checkout; the table goes
# to .mutation/report.md, the survivors' diffs to .mutation/survivors.md. GROUPS=protocol cycle
# runs some groups only (`$(PY) scripts/mutation.py --list`).
MUTATION_STAMP := $(VENV)/.mutation-installed

$(MUTATION_STAMP): $(STAMP) pyproject.toml
	$(PY) -m pip install --quiet -e '.[test,mutation]'
	touch $(MUTATION_STAMP)

mutation: $(MUTATION_STAMP)
	$(PY) scripts/mutation.py $(GROUPS)

# A soak (a benchmark, not part of `make test`, docs/benchmarks.md "Soak"): SOAK_S seconds
# (an hour) of `hil sim --wall-clock` at 1 kHz through `hil ctl`, the log read back for lost
# records, faults, the RSS slope, timing per 5-minute window and the seq wrap
# (scripts/soak.py; SOAK_CONFIG, SOAK_JSON=--json); then the fuzz tests with the long
# profile (10 000 examples per input where a test is cheap enough, 50x its CI count else).
SOAK_S ?= 3600
SOAK_CONFIG ?= scripts/soak.yaml
SOAK_JSON ?=
soak: $(STAMP)
	$(PY) scripts/soak.py --seconds $(SOAK_S) --config $(SOAK_CONFIG) $(SOAK_JSON)
	HYPOTHESIS_PROFILE=long nice -n 10 $(PY) -m pytest -q -p no:cacheprovider --timeout 14400 \
		tests/test_fuzz_config.py tests/test_fuzz_frames.py tests/test_fuzz_mcap.py \
		tests/test_fuzz_mcap_commands.py tests/test_ctl_fuzz.py

# Both papers' experiments (not part of `make test`): every run through `hil sim` (lockstep),
# the MCAPs under logs/experiments/, the figures in docs/figures/reproduction/, one summary
# JSON per experiment in docs/reproduction/ and docs/reproduction.md regenerated from them.
# JOBS worker processes (default 2).
JOBS ?= 2
experiments: $(STAMP)
	$(PY) scripts/experiments.py --jobs $(JOBS)

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .vcan-reports
