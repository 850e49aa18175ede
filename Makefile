# Two entry points for a fresh machine: `make demo` (the main job) and `make test`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
# asammdf (MF4) beside the venv, not in it: python-can imports it on every `import can` once it
# is importable; tests/daq/test_mf4.py runs the MF4 side in a subprocess with this on sys.path
MF4LIBS := $(VENV)/mf4libs/.stamp

.PHONY: demo test lint unit vm-test bench fuzz readme-figures clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	touch $(STAMP)

$(MF4LIBS): | $(STAMP)
	rm -rf $(VENV)/mf4libs
	$(PY) -m pip install -q --target $(VENV)/mf4libs 'asammdf>=8.8,<8.9'
	touch $(MF4LIBS)

demo: $(STAMP)
	$(VENV)/bin/rigtwin demo

lint: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m mypy
	$(PY) tools/check_imports.py --strict

unit: $(STAMP) $(MF4LIBS)
	$(PY) -m pytest -q

test: lint unit

vm-test: $(STAMP)
	$(PY) -m pytest -q tests/vm

# the property-based fuzz test at length (make test runs it with a few examples per property)
fuzz: $(STAMP)
	RIGTWIN_FUZZ_EXAMPLES=$${RIGTWIN_FUZZ_EXAMPLES:-2000} $(PY) -m pytest -q tests/test_fuzz.py

bench: $(STAMP)
	$(PY) bench/twin_speed.py
	$(PY) bench/daq_throughput.py
	$(PY) bench/play_timing.py
	$(PY) bench/live_lag.py
	$(PY) bench/at_clunk.py
	$(PY) bench/dashboard_web_cpu.py
	$(PY) bench/sweep.py

# rewrite the README's at-clunk outcome table from the runs (a test checks it)
readme-figures: $(STAMP)
	$(PY) tools/readme_figures.py

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
