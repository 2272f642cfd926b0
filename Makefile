# selector-bench: every target creates the virtual environment from the pinned lock on first use.
# `make help` lists the targets.

PYTHON_SYS ?= python3
VENV       := .venv
PY         := $(VENV)/bin/python
STAMP      := $(VENV)/.installed
QC_VENV    := .venv-qc
QC_STAMP   := $(QC_VENV)/.installed
LAYOUT     ?= paper
OUT        ?= build/$(LAYOUT)
STRATEGY   ?= all
# The operating regime (a preset of bench/drive/regimes.yaml): what `make data` records and what
# `make train` trains and where. `make bench-run` drives in REGIMES (comma-separated: every preset
# one after the other, the report sets them side by side); REGIME=x alone drives x only.
ifeq ($(origin REGIME),undefined)
REGIMES    ?= robust,paper
else
REGIMES    ?= $(REGIME)
endif
REGIME     ?= robust
DATA       ?= build/data/$(REGIME)
WEIGHTS    ?= nets/weights/$(REGIME)
PILOT      ?= nets
# Extra `python -m bench record` / `python -m nets.train` arguments, e.g. RECORD_ARGS="--frames-per-behavior 500".
RECORD_ARGS ?=
TRAIN_ARGS ?=
# Extra pytest arguments, e.g. `make test PYTEST_ARGS="-k planner -x"`.
PYTEST_ARGS ?=
# Extra `python -m bench eval` arguments, e.g. `make eval EVAL_ARGS="--routes 5 --ablations"`.
EVAL_ARGS ?=
ECU_C_OUT ?= build/ecu_c
ONNX_OUT  ?= build/onnx
# Extra `python -m bench ecu-check` arguments; default: our emulator on a fresh host-local bus.
# A real ECU: make ecu-check ECU_CHECK_ARGS="-i socketcan -c can0 --clock realtime"
ECU_CHECK_ARGS ?= --spawn-emulator

.DEFAULT_GOAL := help
.PHONY: help venv test bench-run data train onnx eval ecu-c ecu-check render xodr qc benchmark clean vcan

help: ## list the targets
	@echo "selector-bench targets (variables: LAYOUT=$(LAYOUT), OUT=$(OUT), STRATEGY=$(STRATEGY), PILOT=$(PILOT);"
	@echo "  bench-run drives REGIMES=$(REGIMES) (REGIME=x alone: x only); data, train, onnx use REGIME=$(REGIME)):"
	@grep -E '^[a-z][a-zA-Z_-]*:.*## ' $(MAKEFILE_LIST) | sed -E 's/:.*## /\t/' | awk -F'\t' '{printf "  make %-12s %s\n", $$1, $$2}'

$(STAMP): requirements.txt pyproject.toml
	@echo ">> creating $(VENV) from requirements.txt (first use only)"
	$(PYTHON_SYS) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements.txt
	@# The project itself, editable (the `selector-bench` command too): the lock's setuptools
	@# builds it, so nothing is downloaded. A venv from before this step had a .pth instead.
	$(PY) -c "import pathlib, site; pathlib.Path(site.getsitepackages()[0], 'selector_bench.pth').unlink(missing_ok=True)"
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
	@touch $@

$(QC_STAMP): requirements-qc.txt
	@echo ">> creating $(QC_VENV) for the ASAM OpenDRIVE checker (first use only)"
	$(PYTHON_SYS) -m venv $(QC_VENV)
	$(QC_VENV)/bin/python -m pip install --quiet --disable-pip-version-check -r requirements-qc.txt
	@touch $@

venv: $(STAMP) ## create the bench's virtual environment (.venv)

test: $(STAMP) $(QC_STAMP) ## run the whole test suite (also creates .venv-qc for the ASAM checker)
	$(PY) -m pytest $(PYTEST_ARGS)

bench-run: $(STAMP) ## the main job: LAYOUT's route driven in every preset of REGIMES (robust,paper) by its networks, every STRATEGY over the CAN bus, reports in OUT
	$(PY) -m bench run --layout $(LAYOUT) --out $(OUT) --strategy $(STRATEGY) --pilot $(PILOT) --regime $(REGIMES)

