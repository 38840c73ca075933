# The two commands that do everything on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3.11
VENV := .venv
PIP := $(VENV)/bin/pip
PY := $(VENV)/bin/python
DEMO_OUT ?= out/demo

.PHONY: demo test lint bench model clean
MODEL_DATA ?= data
REAL_DATA ?= ../shared/realdata/flsea
R := $(VENV)/bin/reefmap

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

# Two pytest workers (pytest-xdist), a file's tests on one of them (tests/conftest.py): most of the suite is
# single-threaded. TEST_WORKERS=1 runs it in one process.
TEST_WORKERS ?= 2
test: lint
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadgroup

bench: $(VENV)/.installed-dev
	$(VENV)/bin/reefmap bench --json out/bench.json
	$(PY) benchmarks/performance_table.py out/bench.json docs/performance.md

# The recipe of the shipped range model: five datasets, training, a mirror-averaged export calibrated on the four
# training sets' validation terrains, the familiarity fitted on two more simulated sets (docs/ranging.md,
# "Familiarity"), the evaluations and the card. About an hour on 2 cores on a fast day (datasets 13 min, training
# 41 min, familiarity 2 min); training is capped at 60 min (docs/ranging.md, "The shipped model").
# Its terrains are 10 x 8 m, not the generator's default 18 x 16 m: trained on those the same recipe mapped sim1 and
# sim2 worse (docs/experiments.md).
SHIPPED_TERRAIN_EXTENT = -1 9 -4 4
SIM = $(R) simulate dataset --terrain-extent $(SHIPPED_TERRAIN_EXTENT) --no-progress
HAZE = --backscatter-gain 0.5 2
TRAIN_SETS = $(MODEL_DATA)/train3k $(MODEL_DATA)/train3k_haze $(MODEL_DATA)/sunless1k_haze $(MODEL_DATA)/clear1k_haze
EXPORT = $(R) export-model $(MODEL_DATA)/model_run/best.pt --flip-average $(addprefix --calibrate ,$(TRAIN_SETS))
FAMILIARITY = $(R) fit-familiarity --reference $(MODEL_DATA)/familiar --wide $(MODEL_DATA)/users_wide
model: $(VENV)/.installed-dev
	$(SIM) --out $(MODEL_DATA)/train3k --images 3000 --seed 1
	$(SIM) --out $(MODEL_DATA)/test_water_I --images 200 --seed 99 --water I
	$(SIM) --out $(MODEL_DATA)/train3k_haze --images 3000 --seed 1 $(HAZE)
	$(SIM) --out $(MODEL_DATA)/sunless1k_haze --images 1000 --seed 3 --sunless-fraction 1.0 $(HAZE)
	$(SIM) --out $(MODEL_DATA)/clear1k_haze --images 1000 --seed 4 --water IA $(HAZE)
	$(SIM) --out $(MODEL_DATA)/familiar --images 600 --seed 7
	$(SIM) --out $(MODEL_DATA)/users_wide --images 300 --seed 8 --fov 45 100 --pitch-down 0 89 --altitude 0.3 3 \
		--backscatter-gain 0.3 1.5
	$(R) train $(addprefix --data ,$(TRAIN_SETS)) --out $(MODEL_DATA)/model_run --config configs/train_shipped.yaml --no-progress
	$(EXPORT) --out $(MODEL_DATA)/model_plain
	$(FAMILIARITY) $(MODEL_DATA)/model_plain --out $(MODEL_DATA)/model
	$(R) evaluate model $(MODEL_DATA)/model --data $(MODEL_DATA)/train3k --split test --out $(MODEL_DATA)/eval_test
	$(R) evaluate model $(MODEL_DATA)/model --data $(MODEL_DATA)/test_water_I --split all --out $(MODEL_DATA)/eval_water_I
	@# The frames the maps of docs/results.md are made from: a recipe can hold the held-out terrains and lose these.
	$(R) simulate scenario sim1 --out $(MODEL_DATA)/scenario_sim1 --no-progress
	$(R) evaluate model $(MODEL_DATA)/model --data $(MODEL_DATA)/scenario_sim1 --split all --out $(MODEL_DATA)/eval_sim1
	$(R) simulate scenario sim2 --out $(MODEL_DATA)/scenario_sim2 --no-progress
	$(R) evaluate model $(MODEL_DATA)/model --data $(MODEL_DATA)/scenario_sim2 --split all --out $(MODEL_DATA)/eval_sim2
	$(R) simulate scenario reef --out $(MODEL_DATA)/scenario_reef --no-progress
	$(R) evaluate model $(MODEL_DATA)/model --data $(MODEL_DATA)/scenario_reef --split all --out $(MODEL_DATA)/eval_reef
	@# The real-water validation set (docs/ranging.md, "Real water"), where this checkout has it: scored, never trained on.
	$(if $(wildcard $(REAL_DATA)/frames.csv),$(R) evaluate real $(REAL_DATA) --model $(MODEL_DATA)/model --out $(MODEL_DATA)/eval_real)
	$(EXPORT) --out $(MODEL_DATA)/model_plain \
		--metrics heldout_terrains=$(MODEL_DATA)/eval_test/metrics.json \
		--metrics unseen_water_I=$(MODEL_DATA)/eval_water_I/metrics.json \
		--metrics scenario_sim1=$(MODEL_DATA)/eval_sim1/metrics.json --metrics scenario_sim2=$(MODEL_DATA)/eval_sim2/metrics.json \
		--metrics scenario_reef=$(MODEL_DATA)/eval_reef/metrics.json \
		$(if $(wildcard $(REAL_DATA)/frames.csv),--metrics real_flsea=$(MODEL_DATA)/eval_real/metrics.json) \
		--recipe "make model (seeds: datasets 1, 1, 3, 4, familiarity sets 7, 8, unseen-water test set 99, scenario frames sim1 / sim2 / reef seed 0, training 0, configs/train_shipped.yaml; see the Makefile)"
	$(FAMILIARITY) $(MODEL_DATA)/model_plain --out src/reefmap/ranging/models

clean:
	rm -rf $(VENV) out .pytest_cache
