# Two entry points for a fresh machine: `make demo` and `make test`.
# While editing: `make check` (unit and property tests, no processes, none marked slow) and `make lint`.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
# pytest-xdist workers; each integration module stays on one worker (--dist loadfile), with its
# module-scoped swarms, namespaces and images. On this shared 2-core machine the time follows the
# outside load more than the worker count (docs/development.md): 2, one a core, is the default.
JOBS   ?= 2
# make check is pure computation: one worker per core
CHECK_JOBS ?= 2
STAMP  := $(VENV)/.installed

.PHONY: demo test check lint clean bytecode

$(STAMP): pyproject.toml tests/mcap_ts/package-lock.json
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	@# Foxglove's TypeScript MCAP reader for the tests (tests/mcap_ts), at its locked versions,
	@# where node is installed (without it, those tests skip and say so)
	if command -v npm >/dev/null 2>&1; then npm ci --prefix tests/mcap_ts --silent --no-audit --no-fund; fi
	touch $(STAMP)

# The project's own modules compiled to bytecode once, before anything runs. An editable install
# leaves them as source, and where PYTHONDONTWRITEBYTECODE is set (many CI and container images set
# it) Python never caches what it compiles: each of the interpreters one make test starts (1,350 in
# one run, 2026-12-25) compiled the same modules again (importing the world, the recorder and the robot: 0.40 s of CPU
# instead of 0.21 s; docs/development.md). Python reads these files whatever that variable says,
# and one whose source changed since is ignored and compiled in memory. Up to date: 0.4 s.
bytecode: $(STAMP)
	$(BIN)/python -m compileall -q -j 0 agents protocol world zenform tests examples

demo: $(STAMP) bytecode
	$(BIN)/zenform run scenarios/uniform_circle.toml --out runs --summary-json runs/uniform-circle.json
	$(BIN)/zenform plot runs/uniform-circle.mcap --out runs/uniform-circle-plots

test: $(STAMP) bytecode
	$(BIN)/python -m pytest -q -n $(JOBS) --dist loadfile

check: $(STAMP) bytecode
	$(BIN)/python -m pytest -q -n $(CHECK_JOBS) -m "not integration and not slow"

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy

clean:
	rm -rf $(VENV) runs build *.egg-info
