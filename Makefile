# Epipole developer commands. `make test` and `make demo` are the two a newcomer needs.
#
# Every target builds the venvs it uses from the pinned files in requirements/; a venv is
# rebuilt only when one of its requirement files is newer than its stamp.

SHELL := /bin/bash
.SHELLFLAGS := -o pipefail -ec
.DEFAULT_GOAL := help

PYTHON ?= python3.11
VENV := .venv
PYTEST_ARGS ?=
DEMO_ARGS ?=

SOLVER_PY := $(VENV)/solver/bin/python
BPY45_PY := $(VENV)/bpy45/bin/python
BPY50_PY := $(VENV)/bpy50/bin/python

# pip on this kind of machine also looks in local indexes and warns once per package that a
# folder is missing there: noise, dropped. Everything else pip prints is kept.
PIP_NOISE := is ignored: it is neither a file nor a directory

# The test stages `make test` runs, in order; `-k` runs them all even if one fails.
TEST_STAGES := test-solver test-solver-bpy45 test-addon-bpy45 test-addon-bpy50

BENCHES := bench-two-view bench-robust bench-bundle bench-reconstruct bench-mosaic bench-bake bench-register

.PHONY: help test $(TEST_STAGES) venvs demo demo-two-view extension wheels lint clean distclean bench $(BENCHES)

help:
	@echo "make test        solver tests (NumPy 2.x and 1.26), add-on tests under bpy 4.5 and 5.0"
	@echo "make demo        the whole job on samples/house in Blender (bpy): solve, meshes, bake,"
	@echo "                 out/demo/demo.blend and a preview render (make demo-two-view: solver CLI only)"
	@echo "make extension   download the SciPy wheels, build and validate one zip per platform in dist/"
	@echo "make bench       every benchmark against its peers (OpenCV, pycolmap, SciPy) in .venv/bench"
	@echo "                 (or one: bench-two-view, -robust, -bundle, -reconstruct, -mosaic, -bake, -register)"
	@echo "make lint        ruff"
	@echo "make venvs       create the venvs only (.venv/solver, .venv/bpy45, .venv/bpy50)"
	@echo "make clean       remove dist/ and out/;  make distclean  also .venv/ and wheels/"

BENCH_PY := $(VENV)/bench/bin/python

$(VENV)/bench/.stamp: requirements/bench.txt
	@echo "== venv $(VENV)/bench from requirements/bench.txt"
	rm -rf $(VENV)/bench
	$(PYTHON) -m venv $(VENV)/bench
	$(VENV)/bench/bin/python -m pip install --quiet --disable-pip-version-check -r requirements/bench.txt \
		2>&1 | { grep -v -- "$(PIP_NOISE)" || true; }
	touch $@

$(VENV)/%/.stamp: requirements/%.txt requirements/test.txt
	@echo "== venv $(VENV)/$* from requirements/$*.txt"
	rm -rf $(VENV)/$*
	$(PYTHON) -m venv $(VENV)/$*
	$(VENV)/$*/bin/python -m pip install --quiet --disable-pip-version-check -r requirements/$*.txt \
		2>&1 | { grep -v -- "$(PIP_NOISE)" || true; }
	touch $@

venvs: $(VENV)/solver/.stamp $(VENV)/bpy45/.stamp $(VENV)/bpy50/.stamp

test:
	@$(MAKE) --no-print-directory -k $(TEST_STAGES)

test-solver: $(VENV)/solver/.stamp
	@echo "== solver tests, NumPy 2.x ($(SOLVER_PY))"
	$(SOLVER_PY) -m pytest tests/solver $(PYTEST_ARGS)

test-solver-bpy45: $(VENV)/bpy45/.stamp
	@echo "== solver tests, NumPy 1.26 ($(BPY45_PY))"
	$(BPY45_PY) -m pytest tests/solver $(PYTEST_ARGS)

test-addon-bpy45: $(VENV)/bpy45/.stamp
	@echo "== add-on tests, bpy 4.5 ($(BPY45_PY))"
	$(BPY45_PY) -m pytest tests/addon $(PYTEST_ARGS)

test-addon-bpy50: $(VENV)/bpy50/.stamp
	@echo "== add-on tests, bpy 5.0 ($(BPY50_PY))"
	$(BPY50_PY) -m pytest tests/addon $(PYTEST_ARGS)

demo: $(VENV)/bpy45/.stamp
	@mkdir -p out
	$(BPY45_PY) samples/demo.py --sample samples/house --out out/demo $(DEMO_ARGS)

demo-two-view: $(VENV)/solver/.stamp
	@mkdir -p out
	$(SOLVER_PY) -m solver two-view samples/two_view/project.json -o out/two_view_result.json
	$(SOLVER_PY) samples/two_view/check_result.py out/two_view_result.json

bench: $(BENCHES)

bench-two-view: $(VENV)/bench/.stamp
	$(BENCH_PY) bench/two_view.py

bench-robust: $(VENV)/bench/.stamp
	$(BENCH_PY) bench/robust.py

bench-bundle: $(VENV)/bench/.stamp
	$(BENCH_PY) bench/bundle.py

bench-reconstruct: $(VENV)/solver/.stamp
	$(SOLVER_PY) bench/reconstruct.py

bench-mosaic: $(VENV)/solver/.stamp
	@mkdir -p out
	$(SOLVER_PY) bench/mosaic.py --cache out/mosaic_photos

bench-bake: $(VENV)/bpy45/.stamp
	$(BPY45_PY) bench/bake.py

bench-register: $(VENV)/bpy45/.stamp $(VENV)/bpy50/.stamp
	$(BPY45_PY) bench/register.py
	$(BPY50_PY) bench/register.py

wheels: $(VENV)/bpy45/.stamp
	$(BPY45_PY) scripts/extension.py fetch

extension: $(VENV)/bpy45/.stamp
	$(BPY45_PY) scripts/extension.py build --output-dir dist

lint: $(VENV)/solver/.stamp
	$(SOLVER_PY) -m ruff check .

clean:
	rm -rf dist out

distclean: clean
	rm -rf $(VENV) wheels
