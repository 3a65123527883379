# bayesbrt: the two commands are `make demo` and `make test`; everything else builds on them.
# Needs only python3 (>= 3.11) and make: the virtual environment is created here.

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
OUT    ?= out

.PHONY: setup demo results results-shared reproduce simulate test lint format bench sample clean

# (re)install when the project's dependencies change
$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 11), "bayesbrt needs Python >= 3.11, found " + sys.version.split()[0]'
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -e '.[dev,dask]'
	@touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(BIN)/bayesbrt run pipelines/demo.toml --out $(OUT)/demo
	$(BIN)/bayesbrt bank-info $(OUT)/demo/bank --plot $(OUT)/demo/bank_slice.png > $(OUT)/demo/bank_info.json
	@echo "demo: summary $(OUT)/demo/report/summary.md, figures in $(OUT)/demo/report/figures/, HTML report $(OUT)/demo/report/html/index.html"

# the results (docs/results.md): the development set, eight locations
# (../shared/data/interaction_dev): the sweeps of human-model variants at 60 interactions per
# scenario (one box over the horizon; one box per sub-horizon), then the default the
# sub-horizon sweep's rule chose at 200 per scenario
DEV ?= ../shared/data/interaction_dev
results: $(STAMP)
	$(BIN)/bayesbrt sweep pipelines/sweep_dev.toml --data $(DEV) --out $(OUT)/sweep_dev
	$(BIN)/bayesbrt sweep pipelines/sweep_subhorizon_dev.toml --data $(DEV) --out $(OUT)/sweep_subhorizon_dev
	$(BIN)/bayesbrt run pipelines/results_dev.toml --data $(DEV) --out $(OUT)/results_dev
	mkdir -p docs/results
	cp $(OUT)/sweep_dev/sweep.md docs/results/sweep_dev.md
	cp $(OUT)/sweep_dev/tradeoff.png docs/results/tradeoff_dev.png
	cp $(OUT)/sweep_subhorizon_dev/sweep.md docs/results/sweep_subhorizon_dev.md
	cp $(OUT)/sweep_subhorizon_dev/tradeoff.png docs/results/tradeoff_subhorizon_dev.png
	cp $(OUT)/results_dev/report/summary.md docs/results/summary_dev.md
	cp $(OUT)/results_dev/report/figures/evaluation.png docs/results/evaluation_dev.png
	cp $(OUT)/results_dev/report/figures/entries.png docs/results/entries_dev.png

# the earlier results on the two shared recordings (docs/results/HISTORY.md)
REAL ?= ../shared/data/interaction
results-shared: $(STAMP)
	$(BIN)/bayesbrt run pipelines/real.toml --data $(REAL) --out $(OUT)/real
	$(BIN)/bayesbrt replay $(OUT)/real/ingest --bank $(OUT)/real/bank --out $(OUT)/real/replay_level0 --level 0 --limit 200 --workers 2
	$(BIN)/bayesbrt report $(OUT)/real/replay_level0 --out $(OUT)/real/report_level0
	mkdir -p docs/results
	cp $(OUT)/real/report/summary.md docs/results/summary_calibrated.md
	cp $(OUT)/real/report/figures/evaluation.png docs/results/evaluation_calibrated.png
	cp $(OUT)/real/report_level0/summary.md docs/results/summary_level0.md
	cp $(OUT)/real/report_level0/figures/evaluation.png docs/results/evaluation_level0.png
	$(BIN)/bayesbrt replay $(OUT)/real/ingest --bank $(OUT)/real/bank --config configs/real_fitted.toml --out $(OUT)/real/replay_fitted --limit 200 --workers 2
	$(BIN)/bayesbrt report $(OUT)/real/replay_fitted --out $(OUT)/real/report_fitted
	cp $(OUT)/real/report_fitted/summary.md docs/results/summary_fitted_weights.md
	cp $(OUT)/real/report_fitted/figures/evaluation.png docs/results/evaluation_fitted_weights.png

# the paper's evaluation on a full INTERACTION release: make reproduce DATA=/path/to/INTERACTION
reproduce: $(STAMP)
	@test -n "$(DATA)" || (echo "usage: make reproduce DATA=/path/to/INTERACTION (holds recorded_trackfiles/ and maps/)"; exit 2)
	$(BIN)/bayesbrt run pipelines/paper.toml --data $(DATA) --out $(OUT)/paper

# the closed-loop simulated study (the paper's Tables I-III); builds its bank first
simulate: $(STAMP)
	$(BIN)/bayesbrt simulate --recipe pipelines/simulation.toml --out $(OUT)/simulation --workers 2
	@echo "simulate: tables in $(OUT)/simulation/tables.md, figures in $(OUT)/simulation/figures/"

test: $(STAMP)
	$(BIN)/ruff check bayesbrt_cli bayesbrt tests benchmarks scripts examples
	$(BIN)/ruff format --check bayesbrt_cli bayesbrt tests benchmarks scripts examples
	$(BIN)/python -m pytest -q -n auto --maxprocesses=4 --dist worksteal

lint: $(STAMP)
	$(BIN)/ruff check bayesbrt_cli bayesbrt tests benchmarks scripts examples

format: $(STAMP)
	$(BIN)/ruff format bayesbrt_cli bayesbrt tests benchmarks scripts examples
	$(BIN)/ruff check --fix bayesbrt_cli bayesbrt tests benchmarks scripts examples

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_ingest.py
	$(BIN)/python benchmarks/bench_reach.py
	$(BIN)/python benchmarks/bench_monitor.py
	$(BIN)/python benchmarks/bench_replay.py

sample: $(STAMP)
	$(BIN)/python scripts/make_sample_data.py --out data/sample

clean:
	rm -rf $(OUT) benchmarks/_work .pytest_cache
