# cartpole-cosim: two commands matter — `make experiments` and `make test`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
FMU := build/fmus/CartPole.fmu
FMU3 := build/fmus/CartPole-fmi3.fmu
PLANT_SOURCES := $(wildcard plants/*.py plants/fmi/* plants/cartpole/*)

.PHONY: all setup fmu native test experiments reports bench clean

all: experiments

# The virtual environment is (re)built when missing or older than pyproject.toml.
$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,bench]'
	touch $(STAMP)

setup: $(STAMP)

$(FMU) $(FMU3) &: $(STAMP) $(PLANT_SOURCES)
	$(PY) -m plants build --out build/fmus

fmu: $(FMU) $(FMU3)

# The designs' C kernels (the MPC's active-set solver), compiled into build/native/.
native: $(STAMP)
	$(PY) -c 'import sys, designs.native as native; sys.exit(native.main())'

test: $(FMU) $(FMU3) native
	$(PY) -m pytest -q

experiments: $(FMU) $(FMU3) native
	$(PY) -m experiments run experiments/*.toml --out build/results
	$(PY) -m reports build build/results --out build/reports

bench: $(FMU) $(FMU3) native
	$(PY) -m benchmarks

clean:
	rm -rf build
