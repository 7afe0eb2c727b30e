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

.PHONY: setup demo test lint clean bench-batch

setup:
	@bash scripts/bootstrap.sh

# With no face model configured, ICT-FaceKit is cloned into the cache; offline, the demo runs
# on the procedural stand-in (configs/demo-procedural.yaml) and says so.
demo: setup
	@$(BIN)/facerecon fetch-model -q; rc=$$?; \
	if [ $$rc -eq 0 ]; then cfg=demo; elif [ $$rc -eq 3 ]; then cfg=demo-procedural; else exit $$rc; fi; \
	set -x; \
	$(BIN)/facerecon synth --config $$cfg --out $(OUT)/recording --overwrite --preview $(OUT)/contact_sheet.png && \
	$(BIN)/facerecon run $(OUT)/recording --config $$cfg --out $(OUT)/run
	@echo "demo: recording $(OUT)/recording (contact sheet $(OUT)/contact_sheet.png); in $(OUT)/run:"
	@echo "  track.json, depth_filtered/, mesh/face.{ply,obj,glb}, rig.glb, animation.csv,"
	@echo "  animation_livelink.csv, report.html, viewer.html, run.rrd"

test:
	@bash scripts/bootstrap.sh test
	$(BIN)/python -m pytest

# Ray may only use loopback here: the batch benchmark runs in a network namespace of its own.
bench-batch: setup
	unshare --net sh -c 'ip link set lo up && $(BIN)/facerecon bench batch --out out/bench'

lint: setup
	$(BIN)/ruff check . && $(BIN)/ruff format --check .

clean:
	rm -rf out .pytest_cache
