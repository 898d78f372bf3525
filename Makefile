# Two entry points (see README): `make demo` runs the main job, `make test` runs the tests.
# Each creates .venv on first use and installs the project with what it needs.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
STAMP := $(VENV)/.installed

.PHONY: demo test bench docs clean

$(STAMP): setup.cfg pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install --quiet --upgrade pip
	$(VENV)/bin/python -m pip install --quiet -c constraints.txt -e ".[test,bench,docs]"
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/deepc-traffic lattice --out out/lattice

# the tests in TEST_WORKERS processes (pytest-xdist), each test file in one process: its module
# fixtures (a sweep, a city) are built once; TEST_WORKERS=0 runs them in this process alone
TEST_WORKERS ?= 2
test: $(STAMP)
	$(VENV)/bin/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile

bench: $(STAMP)
	for b in benchmarks/bench_*.py; do $(VENV)/bin/python $$b || exit 1; done

docs: $(STAMP)
	$(VENV)/bin/python -m sphinx -W -b html docs docs/_build/html

clean:
	rm -rf $(VENV) build *.egg-info
