# Two entry points: `make demo` (the main job) and `make test` (the test suite).
# Each creates its own virtual environment in .venv on first use.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python

.PHONY: demo test install browser clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $@

install: $(VENV)/.installed

demo: install
	$(PY) studies/run_all.py --out results

# The HTML report's test loads it in headless Chromium: Debian's package, installed where make
# runs as root with apt; elsewhere that one test is skipped and says so.
browser:
	@command -v chromium >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null \
	  && (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium) \
	  >/dev/null 2>&1; } || echo "make test: no Chromium here; the report's browser test is skipped"

test: install browser
	$(PY) -m pytest -q

clean:
	rm -rf $(VENV) results .pytest_cache