data: $(STAMP) ## record the behaviour networks' datasets of REGIME into DATA (build/data/REGIME) with the expert driver (~4 min on 2 cores)
	$(PY) -m bench record --regime $(REGIME) --out $(DATA) $(RECORD_ARGS)

train: $(STAMP) ## train the four behaviour networks from DATA into WEIGHTS (nets/weights/REGIME, the shipped weights)
	$(PY) -m nets.train --data $(DATA) --out $(WEIGHTS) $(TRAIN_ARGS)

onnx: $(STAMP) ## the behaviour networks of WEIGHTS as ONNX (one file each + stacked.onnx, with their metadata) into ONNX_OUT, checked against torch
	$(PY) -m nets.export_onnx --weights $(WEIGHTS) --out $(ONNX_OUT) --stacked --check

eval: $(STAMP) ## the evaluation campaign: seeded routes on several layouts, every strategy, in parallel (build/eval)
	$(PY) -m bench eval $(EVAL_ARGS)

ecu-c: $(STAMP) ## the actuator ECU's C codec from the DBC (cantools + E2E helpers in C) into ECU_C_OUT
	$(PY) -m can_dbc.generate_c --out $(ECU_C_OUT)

ecu-check: $(STAMP) ## ECU conformance suite R1..R12 (our emulator by default; ECU_CHECK_ARGS for a real ECU)
	$(PY) -m bench ecu-check $(ECU_CHECK_ARGS)

render: $(STAMP) ## top-down PNG of LAYOUT into OUT
	$(PY) -m track_tiles render $(LAYOUT) -o $(OUT)/$(LAYOUT).png

xodr: $(STAMP) ## OpenDRIVE map of LAYOUT into OUT
	$(PY) -m track_tiles xodr $(LAYOUT) -o $(OUT)/$(LAYOUT).xodr

qc: $(STAMP) $(QC_STAMP) ## run ASAM's OpenDRIVE checker on every shipped layout
	$(PY) -m track_tiles qc --all

benchmark: $(STAMP) ## print the benchmark figures (planner, plant, camera, expert run, CAN loop, real-time shield, networks, selector cycle, E2E, lockstep loop before/now, campaign engines; ~15 min)
	$(PY) -m bench.benchmarks.route_query
	$(PY) -m bench.benchmarks.plant_speed
	$(PY) -m bench.benchmarks.expert_run
	$(PY) -m bench.benchmarks.can_loop
	$(PY) -m bench.benchmarks.realtime_shield
	$(PY) -m bench.benchmarks.nets_speed
	$(PY) -m bench.benchmarks.selector_cycle
	$(PY) -m bench.benchmarks.e2e_profile
	$(PY) -m bench.benchmarks.lockstep
	$(PY) -m bench.benchmarks.campaign_engines

clean: ## remove build outputs and caches (keeps the virtual environments)
	rm -rf build .pytest_cache .hypothesis

VCAN ?= vcan0
SUDO ?= $(shell [ "$$(id -u)" = 0 ] || echo sudo)

vcan: ## create and bring up the SocketCAN interface VCAN (default vcan0; Linux, sudo): the bench's default bus
	@if ip link show $(VCAN) >/dev/null 2>&1; then \
	    echo ">> $(VCAN) exists"; \
	else \
	    echo ">> creating $(VCAN)"; \
	    { $(SUDO) modprobe vcan && $(SUDO) ip link add dev $(VCAN) type vcan; } || { \
	        echo "could not create $(VCAN) (no vcan kernel module?); the bench falls back to the host-local bus"; exit 1; }; \
	fi
	@ip link show $(VCAN) | grep -q '[<,]UP[,>]' || $(SUDO) ip link set up $(VCAN)
	@ip -details link show $(VCAN)
	@echo ">> $(VCAN) is up; check what the bench will use: .venv/bin/python -m bench bus"
