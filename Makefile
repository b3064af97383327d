# `make test` and `make demo` create .venv and install into it when missing; `make mutation`
# (slow, not part of `make test`) installs the `mutation` extra (mutmut) when it is missing.
VENV   ?= .venv
PYTHON ?= python3
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.trl_staterep-installed

.PHONY: test lint demo mutation

# Packages for `make mutation` (default: the four of tools/mutation.py's DEFAULT, in full);
# e.g. `make mutation PACKAGES=eval`; rl and data are sampled: `PACKAGES="rl --sample 40"`.
PACKAGES ?=

test: $(STAMP)
	$(PY) -m pytest -q -m "not slow" --doctest-modules tests trl_staterep

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

demo: $(STAMP)
	$(PY) recipes/ppo_vae.py preset=quick

mutation: $(STAMP)
	$(PY) -c "import mutmut" 2>/dev/null || $(PY) -m pip install -q -e ".[mutation]"
	nice -n 19 $(PY) tools/mutation.py $(PACKAGES)

# torch is pinned first so pip takes the local CPU wheel instead of a multi-GB CUDA build.
$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e ".[dev]"
	touch $(STAMP)
