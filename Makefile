# `make demo` and `make test` do all set-up: they create (or refresh, when pyproject.toml changes)
# the virtual environment .venv and install the project with its dev extra, then run.
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.installed-stamp
# MediaPipe (the default detector) goes into the same environment with --no-deps: it declares
# opencv-contrib-python, which must not sit beside the project's opencv-python-headless (both
# install `cv2`); its other dependencies are the `detect` extra (see pyproject.toml).
MEDIAPIPE := mediapipe==0.10.14

.PHONY: demo test durations bench clean chromium notebooks

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install -q --upgrade pip
	$(VENV)/bin/python -m pip install -q -e '.[dev,detect,view]'
	$(VENV)/bin/python -m pip install -q --no-deps $(MEDIAPIPE)
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/fmocap demo --out demo_output

# The suite on TEST_JOBS processes (most of its time is compiling, one core each), a file per process
# so that a file's shared fixtures (a pipeline run, a training run) are made once; the longest files
# first (tests/durations.json). It ends with the 10 slowest tests and its wall time.
TEST_JOBS ?= 2
PYTEST := $(VENV)/bin/python -m pytest -n $(TEST_JOBS) --dist loadfile --durations=10

test: $(STAMP) chromium
	@start=$$(date +%s); status=0; $(PYTEST) $(PYTEST_ARGS) || status=$$?; \
	echo "make test: $$(( $$(date +%s) - start )) s wall"; exit $$status

# The whole suite, storing each file's measured seconds in tests/durations.json (commit it).
durations: $(STAMP) chromium
	$(MAKE) test PYTEST_ARGS=--store-durations

# Headless Chromium (Debian's package) for the browser tests of `fmocap live` and `fmocap view`;
# installed where apt can (root), else those tests skip and say why.
chromium:
	@command -v chromium >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 \
		&& { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; } \
		|| echo "make: chromium is not installed (needs root and apt): the browser tests will skip"; }

# Every notebook run top to bottom and stored with its outputs (commit the result).
notebooks: $(STAMP)
	$(VENV)/bin/python notebooks/refresh.py

bench: $(STAMP)
	$(VENV)/bin/python experiments/bench_body_model.py
	$(VENV)/bin/python experiments/bench_regressors.py

clean:
	rm -rf demo_output .pytest_cache
