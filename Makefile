# mpcgen: `make demo` (the main job on the default robot) and `make test`.
# Both bootstrap .venv with the pinned versions in constraints.txt on first use.

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
OUT ?= out
TARGET ?= cortex-m4f

.PHONY: all venv $(VENV) test demo regenerate clean

all: test

$(STAMP): pyproject.toml constraints.txt
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip >/dev/null
	$(BIN)/python -m pip install -q -c constraints.txt -e '.[test]'
	@touch $(STAMP)

# `make venv` (or `make .venv`): create .venv and install the package editable with its test
# extras, at the versions pinned in constraints.txt; again after pyproject.toml or constraints.txt change.
venv $(VENV): $(STAMP)

# One BLAS thread: the offline tuning's small dense products are 3-4x faster that way on 2 cores.
test: $(STAMP)
	OPENBLAS_NUM_THREADS=1 $(BIN)/python -m pytest -q

demo: $(STAMP)
	$(BIN)/mpcgen generate --out $(OUT)/demo/pruning_robot
	$(BIN)/mpcgen simulate --seconds 10 --json $(OUT)/demo/simulate.json
	$(BIN)/mpcgen report --out $(OUT)/report

# Regenerate the committed solver for the default robot (a test checks it is up to date).
regenerate: $(STAMP)
	$(BIN)/mpcgen generate --out generated_c/pruning_robot

clean:
	rm -rf $(OUT) build .pytest_cache

# Feature fragments (cross-compilation and PIL, benchmarks, fuzzing, campaigns): mk/*.mk.
# They may use BIN, STAMP, OUT and TARGET from above.
-include $(wildcard mk/*.mk)
