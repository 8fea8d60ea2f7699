# cartpole-cosim: two commands matter — `make experiments` and `make test`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
FMU := build/fmus/CartPole.fmu
FMU3 := build/fmus/CartPole-fmi3.fmu
PLANT_SOURCES := $(wildcard plants/*.py plants/fmi/* plants/cartpole/*)

.PHONY: all setup fmu native test experiments reports bench review clean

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

# make review BASE=<git revision>: the experiments (EXPERIMENTS, default the shipped ones) run
# at BASE in a git worktree build/review/<sha>/ (its FMUs, kernels and results cached in its own
# build/), run on the working tree into build/review/working/results, and compared into
# build/review/compare.html and compare.json. BASE's code runs with this .venv (BASE's packages
# first on the path) when its pyproject.toml is the same, else with its own .venv. The recipe
# ends with the comparison's exit status: 0 nothing regressed, 1 something did (make reports
# "Error 1" and exits 2), 2 the results cannot be compared. <sha>.venv-stamp, newer than BASE's
# pyproject.toml, is the STAMP given to BASE's Makefile: it never installs BASE into this .venv.
REVIEW := build/review
EXPERIMENTS ?= experiments/*.toml
ifneq ($(filter review,$(MAKECMDGOALS)),)
ifeq ($(BASE),)
$(error make review: name the revision to compare with, e.g. make review BASE=main)
endif
REVIEW_SHA := $(shell git rev-parse --verify --quiet '$(BASE)^{commit}')
ifeq ($(REVIEW_SHA),)
$(error make review: BASE=$(BASE) is not a commit of this repository)
endif
endif

review: $(FMU) $(FMU3) native
	@set -e; \
	sha=$(REVIEW_SHA); base="$(CURDIR)/$(REVIEW)/$$sha"; \
	if [ ! -f "$$base/.git" ]; then \
	  rm -rf "$$base"; git worktree add --force --quiet --detach "$$base" "$$sha"; \
	fi; \
	[ "$$base.venv-stamp" -nt "$$base/pyproject.toml" ] || touch "$$base.venv-stamp"; \
	if cmp -s pyproject.toml "$$base/pyproject.toml"; then \
	  py="$(abspath $(PY))"; \
	  $(MAKE) --no-print-directory -C "$$base" PY="$$py" STAMP="$$base.venv-stamp" fmu native >/dev/null; \
	else \
	  py="$$base/.venv/bin/python"; \
	  $(MAKE) --no-print-directory -C "$$base" VENV=.venv PY=.venv/bin/python STAMP=.venv/.installed \
	    fmu native >/dev/null; \
	fi; \
	echo "base $(BASE) = $$sha ($$base)"; \
	(cd "$$base" && PYTHONPATH="$$base" "$$py" -m experiments run $(EXPERIMENTS) --out build/results --no-progress); \
	echo "working tree ($(REVIEW)/working)"; \
	$(PY) -m experiments run $(EXPERIMENTS) --out $(REVIEW)/working/results --no-progress; \
	$(PY) -m reports compare "$$base/build/results" $(REVIEW)/working/results --out $(REVIEW) \
	  || { status=$$?; [ $$status -ne 1 ] || echo "make review: regressed against $(BASE), see $(REVIEW)/compare.html" >&2; exit $$status; }

# (the review's worktrees under build/review/ go with build/; git forgets them)
clean:
	rm -rf build
	-git worktree prune 2>/dev/null
