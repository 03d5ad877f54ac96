# The two set-up commands: `make demo` and `make test`. Both build .venv/ first.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
OUT ?= out

.PHONY: venv test demo experiments bench clean

venv: $(STAMP)

$(STAMP): setup.py setup.cfg package.xml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -q -p no:cacheprovider test

demo: $(STAMP)
	$(PY) -m deformable_sim.demo --out $(OUT)/demo

experiments: $(STAMP)
	$(PY) -m deformable_sim.experiments gravity --out $(OUT)/gravity
	$(PY) -m deformable_sim.experiments force --out $(OUT)/force

clean:
	rm -rf $(VENV) build *.egg-info $(OUT)
