# Two commands do all the set-up: `make demo` runs the 16-robot case study as 17 processes
# (a world and 16 agents over Zenoh on loopback), `make test`
# runs the tests. Both start from a bare python3 and build .venv on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint test-ci test-containers test-all test-slow bench clean

# swarm warm compiles the kernels into numba's cache once, here: otherwise the first run
# after an install compiles them at its start-up (docs/bench.md has the figures).
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,viz,analysis]'
	$(BIN)/swarm warm
	touch $(STAMP)

# Exit status 4 is a run that held on a design that is not certified, as the case study's
# is (its first line says why): the demo ran.
demo: $(STAMP)
	$(BIN)/swarm up scenarios/paper16.toml || [ $$? -eq 4 ]

bench: $(STAMP)
	$(BIN)/swarm bench scenarios/paper16.toml

test: $(STAMP)
	$(BIN)/python -m pytest -q

# The static checks, configured in pyproject.toml: ruff (style, bugs) and mypy (types).
lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy

# The longer property tests (generated scenarios run to the horizon); .ci/run runs them.
# The ci tests in containers are the container tier's (.ci/containers runs them).
test-ci: $(STAMP)
	$(BIN)/python -m pytest -q -m "ci and not containers"

# docker-compose.yml and the secure stack in podman (Debian's), on a base image made with
# debootstrap, swarm compose's file of the 64-robot grid in podman, and docker-compose.yml
# under Docker (Debian's docker.io and docker-compose): as root on Debian 12. .ci/run runs it.
test-containers: $(STAMP)
	.ci/containers

# Everything CI runs after make test: the static checks, the ci tier and the containers.
test-all: lint test-ci test-containers

# The 200-scenario sweep in both modes and the case study over 50 seeds: under an hour
# on 2 cores (about 30 min lockstep, 15 min continuous, 3 min the seeds).
test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis
