# tearsheet: the pipeline DAG and the user's entry points. `make help` lists the targets.
SHELL := /bin/bash
.DEFAULT_GOAL := help

SCENE ?= scenes/default.toml
NAME  := $(basename $(notdir $(SCENE)))
OUT   ?= build/$(NAME)
VENV  := .venv
PY    := $(VENV)/bin/python
# Apt packages the project needs: LLVM 19 for Mitsuba's CPU (llvm_*) variants (Debian 12's LLVM 15
# fails in Mitsuba 3.9 with "Cannot select fminimum"); SuiteSparse to build scikit-sparse (CHOLMOD)
# and a threaded OpenBLAS for it; SLURM and munge for `make farm ENGINE=slurm` and its integration test.
APT_PACKAGES := libllvm19 libsuitesparse-dev libopenblas0-pthread slurm-wlm munge

# Code each stage's outputs depend on, derived from the stage's imports (pipeline/stagedeps.py, no
# hand-kept lists): editing any file a stage's command imports reruns that stage and everything after it.
DEPS_PY    := $(if $(wildcard $(PY)),$(PY),python3)
SIM_SRC    := $(shell $(DEPS_PY) pipeline/stagedeps.py simulate)
TEX_SRC    := $(shell $(DEPS_PY) pipeline/stagedeps.py texture)
RENDER_SRC := $(shell $(DEPS_PY) pipeline/stagedeps.py render)
# Per-stage scene digests (pipeline.io.layout: OUT/digests/STAGE): each covers only the sections its
# stage reads and is rewritten only when it changes, so a [render] edit re-renders without simulating
# or baking, and a [texture] edit re-bakes and re-renders without simulating.
DIGEST     = $(OUT)/digests/$(1)
# Number of steps of the scene, read by the one scene parser (recursive '=': only run when used).
STEPS = $(shell $(PY) -m pipeline steps $(SCENE))
STEP_IDS = $(shell seq -f '%04g' 0 $(STEPS))

.PHONY: help setup setup-system setup-python lock test sim textures frames preview previews references bench farm clean

help: ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | sed -E 's/:.*## /\t/' | expand -t 14
	@echo "variables: SCENE=$(SCENE) OUT=$(OUT)"

setup: setup-system setup-python ## install system packages (apt-get) and the Python package into .venv/

setup-system: ## apt-get the system libraries (root, or sudo when available)
	@if ! command -v apt-get >/dev/null; then \
	  echo "setup: no apt-get here; install these yourself: $(APT_PACKAGES)"; \
	elif [ "$$(id -u)" = 0 ]; then \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $(APT_PACKAGES); \
	else \
	  sudo apt-get update -qq && sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $(APT_PACKAGES); \
	fi

setup-python: $(VENV)/.installed ## the Python package and its dependencies, editable, in .venv/

# Exact versions from the lock (requirements.lock, `make lock`), so every machine computes alike;
# PIP_CONSTRAINT also pins what the editable build itself installs. The lock used is kept beside
# the stamp, for the test that checks the installed versions against it.
LOCK        := requirements.lock
EXTRAS      := test,fast,plot,denoise,contact
LOCK_EXTRAS := test,fast,plot,denoise,contact
$(VENV)/.installed: pyproject.toml $(LOCK)
	python3 -m venv $(VENV)
	PIP_CONSTRAINT=$(CURDIR)/$(LOCK) $(PY) -m pip install -q --upgrade pip setuptools
	PIP_CONSTRAINT=$(CURDIR)/$(LOCK) $(PY) -m pip install -q -e '.[$(EXTRAS)]'
	cp $(LOCK) $(VENV)/installed.lock
	touch $@

lock: ## re-resolve the newest allowed versions into requirements.lock (then rerun tests, make references)
	@rm -rf build/lock && python3 -m venv build/lock/venv
	build/lock/venv/bin/python -m pip install -q --upgrade pip setuptools
	build/lock/venv/bin/python -m pip install -q '.[$(LOCK_EXTRAS)]'
	@{ echo "# Exact versions for \`make setup\` (pip constraints), made by \`make lock\` on Python $$(build/lock/venv/bin/python -c 'import platform; print(platform.python_version())')"; \
	   echo "# from pyproject.toml's ranges with the extras [$(LOCK_EXTRAS)]. A new lock can change output bytes:"; \
	   echo "# rerun make test and regenerate the image references (make references) in the same change."; \
	   build/lock/venv/bin/python -m pip freeze --all | grep -iv '^tearsheet[ =@]' | LC_ALL=C sort -f; } > build/lock/$(LOCK)
	mv build/lock/$(LOCK) $(LOCK)
	@rm -rf build/lock
	@echo "$(LOCK): $$(grep -vc '^#' $(LOCK)) pinned packages"

test: $(VENV)/.installed ## run the test suite
	$(PY) -m pytest -q

# --- per-stage digests of SCENE: checked when SCENE changes, their time changes only with their content ---
$(OUT)/digests/%: $(SCENE) | $(VENV)/.installed
	@$(PY) -m pipeline digest $(SCENE) --stage $* --write $@

# --- simulation: sequential, one stamp for all steps ---------------------------------------
$(OUT)/sim/.done: $(call DIGEST,simulate) $(SIM_SRC) | $(VENV)/.installed
	$(PY) -m pipeline simulate $(SCENE) --out $(OUT)

sim: $(OUT)/sim/.done ## simulate SCENE into OUT/sim/ (one PLY + cracks JSON per step)

# --- texture: one target per step (parallel with make -j) -----------------------------------
TEXTURES = $(foreach k,$(STEP_IDS),$(OUT)/tex/step_$(k)/manifest.json)
$(OUT)/tex/step_%/manifest.json: $(OUT)/sim/.done $(call DIGEST,texture) $(TEX_SRC)
	$(PY) -m pipeline texture $(SCENE) --step $* --out $(OUT)

textures: $(OUT)/sim/.done ## bake torn-edge ribbons and alpha maps, one job per step
	@$(MAKE) --no-print-directory $(TEXTURES)

# The manifests and digests are real targets: keep them even though frames reach them through a chain.
.PRECIOUS: $(OUT)/tex/step_%/manifest.json $(OUT)/digests/%

# --- render: one target per frame ---------------------------------------------------------------
FRAMES = $(foreach k,$(STEP_IDS),$(OUT)/frames/frame_$(k).exr)
$(OUT)/frames/frame_%.exr: $(OUT)/tex/step_%/manifest.json $(call DIGEST,render) $(RENDER_SRC)
	$(PY) -m render frame $(SCENE) --step $* --out $(OUT)

frames: $(OUT)/sim/.done ## render every step of SCENE to OUT/frames/frame_NNNN.exr
	@$(MAKE) --no-print-directory $(FRAMES)

preview: frames ## tonemapped PNGs, a contact sheet and an animation under OUT/preview/
	$(PY) -m render preview $(SCENE) --out $(OUT)

references: $(VENV)/.installed ## re-render the image-test references under tests/references/
	$(PY) -m render references

# --- render farm: the same jobs on SLURM, as an Open Job Description job, or with make -j ---------
ENGINE ?= local
FARM_FLAGS = $(if $(PARTITION),--partition $(PARTITION)) $(if $(TIME_LIMIT),--time-limit $(TIME_LIMIT)) \
             $(if $(CPUS_PER_TASK),--cpus-per-task $(CPUS_PER_TASK)) $(if $(MEM),--mem $(MEM)) \
             $(if $(RETRIES),--retries $(RETRIES)) $(if $(TIMEOUT),--timeout $(TIMEOUT)) \
             $(if $(filter 0 no,$(WAIT)),--no-wait)

