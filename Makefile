# Two commands set everything up on a fresh machine: `make demo` and `make test`. Both create and reuse .venv.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
PYTEST_ARGS ?=

.PHONY: venv test test-long lint samples clean

$(STAMP): setup.py setup.cfg package.xml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[train,dev]'
	touch $(STAMP)

venv: $(STAMP)

lint: venv
	$(VENV)/bin/ruff check starmap_ros training test launch

## make test: lint + the default test suite (everything but the `long` marker); CI runs this.
test: venv lint
	$(PY) -m pytest -q -m "not long" $(PYTEST_ARGS)

## make test-long: the minutes-long checks (long fuzzing and full runs).
test-long: venv
	$(PY) -m pytest -q -m long $(PYTEST_ARGS)

## make samples: a contact sheet of synthetic samples with keypoints and axes, docs/samples.png.
samples: venv
	$(PY) -m training.synthetic.generate --out data/synthetic/samples --train 48 --val 0 --test 0 --novel 0 --seed 7
	$(PY) -m training.contact_sheet --cache data/synthetic/samples --out docs/samples.png --n 24

clean:
	rm -rf build install log .pytest_cache .ruff_cache
