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

# uv (from PyPI) installs the serving set in about 20 s where pip takes about 3 minutes on a fresh
# machine; pip does it where uv cannot. Training (`make ml`) stays with pip: its torch comes from disk.
$(SERVE_STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv --system-site-packages $(VENV)
	($(BIN)/pip install -q uv && $(BIN)/uv pip install -q --python $(BIN)/python -e .) || $(BIN)/pip install -q -e .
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

# The API, job and concurrency tests run twice: on SQLite with the local process pool, then on a
# PostgreSQL database of the run's own with the jobs on RQ workers (`--db postgres`, tests/support/servers.py;
# the servers of KNOTS_TEST_POSTGRES_URL and KNOTS_TEST_REDIS_URL, default 127.0.0.1). Where neither
# answers the second run says so and is skipped, except in CI, where it fails.
# Training and evaluation jobs run on SQLite only: they take the executor's path the detect job takes.
SERVER_TESTS := tests/api tests/jobs --ignore=tests/jobs/test_train_eval_jobs.py \
	tests/robustness/test_concurrency.py tests/scale \
	tests/test_migrations.py tests/test_db.py::test_postgres_writers_in_threads_lose_no_update \
	tests/test_db.py::test_postgres_write_lock_is_released_by_rollback_and_readers_never_wait

test: install browser
	$(BIN)/python -m pytest
	$(BIN)/python -m pytest --db postgres $(SERVER_TESTS)

# Speed targets are measured here, never in tests. Run on a quiet machine.
# OpenCV contrib (for the anisotropic-diffusion yardstick of `knots bench`) goes in a folder of its
# own so it never replaces the project's cv2.
CONTRIB := $(VENV)/contrib
$(CONTRIB)/cv2:
	$(BIN)/pip install -q --target $(CONTRIB) --no-deps "opencv-contrib-python-headless==$$($(BIN)/python -c 'import cv2; print(cv2.__version__)').*" \
		|| $(BIN)/pip install -q --target $(CONTRIB) --no-deps opencv-contrib-python-headless

bench: install $(CONTRIB)/cv2
	$(BIN)/knots bench --contrib-path $(CONTRIB)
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
	$(BIN)/python -m ruff check app tests benchmarks migrations
	$(BIN)/python -m mypy app
	npx --no-install eslint static/js tests/ui/js

clean:
	rm -rf $(VENV) knots-data .pytest_cache
