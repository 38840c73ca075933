# The two commands that do everything on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3.11
VENV := .venv
PIP := $(VENV)/bin/pip
PY := $(VENV)/bin/python
DEMO_OUT ?= out/demo

.PHONY: demo test lint bench clean

$(VENV)/.installed-base: pyproject.toml requirements.txt
	$(PYTHON) -m venv $(VENV)
	$(PIP) install -q -c requirements.txt --upgrade pip
	$(PIP) install -q -c requirements.txt -e .
	touch $@

$(VENV)/.installed-dev: $(VENV)/.installed-base
	@# open3d-cpu (the ray-casting peer in tests and benchmarks) needs Debian's libusb-1.0-0 to import.
	@if ! ldconfig -p | grep -q libusb-1.0; then \
		if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
			apt-get update -qq && apt-get install -y -qq libusb-1.0-0; \
		else echo "note: install libusb-1.0-0 for open3d (sudo apt-get install libusb-1.0-0)"; fi; \
	fi
	$(PIP) install -q -c requirements.txt -e ".[dev]"
	touch $@

demo: $(VENV)/.installed-base
	$(VENV)/bin/reefmap demo --out $(DEMO_OUT)

lint: $(VENV)/.installed-dev
	$(VENV)/bin/ruff check src tests benchmarks
	$(VENV)/bin/ruff format --check src tests benchmarks

test: lint
	$(PY) -m pytest -q

bench: $(VENV)/.installed-dev
	$(VENV)/bin/reefmap bench --json out/bench.json

clean:
	rm -rf $(VENV) out .pytest_cache
