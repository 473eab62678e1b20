# Two commands do all set-up: `make run` and `make test`. Each creates
# .venv from pyproject.toml when it is missing or older than pyproject.toml.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test lint typecheck pytest dialect bench bytecode clean

$(STAMP): pyproject.toml
	$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "Python >= 3.11 is needed")'
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev,analysis,sweep]'
	# MAVProxy without the map/3-D stack it declares (see pyproject.toml).
	$(BIN)/python -m pip install --quiet --no-deps 'MAVProxy==1.8.75'
	$(MAKE) --no-print-directory bytecode
	touch $(STAMP)

# Bytecode of the project's own modules, written even where PYTHONDONTWRITEBYTECODE is
# set: without it every companion process compiles the 1.8 MB generated dialect again
# (0.3 s and ~80 MB that stay resident). A module edited later is recompiled at import.
bytecode:
	$(BIN)/python -m compileall -q mavlink_dialect companion sitl_plant formation

run: $(STAMP)
	$(BIN)/formation run configs/case1.yaml --lockstep

test: lint typecheck pytest

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: $(STAMP)
	$(BIN)/mypy

pytest: $(STAMP)
	$(BIN)/pytest

# Regenerate mavlink_dialect/generated/ from mavlink_dialect/formation.xml.
dialect: $(STAMP)
	$(BIN)/python -m mavlink_dialect.generate
	$(MAKE) --no-print-directory bytecode

bench: $(STAMP)
	$(BIN)/formation bench

clean:
	rm -rf $(VENV) .mypy_cache .pytest_cache .ruff_cache
