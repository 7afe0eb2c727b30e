# Quick start:  make demo   (set up, synthesise a recording at 2 m, track it, fuse the face, export)
#               make test   (set up, then run the tests)
SHELL := /bin/bash
VENV  := .venv
BIN   := $(VENV)/bin
OUT   ?= out/demo

# The face model: $FACERECON_ICT_DIR if set, else the copy beside the project when present.
ICT_ZIP := $(abspath ../shared/ict-facekit/ICT-FaceKit-master.zip)
ifeq ($(origin FACERECON_ICT_DIR), undefined)
  ifneq ($(wildcard $(ICT_ZIP)),)
    export FACERECON_ICT_DIR := $(ICT_ZIP)
  endif
endif

.PHONY: setup demo test lint clean

setup:
	@bash scripts/bootstrap.sh

demo: setup
	$(BIN)/facerecon synth --config demo --out $(OUT)/recording --preview $(OUT)/contact_sheet.png
	$(BIN)/facerecon run $(OUT)/recording --out $(OUT)/run
	@echo "demo: recording $(OUT)/recording (contact sheet $(OUT)/contact_sheet.png); in $(OUT)/run:"
	@echo "  track.json, depth_filtered/, mesh/face.{ply,obj,glb}, rig.glb, animation.csv"

test:
	@bash scripts/bootstrap.sh test
	$(BIN)/python -m pytest

lint: setup
	$(BIN)/ruff check . && $(BIN)/ruff format --check .

clean:
	rm -rf out .pytest_cache
