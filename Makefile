# octoarm: two entry points that work on a fresh clone.
#   make reproduce   create .venv, install, run every study of the paper and the identification
#                    study into out/ (report.html)
#   make test        create .venv if needed, install, run the test suite (and its fast part on
#                    the newest Python found, in .venv-newest)
#   make docs        build the documentation site (Sphinx, warnings as errors) into docs/_build/html
# Both install the exact tested package set of constraints.txt.
PYTHON ?= python3
# the newest Python the package is tested on: python3.13 on the PATH, else pyenv's 3.13
NEWEST_PYTHON ?= $(shell (python3.13 -c "" >/dev/null 2>&1 && echo python3.13) || \
  ls -d $$(pyenv root 2>/dev/null || echo $$HOME/.pyenv)/versions/3.13*/bin/python3.13 2>/dev/null | tail -n 1)
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
NEWEST_VENV := .venv-newest
NEWEST_STAMP := $(NEWEST_VENV)/.installed
PIP_INSTALL = -m pip install --quiet -c constraints.txt

.PHONY: reproduce test test-newest bench docs clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

# the test extras: pytest, the simulators octoarm's adapters probe (their tests run in CI) and
# the documentation site's builders (tests/test_docs_site.py builds it with warnings as errors)
EXTRAS := test,elastica,mujoco,mjx,docs

$(STAMP): pyproject.toml constraints.txt | $(PY)
	$(PY) $(PIP_INSTALL) -e ".[$(EXTRAS)]"
	touch $(STAMP)

reproduce: $(STAMP)
	$(VENV)/bin/octoarm reproduce --identify -o out

# The suite runs on TEST_WORKERS processes (pytest-xdist), one test file per process at a
# time so a file's shared fixtures are built once; most tests are single-threaded JAX
# compilation. TEST_WORKERS=0 runs it in this process.
TEST_WORKERS ?= 2
PYTEST_PARALLEL = -n $(TEST_WORKERS) --dist loadfile

test: $(STAMP)
	$(PY) -m pytest -q $(PYTEST_PARALLEL)
	$(MAKE) --no-print-directory test-newest

# The fast part of the suite on the newest Python the package claims, when it is installed.
test-newest:
	@if [ -n "$(NEWEST_PYTHON)" ]; then \
	  $(MAKE) --no-print-directory $(NEWEST_STAMP) && \
	  $(NEWEST_VENV)/bin/python -m pytest -q -m "not slow" -p no:cacheprovider $(PYTEST_PARALLEL) \
	    tests/test_package.py tests/test_config_cli.py tests/test_api.py tests/test_fit_ellipse.py \
	    tests/test_model.py; \
	else echo "test-newest: no Python 3.13 found, skipped"; fi

$(NEWEST_STAMP): pyproject.toml constraints.txt
	$(NEWEST_PYTHON) -m venv $(NEWEST_VENV)
	$(NEWEST_VENV)/bin/python -m pip install --quiet --upgrade pip
	$(NEWEST_VENV)/bin/python $(PIP_INSTALL) -e ".[test]"
	touch $(NEWEST_STAMP)

docs: $(STAMP)
	$(PY) $(PIP_INSTALL) -e ".[docs]"
	$(PY) -m sphinx -W --keep-going -q -b html docs docs/_build/html

bench: $(STAMP)
	$(PY) benchmarks/bench_simulate.py
	$(PY) benchmarks/bench_probes.py
	$(PY) benchmarks/bench_limits.py
	$(PY) benchmarks/bench_sweep.py
	$(PY) benchmarks/bench_reproduce.py

clean:
	rm -rf $(VENV) $(NEWEST_VENV) out docs/_build docs/tutorials/_pages
