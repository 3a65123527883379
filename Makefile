# bayesbrt: the two commands are `make demo` and `make test`; everything else builds on them.
# Needs only python3 (>= 3.11) and make: the virtual environment is created here.

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
OUT    ?= out

.PHONY: setup demo test lint format bench sample clean

# (re)install when the project's dependencies change
$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 11), "bayesbrt needs Python >= 3.11, found " + sys.version.split()[0]'
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -e '.[dev,dask]'
	@touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(BIN)/bayesbrt ingest data/sample/recorded_trackfiles --maps data/sample/maps --out $(OUT)/demo/ingest
	$(BIN)/bayesbrt build-bank --config configs/demo.toml --out $(OUT)/demo/bank
	$(BIN)/bayesbrt bank-info $(OUT)/demo/bank --plot $(OUT)/demo/bank_slice.png > $(OUT)/demo/bank_info.json
	@echo "demo: interactions in $(OUT)/demo/ingest, BRT bank in $(OUT)/demo/bank, slice figure $(OUT)/demo/bank_slice.png"

test: $(STAMP)
	$(BIN)/ruff check bayesbrt_cli tests benchmarks scripts
	$(BIN)/ruff format --check bayesbrt_cli tests benchmarks scripts
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check bayesbrt_cli tests benchmarks scripts

format: $(STAMP)
	$(BIN)/ruff format bayesbrt_cli tests benchmarks scripts
	$(BIN)/ruff check --fix bayesbrt_cli tests benchmarks scripts

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_ingest.py
	$(BIN)/python benchmarks/bench_reach.py

sample: $(STAMP)
	$(BIN)/python scripts/make_sample_data.py --out data/sample

clean:
	rm -rf $(OUT) benchmarks/_work .pytest_cache
