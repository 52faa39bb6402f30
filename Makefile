# `make demo` and `make test` create .venv themselves.
# torch is installed first and pinned: an unpinned torch would pull a multi-GB CUDA build.
# GPU users: create .venv and install a CUDA build of torch into it first (see README);
# an importable torch is kept as it is.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
TORCH_VERSION ?= 2.13.0
STAMP := $(VENV)/.installed

.PHONY: demo test install bench clean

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

test: $(STAMP)
	$(BIN)/python -m pytest

bench: $(STAMP)
	$(BIN)/python benchmarks/render.py

clean:
	rm -rf runs build *.egg-info
