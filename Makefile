# Two commands for a newcomer: `make demo` (the whole pipeline on the embedded demo data) and
# `make test` (the test suite). Both create ./.venv and install mov3d from this checkout.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
WORK   ?= mov3d-work
# a second `make demo` continues the finished tiny pretraining run instead of refusing to overwrite it
RESUME  = $(if $(wildcard $(WORK)/runs/pretrain-tiny/checkpoints/last.pt),--resume,)
FT_RESUME = $(if $(wildcard $(WORK)/runs/finetune-tiny/checkpoints/last.pt),--resume,)
DEMO_TASKS = reach-v3,button-press-v3

.PHONY: demo test install clean docs

$(BIN)/.mov3d-installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	# the CPU build, from the local wheel: a bare `torch` would pull a multi-GB CUDA build
	$(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -e '.[test,ray]'
	touch $@

install: $(BIN)/.mov3d-installed

demo: install
	$(BIN)/mov3d build demo --work $(WORK)
	$(BIN)/mov3d train pretrain --work $(WORK) --config pretrain_tiny --out $(WORK)/runs/pretrain-tiny $(RESUME)
	$(BIN)/mov3d demos generate --sim metaworld --tasks $(DEMO_TASKS) --episodes 4 --out $(WORK)/demos
	$(BIN)/mov3d train finetune --config finetune_tiny --demos $(WORK)/demos \
	    --encoder $(WORK)/runs/pretrain-tiny/encoder.safetensors --out $(WORK)/runs/finetune-tiny $(FT_RESUME)
	$(BIN)/mov3d eval --sim metaworld --policy $(WORK)/runs/finetune-tiny --tasks $(DEMO_TASKS) --episodes 4 \
	    --out $(WORK)/eval
	$(BIN)/mov3d stats --work $(WORK)

test: install
	$(BIN)/python -m pytest -q

docs: install
	$(BIN)/python -m mov3d.docs_cli > docs/cli.md

clean:
	rm -rf $(WORK)
