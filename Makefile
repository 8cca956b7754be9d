# octoarm: two entry points that work on a fresh clone.
#   make reproduce   create .venv, install, run every study of the paper into out/ (report.html)
#   make test        create .venv if needed, install, run the test suite
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: reproduce test bench clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

$(STAMP): pyproject.toml | $(PY)
	$(PY) -m pip install --quiet -e ".[test]"
	touch $(STAMP)

reproduce: $(STAMP)
	$(VENV)/bin/octoarm reproduce -o out

test: $(STAMP)
	$(PY) -m pytest -q

bench: $(STAMP)
	$(PY) benchmarks/bench_simulate.py
	$(PY) benchmarks/bench_probes.py
	$(PY) benchmarks/bench_limits.py

clean:
	rm -rf $(VENV) out
