# Two commands set everything up on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# What serving needs (`make demo`), the ml extra on top (`make ml`), and everything (`make install`).
SERVE_STAMP := $(VENV)/.installed-serve
ML_STAMP := $(VENV)/.installed-ml
STAMP := $(VENV)/.installed
# ultralytics pulls the GUI opencv-python next to the headless build; keep only headless.
KEEP_HEADLESS_OPENCV = if $(BIN)/pip show -q opencv-python 2>/dev/null; then \
		$(BIN)/pip uninstall -q -y opencv-python; \
		$(BIN)/pip install -q --force-reinstall --no-deps opencv-python-headless; fi

.PHONY: install ml demo test bench lint clean browser

$(SERVE_STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv --system-site-packages $(VENV)
	$(BIN)/pip install -q -e .
	touch $(SERVE_STAMP)

$(ML_STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv --system-site-packages $(VENV)
	$(BIN)/pip install -q -e '.[ml]'
	@$(KEEP_HEADLESS_OPENCV)
	touch $(ML_STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv --system-site-packages $(VENV)
	$(BIN)/pip install -q -e '.[dev]'
	@$(KEEP_HEADLESS_OPENCV)
	touch $(STAMP)

install: $(STAMP)

# Training and detection: PyTorch and Ultralytics (about 3 GB), left out of `make demo`.
ml: $(ML_STAMP)

# Debian's Chromium for the browser tests (nothing downloads a browser of its own).
browser:
	@command -v chromium >/dev/null 2>&1 || (apt-get update -qq && apt-get install -y -qq chromium >/dev/null)

# Only what serving needs, so the first page comes up in minutes; training then asks for `make ml`.
demo: $(SERVE_STAMP)
	$(BIN)/knots demo

test: install browser
	$(BIN)/python -m pytest

# Speed targets are measured here, never in tests. Run on a quiet machine.
bench: install
	$(BIN)/knots bench --json
	$(BIN)/python benchmarks/bench_formats.py
	$(BIN)/python benchmarks/bench_export.py --json
	$(BIN)/python benchmarks/bench_server.py --pairs 1000
	$(BIN)/python benchmarks/bench_load.py --seconds 60
	$(BIN)/python benchmarks/bench_ui.py

lint: install
	$(BIN)/python -m ruff check app tests benchmarks
	$(BIN)/python -m mypy app

clean:
	rm -rf $(VENV) knots-data .pytest_cache
