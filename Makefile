# Two commands do all the set-up on a fresh machine: `make demo` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench clean samples

# setup.py builds the C kernel (station/vision/_edges.c) in place: a change to it installs again.
$(STAMP): pyproject.toml setup.py station/vision/_edges.c
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/station demo sample_videos

test: $(STAMP)
	@# Three workers on two cores: the live tests wait on the clock (real-time playback) while a
	@# third worker keeps both cores busy. One test at a time to a worker, in the order of
	@# tests/conftest.py (the long renders first, each to a worker of its own).
	@# pytest exits 5 when it collected nothing: that must never pass as green (make stops on any
	@# status but 0; the message says why). The 15 slowest tests are listed at the end (pyproject).
	@# Renders are kept in .cache/renders/ for the next run (tests/conftest.py says how).
	@# The lint runs beside the tests (mypy's 20 s on one core, the other idle, would otherwise
	@# come first): its report follows theirs, and either failing fails make test.
	@$(MAKE) --no-print-directory lint > $(VENV)/lint.log 2>&1 & lint=$$!; \
	$(BIN)/python -m pytest -n 3 --maxschedchunk=1 -q; status=$$?; \
	wait $$lint; linted=$$?; cat $(VENV)/lint.log; \
	if [ $$status -eq 5 ]; then echo "make test: pytest collected no tests" >&2; fi; \
	if [ $$linted -ne 0 ]; then echo "make test: the lint failed (above)" >&2; fi; \
	if [ $$status -eq 0 ]; then status=$$linted; fi; exit $$status

lint: $(STAMP)
	$(BIN)/ruff check station tests bench
	$(BIN)/mypy
	$(BIN)/lint-imports --no-cache --no-logo   # the layering of docs/architecture.md

bench: $(STAMP)
	$(BIN)/python bench/run.py

# The bundled sample videos, rendered in a closed loop: the before set, its lens clip, the
# station's calibration of it, then the after set with the robot running on those factors
# (station demo --render, as an installed wheel renders them; then the demo runs on them).
SAMPLES := sample_videos
samples: $(STAMP)
	$(BIN)/station demo $(SAMPLES) --render --out out/samples

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
