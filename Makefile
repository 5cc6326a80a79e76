# `make demo` and `make test` do all set-up: they create (or refresh, when pyproject.toml changes)
# the virtual environment .venv and install the project with its dev extra, then run.
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.installed-stamp
# The MediaPipe detector's environment (`make detect-venv`, also made by `make test`): mediapipe
# pulls opencv-contrib-python, which must not sit beside the project's opencv-python-headless (both
# install `cv2`). So it holds pyproject.toml's dependencies less opencv-python-headless, the `detect`
# extra and pytest, then the project installed with --no-deps.
VENV_DETECT := .venv-detect
DETECT_STAMP := $(VENV_DETECT)/.installed-stamp
DETECT_REQUIREMENTS := import re, tomllib; \
	p = tomllib.load(open("pyproject.toml", "rb"))["project"]; extra = p["optional-dependencies"]; \
	name = lambda r: re.split("[<>=!~ ;[]", r, maxsplit=1)[0]; \
	print("\n".join([r for r in p["dependencies"] if name(r) != "opencv-python-headless"] \
	+ extra["detect"] + [r for r in extra["dev"] if name(r) in ("pytest", "pytest-timeout")]))

.PHONY: demo test bench clean detect-venv

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install -q --upgrade pip
	$(VENV)/bin/python -m pip install -q -e '.[dev]'
	touch $(STAMP)

$(DETECT_STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV_DETECT)
	$(VENV_DETECT)/bin/python -m pip install -q --upgrade pip
	$(VENV_DETECT)/bin/python -c '$(DETECT_REQUIREMENTS)' > $(VENV_DETECT)/requirements.txt
	$(VENV_DETECT)/bin/python -m pip install -q -r $(VENV_DETECT)/requirements.txt
	$(VENV_DETECT)/bin/python -m pip install -q --no-deps -e .
	touch $(DETECT_STAMP)

detect-venv: $(DETECT_STAMP)

demo: $(STAMP)
	$(VENV)/bin/fmocap demo --out demo_output

test: $(STAMP) $(DETECT_STAMP)
	$(VENV)/bin/python -m pytest
	$(VENV_DETECT)/bin/python -m pytest tests/test_mediapipe_detector.py

bench: $(STAMP)
	$(VENV)/bin/python experiments/bench_body_model.py
	$(VENV)/bin/python experiments/bench_regressors.py

clean:
	rm -rf demo_output .pytest_cache
