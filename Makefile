# Each target creates the local virtual environment and installs into it first.
VENV ?= .venv
PY := $(VENV)/bin/python

$(VENV)/.installed: pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e ".[dev,bench]"
	touch $@

.PHONY: install test demo lint bench
install: $(VENV)/.installed

test: $(VENV)/.installed
	$(PY) -m pytest -x -p no:cacheprovider -n auto --dist loadfile --durations=25

demo: $(VENV)/.installed
	rm -rf demo_out
	$(PY) -m pdns_jax.run --config configs/demo.toml --out demo_out

lint: $(VENV)/.installed
	$(VENV)/bin/ruff check pdns_jax fem_jax tests benchmarks
