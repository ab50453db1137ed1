# The README's two commands: `make run` and `make test`. Each does its own set-up:
# the Python venv, the panel's npm packages and build, and (for the browser tests) Chromium.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
FE := frontend
FE_DEPS := $(FE)/node_modules/.package-lock.json
FE_DIST := $(FE)/dist/index.html
FE_SRC := $(shell find $(FE)/src -type f 2>/dev/null) $(FE)/index.html $(FE)/package.json \
          $(FE)/tsconfig.json $(FE)/vite.config.ts
CHROMIUM := /usr/bin/chromium

.PHONY: run report test fuzz lint bench types frontend chromium clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

# The panel: npm ci when the lock file changes, the build (type check included) when a source does.
$(FE_DEPS): $(FE)/package-lock.json
	cd $(FE) && npm ci --no-audit --no-fund
	touch $(FE_DEPS)

$(FE_DIST): $(FE_DEPS) $(FE_SRC)
	cd $(FE) && npm run build

frontend: $(FE_DIST)

# Debian's Chromium for the browser tests (Playwright drives it; it downloads no browser).
$(CHROMIUM):
	apt-get update && apt-get install -y --no-install-recommends chromium

chromium: $(CHROMIUM)

# Regenerate the panel's API types after a change of the server's schema (a test checks).
types: $(STAMP) $(FE_DEPS)
	$(BIN)/python -m backend.typegen
	cd $(FE) && npm run gen:api

run: $(STAMP) $(FE_DIST)
	$(BIN)/softarm run

report: $(STAMP)
	$(BIN)/softarm report --out data/report

test: $(STAMP) $(FE_DIST) $(CHROMIUM)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/lint-imports
	$(BIN)/mypy app drivers backend
	cd $(FE) && npm run lint && npm run format:check
	$(BIN)/python -m app.warm
	$(BIN)/python -m pytest -q -n 2 --dist loadfile -m "not serial"
	$(BIN)/python -m pytest -q -m serial

# The API fuzz with schemathesis' coverage phase too (every boundary value of every field, ~2 min).
fuzz: $(STAMP)
	SOFTARM_FUZZ_COVERAGE=1 $(BIN)/python -m pytest -q tests/backend/test_schemathesis.py

lint: $(STAMP) $(FE_DEPS)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/lint-imports
	$(BIN)/mypy app drivers backend
	cd $(FE) && npm run lint && npm run format:check

bench: $(STAMP)
	$(BIN)/softarm bench sim

clean:
	rm -rf $(VENV) data .pytest_cache $(FE)/node_modules $(FE)/dist test-artifacts
