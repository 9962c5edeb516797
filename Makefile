# studio: `make test` sets up a fresh machine and runs the whole suite.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

CHROMIUM := /usr/bin/chromium

.PHONY: test install serve simulate chromium clean docs

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip

# torch first and exactly pinned: a looser spec pulls a multi-GB CUDA build.
$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[test,ray]'
	touch $(STAMP)

install: $(STAMP)

# The browser tests drive Debian's Chromium through Playwright (never a browser download).
chromium:
	@if [ ! -x $(CHROMIUM) ]; then \
	  if [ "$$(id -u)" = 0 ]; then \
	    echo "installing Debian's chromium for the browser tests"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; \
	  else \
	    echo "chromium is missing at $(CHROMIUM): run 'sudo apt-get install chromium' (the browser tests need it)"; \
	  fi; \
	fi

test: $(STAMP) chromium
	$(BIN)/ruff check studio tests benchmarks examples docs
	$(BIN)/ruff format --check studio tests benchmarks examples docs
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --site-dir build/site
	$(BIN)/python -m pytest -q

# The docs site (mkdocs.yml; the flag reference is generated from the parsers by docs/gen_flags.py).
docs: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --site-dir build/site

# SERVE_FLAGS and SIMULATE_FLAGS (empty by default) go after the written flags, and a later flag wins:
# `make serve SERVE_FLAGS='--port 8090 --api-port 8091'`, or a tiny `make simulate SIMULATE_FLAGS='--steps 30
# --seeds 1'` (what tests/test_newcomer.py runs).
serve: $(STAMP)
	$(BIN)/studio serve --open $(SERVE_FLAGS)

simulate: $(STAMP)
	$(BIN)/studio simulate --env pendulum --method dcoach --steps 7000 --seeds 5 --workers 2 --out runs/pendulum_dcoach $(SIMULATE_FLAGS)

clean:
	rm -rf $(VENV) build *.egg-info
