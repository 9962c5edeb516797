# studio: `make test` sets up a fresh machine and runs the whole suite.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: test install simulate clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip

# torch first and exactly pinned: a looser spec pulls a multi-GB CUDA build.
$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest -q

simulate: $(STAMP)
	$(BIN)/studio simulate --env pendulum --method dcoach --steps 7000 --seeds 5 --workers 2 --out runs/pendulum_dcoach

clean:
	rm -rf $(VENV) build *.egg-info
