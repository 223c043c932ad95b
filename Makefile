# balbot: every target creates the virtual environment on first use.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
BALBOT := $(VENV)/bin/balbot
BUILD  := build
PORT   ?= /dev/ttyACM0
# A pip constraints file of tested versions (CI: .ci/constraints.txt); empty = newest allowed.
CONSTRAINTS ?=
PIP_C  := $(if $(CONSTRAINTS),-c $(abspath $(CONSTRAINTS)))

.PHONY: all sim paper test bench firmware protocol target-check flash emulate fuzz lint clean wheel-check

all: test

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip $(PIP_C)
	$(PY) -m pip install -q -e '.[dev,cluster]' $(PIP_C)
	touch $@

# Main job: the paper's circle, SMC, 30 s; plot and metrics in build/sim/.
sim: $(VENV)/.installed
	@mkdir -p $(BUILD)/sim
	$(BALBOT) sim --trajectory circle --duration 30 --controller smc \
		--plot $(BUILD)/sim/circle.png --json $(BUILD)/sim/circle.json

# The paper's four simulations on the C firmware + plant, SMC and LQR: figures + table.
paper: $(VENV)/.installed
	$(BALBOT) paper --out $(BUILD)/paper

test: $(VENV)/.installed
	$(PY) -m ruff check balbot codegen common host hil cli tests
	$(PY) -m pytest -q

bench: $(VENV)/.installed
	@mkdir -p $(BUILD)
	$(PY) -m tests.bench --out $(BUILD)/bench.json

firmware: $(VENV)/.installed
	$(BALBOT) gen --out $(BUILD)/firmware

# After an edit of codegen/protocol.toml: render the Python codec's message module again
# (common/protocol_messages.py; the C side is rendered into build/ by every build).
protocol: $(VENV)/.installed
	$(PY) -c "from balbot.codegen import protocol; from balbot.codegen.protocol.emit_py \
	import write_module; print(write_module(protocol.load()))"
	$(PY) -m balbot.codegen.xm430
	$(PY) -m balbot.codegen.emu_faults

target-check: $(VENV)/.installed
	$(PY) -m pytest -q -m target

flash: $(VENV)/.installed
	$(BALBOT) flash --port $(PORT)

emulate: $(VENV)/.installed
	$(BALBOT) emulate --speed 1

fuzz: $(VENV)/.installed
	$(PY) -m balbot.hil.fuzz --runs 200000 --out $(BUILD)/fuzz

# The wheel, installed into a fresh venv outside the checkout, runs gen/sim/emulate.
wheel-check:
	CONSTRAINTS=$(CONSTRAINTS) PYTHON=$(PYTHON) .ci/wheel-check

lint: $(VENV)/.installed
	$(PY) -m ruff check balbot codegen common host hil cli tests

clean:
	rm -rf $(BUILD)
