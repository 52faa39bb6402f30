# `make demo` and `make test` create .venv themselves.
# torch is installed first and pinned: an unpinned torch would pull a multi-GB CUDA build.
# GPU users: create .venv and install a CUDA build of torch into it first (see README);
# an importable torch is kept as it is.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
TORCH_VERSION ?= 2.13.0
STAMP := $(VENV)/.installed

.PHONY: demo demo-seeds test install bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -c "import torch" 2>/dev/null || $(BIN)/python -m pip install -q torch==$(TORCH_VERSION)
	$(BIN)/python -m pip install -q -e ".[test]"
	touch $@

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/evidence run configs/demo.yaml --out runs/demo --force
	@echo "open runs/demo/bundle/dossier.html (or dossier.pdf)"

# three retraining seeds of a smaller demo, then their aggregate bundle (data generated once)
demo-seeds: $(STAMP)
	$(BIN)/evidence run configs/demo_seeds.yaml --seeds 0 1 2 --out runs/demo-seeds --force
	@echo "open runs/demo-seeds/aggregate/dossier.html (each seed: runs/demo-seeds/seed-N/bundle)"

# every core (pytest-xdist); one process: $(BIN)/python -m pytest
test: $(STAMP)
	$(BIN)/python -m pytest -n auto

bench: $(STAMP)
	$(BIN)/python benchmarks/render.py

clean:
	rm -rf runs build *.egg-info
