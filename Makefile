# The two commands of the README: `make run` and `make test`.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed

.PHONY: run test venv clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test,rl,fleet]'
	touch $(STAMP)

venv: $(STAMP)

run: $(STAMP)
	$(BIN)/bench main --out out/main

test: $(STAMP)
	$(BIN)/python -m pytest -q -m "not vcan"
	$(BIN)/bench vcan test -- -q

clean:
	rm -rf $(VENV) out .pytest_cache
