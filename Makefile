# Two commands set everything up on a fresh machine: `make demo` and `make test`. Both create and reuse .venv.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
PYTEST_ARGS ?=

.PHONY: venv test test-long lint samples demo soak clean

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

## make demo: generate the demo bag, run the shipped model over it, evaluate, tune the threshold, write a report.
DEMO := data/demo
demo: venv
	$(PY) -m training.demo_bag --out $(DEMO)/demo_bag --storage mcap --seconds 5 --rate 10 --seed 0 --overwrite
	$(VENV)/bin/starmap-bag run $(DEMO)/demo_bag --out $(DEMO)/run --params config/starmap.yaml --overwrite
	$(VENV)/bin/starmap-bag eval $(DEMO)/run --gt $(DEMO)/demo_bag
	$(VENV)/bin/starmap-bag tune $(DEMO)/demo_bag --gt $(DEMO)/demo_bag --param peak_threshold=0.01:0.5:0.01 \
		--metric acc_pi6 --params config/starmap.yaml --out $(DEMO)/tune --overwrite
	$(PY) -m starmap_ros.bag.demo_report --bag $(DEMO)/demo_bag --run $(DEMO)/run --tune $(DEMO)/tune --out reports/demo

## make soak: drive the real node over DDS with 640x480 images at 30 Hz, 5 boxes each; report in reports/soak/.
SOAK_SECONDS ?= 60
soak: venv
	$(PY) -m starmap_ros.tools.soak --seconds $(SOAK_SECONDS) --out reports/soak

clean:
	rm -rf build install log .pytest_cache .ruff_cache
