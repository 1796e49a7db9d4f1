# Two commands set everything up on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install demo test bench lint clean browser

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv --system-site-packages $(VENV)
	$(BIN)/pip install -q -e '.[dev]'
	# ultralytics pulls the GUI opencv-python next to the headless build; keep only headless.
	@if $(BIN)/pip show -q opencv-python 2>/dev/null; then \
		$(BIN)/pip uninstall -q -y opencv-python; \
		$(BIN)/pip install -q --force-reinstall --no-deps opencv-python-headless; fi
	touch $(STAMP)

install: $(STAMP)

# Debian's Chromium for the browser tests (nothing downloads a browser of its own).
browser:
	@command -v chromium >/dev/null 2>&1 || (apt-get update -qq && apt-get install -y -qq chromium >/dev/null)

demo: install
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

# ESLint from the npm registry, pinned by package-lock.json into ./node_modules (no global install).
node_modules/.installed: package.json package-lock.json
	npm ci --no-audit --no-fund --loglevel=error
	touch $@

lint: install node_modules/.installed
	$(BIN)/python -m ruff check app tests benchmarks
	$(BIN)/python -m mypy app
	npx --no-install eslint static/js tests/ui/js

clean:
	rm -rf $(VENV) knots-data .pytest_cache
