# The two set-up commands: `make demo` and `make test`. Both create or update .venv first.
VENV   ?= .venv
PYTHON ?= python3
PY      = $(VENV)/bin/python
STAMP   = $(VENV)/.installed
PYTEST_ARGS ?=

.PHONY: venv demo test test-all bench clean

venv: $(STAMP)

$(STAMP): requirements.txt setup.py setup.cfg package.xml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV) || { echo "cannot create a venv: on Debian, apt-get install python3-venv"; exit 1; }
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -r requirements.txt
	$(PY) -m pip install -q --no-deps --no-build-isolation -e .
	@touch $(STAMP)

demo: venv
	$(VENV)/bin/gvdepth demo --out out/demo

# Default suite: everything but the tests marked slow (see pytest.ini).
test: venv
	$(PY) -m pytest -m "not slow" $(PYTEST_ARGS) test

# Everything, including the colcon build and other slow checks.
test-all: venv
	$(PY) -m pytest $(PYTEST_ARGS) test

bench: venv
	$(VENV)/bin/gvdepth bench-model --json out/bench_model.json

clean:
	rm -rf out build install log .pytest_cache
