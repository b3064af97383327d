# Two commands: `make test` and `make demo`. Both create .venv and install into it when missing.
VENV   ?= .venv
PYTHON ?= python3
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.trl_staterep-installed

.PHONY: test demo

test: $(STAMP)
	$(PY) -m pytest -q -m "not slow" --doctest-modules tests trl_staterep

demo: $(STAMP)
	$(PY) recipes/ppo_vae.py preset=quick

# torch is pinned first so pip takes the local CPU wheel instead of a multi-GB CUDA build.
$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e ".[dev]"
	touch $(STAMP)
