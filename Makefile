# Two commands do all the set-up on a fresh machine: `make demo` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench clean samples

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/station demo sample_videos

test: $(STAMP) lint
	$(BIN)/python -m pytest -n 2 -q
	@# pytest exits 5 when it collected nothing: that must never pass as green.

lint: $(STAMP)
	$(BIN)/ruff check station tests bench
	$(BIN)/mypy

bench: $(STAMP)
	$(BIN)/python bench/run.py

samples: $(STAMP)
	$(BIN)/station synth sample_videos/scene.toml sample_videos
	$(BIN)/station calibrate-camera sample_videos/calibration/charuco.mp4 \
		--board sample_videos/calibration/board.toml --out sample_videos/camera.toml

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
