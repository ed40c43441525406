# Two entry points for a fresh machine: `make demo` and `make test`.
# Both create .venv on first use (and again whenever pyproject.toml changes).
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
# torch is pinned here, not in pyproject: this pin takes the local CPU build,
# a looser one pulls a multi-GB CUDA build.
TORCH  := torch==2.13.0

.PHONY: demo test lint bench-sim

$(STAMP): pyproject.toml
	@test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q $(TORCH)
	$(PY) -m pip install -q -e '.[train,dev]'
	@touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/ohsn up local --episodes 3

test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(PY) -m pytest

lint: $(STAMP)
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .
	$(VENV)/bin/mypy
