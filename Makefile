# Set-up and entry points. `make reproduce` runs the main job, `make test` the test suite; both
# create the virtual environment .venv and install the project with the pinned constraints.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
OUT ?= results

.PHONY: install reproduce test lint format clean

$(BIN)/mybot: pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet -c constraints.txt -e ".[rl,dev,minari]"
	touch $@

install: $(BIN)/mybot

reproduce: install
	$(BIN)/mybot reproduce --out $(OUT)

test: install
	$(BIN)/pytest

lint:
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format:
	$(BIN)/ruff check --fix .
	$(BIN)/ruff format .

clean:
	rm -rf $(VENV) build *.egg-info
