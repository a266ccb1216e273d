# The two commands of the README: `make run` and `make test`.
# `make run` installs the base package only (what the main job imports); `make test` adds the
# test tools and the rl (DDPG: torch, stable-baselines3) and fleet (Ray) extras, so every test runs.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
PIP     := PYTHONWARNINGS=ignore $(BIN)/pip install -q
BASE    := $(VENV)/.installed-base
FULL    := $(VENV)/.installed-test

.PHONY: run test venv clean

$(BASE): pyproject.toml
	$(PY) -m venv $(VENV)
	$(PIP) --upgrade pip
	$(PIP) -e .
	touch $(BASE)

$(FULL): $(BASE)
	$(PIP) -e '.[test,rl,fleet]'
	touch $(FULL)

venv: $(FULL)

run: $(BASE)
	$(BIN)/bench main --out out/main

test: $(FULL)
	$(BIN)/python -m pytest -q -m "not vcan"
	$(BIN)/bench vcan test -- -q

clean:
	rm -rf $(VENV) out .pytest_cache
