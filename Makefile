# safestop: `make run` sets everything up and runs the main job; `make test` runs the suite.
# Both install from the lock files, requirements.txt and requirements-test.txt (exact versions with
# hashes, made by uv pip compile), so every machine runs the versions the suite was last run with;
# pyproject.toml keeps the ranges for library users.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip install -q --disable-pip-version-check
# The lock's resolution: every platform, the oldest Python the package supports.
LOCK := $(VENV)/bin/uv pip compile -q --universal --python-version 3.11 --generate-hashes \
	pyproject.toml requirements-build.in
TEST_EXTRAS := --extra test --extra sumo --extra gtfs --extra serve --extra rl --extra dev

.PHONY: run test test-all bench lint lock sb3 clean

$(VENV)/.base: requirements.txt pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PIP) --require-hashes -r requirements.txt
	$(PIP) --no-deps --no-build-isolation -e .
	touch $@

$(VENV)/.test: $(VENV)/.base requirements-test.txt
	$(PIP) --require-hashes -r requirements-test.txt
	touch $@

# The example agent's training extra (Stable-Baselines3, sb3-contrib, torch), from its own lock; the
# suite and the package never need it.
$(VENV)/.sb3: $(VENV)/.test requirements-sb3.txt
	$(PIP) --require-hashes -r requirements-sb3.txt
	touch $@

sb3: $(VENV)/.sb3

run: $(VENV)/.base
	$(VENV)/bin/safestop reproduce --scenario bellaire --runs 20 --horizons 4-9 --seed 0 --overwrite --out out/reproduce
	@echo "Open out/reproduce/report.html (or read out/reproduce/report.md)"

# The suite without the cases marked slow (under 10 minutes on a 2-core machine from a cold clone).
test: $(VENV)/.test
	$(PY) -m pytest -q -n auto --dist loadscope

# Every case, the slow scenario runs included.
test-all: $(VENV)/.test
	$(PY) -m pytest -q -n auto --dist loadscope --run-slow

# Refresh the lock to today's newest releases within pyproject.toml's ranges, then run the whole
# suite in a new environment built from it; a refresh that breaks a test is put back.
lock: $(VENV)/.test
	cp requirements.txt requirements.txt.old && cp requirements-test.txt requirements-test.txt.old && cp requirements-sb3.txt requirements-sb3.txt.old
	$(LOCK) $(TEST_EXTRAS) -o requirements-test.txt --upgrade
	$(LOCK) -c requirements-test.txt -o requirements.txt --upgrade  # the same versions, fewer packages
	$(LOCK) --extra sb3 -c requirements-test.txt -o requirements-sb3.txt --upgrade  # the training extra
	rm -rf .venv-lock
	if $(MAKE) test-all VENV=.venv-lock; then rm requirements*.old; \
	else mv requirements.txt.old requirements.txt; mv requirements-test.txt.old requirements-test.txt; mv requirements-sb3.txt.old requirements-sb3.txt; \
	  echo "the refreshed lock fails the suite: kept the old one"; exit 1; fi
	rm -rf .venv-lock

bench: $(VENV)/.test
	$(PY) benchmarks/bench_plant.py
	$(PY) benchmarks/bench_controller.py
	$(PY) benchmarks/bench_sweep.py
	$(PY) benchmarks/bench_sumo.py
	$(PY) benchmarks/bench_serve.py
	$(PY) benchmarks/bench_env.py

lint: $(VENV)/.test
	$(VENV)/bin/ruff check src tests benchmarks

clean:
	rm -rf out .pytest_cache
