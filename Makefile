# Set-up and entry points. `make reproduce` runs the main job, `make test` the test suite; both
# create the virtual environment .venv and install the project with the pinned constraints.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
OUT ?= results
DOCS_RESULTS ?= results/docs
COMPARE ?=
TUNE ?=
TUNE_FAMILY ?=
SCALING ?=
SCRATCH ?=
ROBUSTNESS ?=

.PHONY: install system-packages reproduce docs test lint format clean

# After pip, the warm-up compiles the numba kernels of `mybot reference`, `ddp` and `reproduce`
# into numba's cache (tens of seconds, once), so that their first run only loads them.
$(BIN)/mybot: pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet -c constraints.txt -e ".[rl,dev,zoo,minari,cluster,tune]"
	$(BIN)/python -m mybot.experiments.warm_up
	touch $@

install: $(BIN)/mybot

# Xvfb, the virtual display of the "human" render-mode test (Debian's xvfb; needs root).
system-packages:
	@command -v Xvfb >/dev/null || { [ "$$(id -u)" = 0 ] && apt-get update -qq && \
		DEBIAN_FRONTEND=noninteractive apt-get install -y -qq xvfb >/dev/null; } || \
		echo "note: Xvfb missing and not root; the human render-mode test will skip"

reproduce: install
	$(BIN)/mybot reproduce --out $(OUT)

# docs/results.md's tables and docs/figures from fresh runs; COMPARE=dir takes a finished
# compare study (`python -m mybot.experiments.studies.compare --out dir`) too, TUNE=dir and
# TUNE_FAMILY=dir finished `mybot tune --out dir` runs, SCALING, SCRATCH and ROBUSTNESS finished
# scaling, scratch and robustness studies (they take minutes, so they are not rerun here).
docs: install
	$(BIN)/mybot reproduce --out $(DOCS_RESULTS)/reproduce
	$(BIN)/python -m mybot.experiments.studies.w3_sweep --out $(DOCS_RESULTS)/sweep
	$(BIN)/mybot viapoint --out $(DOCS_RESULTS)/viapoint
	$(BIN)/python docs/results_blocks.py --results $(DOCS_RESULTS) $(if $(COMPARE),--compare $(COMPARE)) \
		$(if $(TUNE),--tune $(TUNE)) $(if $(TUNE_FAMILY),--tune-family $(TUNE_FAMILY)) \
		$(if $(SCALING),--scaling $(SCALING)) $(if $(SCRATCH),--scratch $(SCRATCH)) \
		$(if $(ROBUSTNESS),--robustness $(ROBUSTNESS))

# One worker per core (pytest-xdist), each taking whole test files, so a module's fixtures run
# once.
test: install system-packages
	$(BIN)/pytest -n auto --dist loadfile --durations=15

lint:
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format:
	$(BIN)/ruff check --fix .
	$(BIN)/ruff format .

clean:
	rm -rf $(VENV) build *.egg-info
