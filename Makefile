# forgetrace: `make demo` runs the main job, `make test` runs every check CI runs.
# Both set up what a fresh machine lacks: system packages (apt), the virtual environment (pip).

PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test check lint typecheck unit bench system-packages clean lock

# The web app (frontend/, issue 7): installed from the lock file, built into frontend/dist,
# which the backend serves at /. Rebuilt when a source or the lock file changes.
FRONTEND_SOURCES := $(shell find frontend/src frontend/public -type f 2>/dev/null) \
	frontend/index.html frontend/package.json frontend/tsconfig.json frontend/vite.config.ts

# The Python packages at the exact versions of requirements.lock: pyproject.toml says what the
# project needs, the lock which release of each, so that every machine decodes the twin's videos
# and runs the models with the same code and a measured figure reproduces.
$(STAMP): pyproject.toml requirements.lock
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -c requirements.lock -e '.[dev,training]'
	@touch $(STAMP)

# Resolve pyproject.toml's dependencies afresh in a scratch environment and write the versions
# it got to requirements.lock (after changing a dependency, or to move to newer releases).
lock:
	rm -rf .venv-lock && $(PYTHON) -m venv .venv-lock
	.venv-lock/bin/pip install -q --upgrade pip
	.venv-lock/bin/pip install -q -e '.[dev,training]'
	{ sed -n '/^#/p' requirements.lock; .venv-lock/bin/pip freeze --exclude-editable | grep -v '^#'; } > requirements.lock.new
	mv requirements.lock.new requirements.lock
	rm -rf .venv-lock

system-packages:
	@scripts/ensure-system-packages.sh

frontend/node_modules/.package-lock.json: frontend/package-lock.json | system-packages
	cd frontend && npm ci --no-audit --no-fund

frontend/dist: frontend/node_modules/.package-lock.json $(FRONTEND_SOURCES)
	cd frontend && npm run build
	@touch frontend/dist

demo: system-packages $(STAMP) frontend/dist
	$(BIN)/forgetrace demo

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: $(STAMP)
	$(BIN)/mypy backend workers sim training bench tests

# The whole suite against a real PostgreSQL that this target starts and stops.
test: system-packages $(STAMP) frontend/dist lint typecheck
	@set -e; url=$$(scripts/postgres-test-server.sh start); \
	trap 'scripts/postgres-test-server.sh stop' EXIT; \
	FORGETRACE_TEST_PG_URL=$$url $(BIN)/pytest

bench: system-packages $(STAMP)
	@set -e; url=$$(scripts/postgres-test-server.sh start); \
	trap 'scripts/postgres-test-server.sh stop' EXIT; \
	$(BIN)/python bench/store.py --pg-url $$url

clean:
	rm -rf $(VENV) var .pytest_cache .mypy_cache .ruff_cache .hypothesis frontend/node_modules frontend/dist