farm: $(VENV)/.installed ## SCENE's jobs on ENGINE=local|slurm|openjd (PARTITION TIME_LIMIT CPUS_PER_TASK MEM RETRIES TIMEOUT WAIT=0)
	$(PY) -m farm run $(SCENE) --engine $(ENGINE) --out $(OUT) $(FARM_FLAGS)

# --- README previews: contact sheets of the example scenes, stills of the shots -----------------
PREVIEW_SCENES := default fibre formation mesh_independent ramp_grip multi_break drape shell_pull hand_tear trouser_test
PREVIEW_EVERY  := 5
# rendered at their own settings, not at preview quality (4 spp is too noisy on a hanging sheet)
PREVIEW_FULL   := drape shell_pull hand_tear trouser_test
# every step rendered, and the animation (GIF) copied beside the contact sheet
PREVIEW_ANIMATED := hand_tear
# the force plot (python -m pipeline plot) copied as docs/previews/<scene>_forces.png
PREVIEW_PLOTS  := trouser_test
# scene:step, rendered at the scene's own (full) settings
STILL_SHOTS    := closeup:12 backlit:40
previews: $(VENV)/.installed ## docs/previews/: contact sheets of the example scenes (every 5th step, preview quality but PREVIEW_FULL), stills of the shots
	@set -e; mkdir -p docs/previews; for s in $(PREVIEW_SCENES); do \
	  out=build/previews/$$s; rm -rf $$out; quality=--preview; every=$(PREVIEW_EVERY); \
	  case " $(PREVIEW_FULL) " in *" $$s "*) quality=;; esac; \
	  case " $(PREVIEW_ANIMATED) " in *" $$s "*) every=1;; esac; \
	  $(PY) -m pipeline simulate scenes/$$s.toml --out $$out > /dev/null; \
	  for k in $$(seq 0 $$every $$($(PY) -m pipeline steps scenes/$$s.toml)); do \
	    $(PY) -m pipeline texture scenes/$$s.toml --step $$k --out $$out > /dev/null; \
	    $(PY) -m render frame scenes/$$s.toml --step $$k --out $$out $$quality > /dev/null; \
	  done; \
	  $(PY) -m render preview scenes/$$s.toml --out $$out > /dev/null; \
	  cp $$out/preview/contact_sheet.png docs/previews/$$s.png; echo "docs/previews/$$s.png"; \
	  case " $(PREVIEW_ANIMATED) " in *" $$s "*) cp $$out/preview/animation.gif docs/previews/$$s.gif; \
	    echo "docs/previews/$$s.gif";; esac; \
	  case " $(PREVIEW_PLOTS) " in *" $$s "*) $(PY) -m pipeline plot scenes/$$s.toml --out $$out > /dev/null; \
	    cp $$out/plots/forces.png docs/previews/$${s}_forces.png; echo "docs/previews/$${s}_forces.png";; esac; \
	done
	@set -e; for shot in $(STILL_SHOTS); do \
	  s=$${shot%%:*}; k=$${shot##*:}; out=build/previews/$$s; rm -rf $$out; \
	  $(PY) -m pipeline simulate scenes/$$s.toml --out $$out > /dev/null; \
	  $(PY) -m pipeline texture scenes/$$s.toml --step $$k --out $$out > /dev/null; \
	  $(PY) -m render frame scenes/$$s.toml --step $$k --out $$out > /dev/null; \
	  $(PY) -m render preview scenes/$$s.toml --out $$out > /dev/null; \
	  cp $$out/preview/frame_$$(printf %04d $$k).png docs/previews/$$s.png; echo "docs/previews/$$s.png"; \
	done

bench: $(VENV)/.installed ## measure every stage: build/bench/results.{json,md} (QUICK=1: reduced set)
	$(PY) -m bench $(if $(filter-out 0,$(QUICK)),--quick,)

clean: ## remove OUT (the build folder of SCENE)
	rm -rf $(OUT)
