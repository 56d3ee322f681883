# hoconv developer targets.
#
#   make setup    system library (libusb for open3d), pip install -e '.[test]', npm ci --prefix tests/js
#   make test     setup, then the test suite (python -m pytest)
#   make demo     setup, then the main job (hoconv demo: every example converted, previews, figures)
#                 and a range-of-motion clip + contact sheet per hand rig, all in out/
#   make golden   regenerate tests/golden/ (review the diff before committing)
#   make bench    the copy benchmark against gltf-transform (benchmarks/results/)
#
# Variables: PYTHON (interpreter, default python3 or python), OUT (demo folder, default out),
# DEMO_RIGS (space-separated rig names; default: every rig 'hoconv rigs' lists),
# PYTEST_ARGS (extra pytest arguments), FORCE_SETUP=1 (redo pip / npm even if up to date).

SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
.DEFAULT_GOAL := help

PYTHON ?= $(shell command -v python3 >/dev/null 2>&1 && echo python3 || echo python)
HOCONV := $(PYTHON) -m hoconv
OUT ?= out
DEMO_RIGS ?=
PYTEST_ARGS ?=
STAMPS := build/.stamps
NODE_STAMP := tests/js/node_modules/.package-lock.json
PIP_STAMP := $(STAMPS)/pip-install

ifeq ($(FORCE_SETUP),1)
$(shell rm -f $(PIP_STAMP) $(NODE_STAMP))
endif

.PHONY: help setup setup-system test demo golden bench clean

help:
	@sed -n 's/^#   //p' $(firstword $(MAKEFILE_LIST))

setup: setup-system $(PIP_STAMP) $(NODE_STAMP)
	@# byte-compiled as an install would be (an editable checkout under PYTHONDONTWRITEBYTECODE
	@# otherwise compiles hoconv from source at every start: 0.12 s of each conversion)
	@$(PYTHON) -m compileall -q hoconv plugins >/dev/null

# open3d needs libusb-1.0 at import time; apt-get update only if the install cannot find it
setup-system:
	@if dpkg -s libusb-1.0-0 >/dev/null 2>&1 \
	    || $(PYTHON) -c 'import ctypes.util, sys; sys.exit(0 if ctypes.util.find_library("usb-1.0") else 1)' 2>/dev/null; then \
	  :; \
	elif [ "$$(id -u)" != 0 ]; then \
	  echo "make setup: libusb-1.0 is missing and you are not root: skipping 'apt-get install -y libusb-1.0-0' (open3d needs it; run 'sudo apt-get install -y libusb-1.0-0')" >&2; \
	elif ! command -v apt-get >/dev/null 2>&1; then \
	  echo "make setup: libusb-1.0 is missing and there is no apt-get: install libusb-1.0 with your package manager" >&2; \
	else \
	  echo "make setup: installing libusb-1.0-0"; \
	  DEBIAN_FRONTEND=noninteractive apt-get install -y libusb-1.0-0 >/dev/null 2>&1 \
	    || { apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y libusb-1.0-0; }; \
	fi

$(PIP_STAMP): pyproject.toml
	$(PYTHON) -m pip install -e '.[test]'
	@mkdir -p $(STAMPS) && touch $@

$(NODE_STAMP): tests/js/package.json tests/js/package-lock.json
	@command -v npm >/dev/null 2>&1 || { echo "make setup: npm not found: install Node.js >= 18 (with npm)" >&2; exit 1; }
	npm ci --prefix tests/js --no-audit --no-fund
	@test -f $@ && touch $@

test: setup
	$(PYTHON) -m pytest $(PYTEST_ARGS)

demo: setup
	@mkdir -p $(OUT)
	$(HOCONV) demo -o $(OUT)
	@rigs="$(DEMO_RIGS)"; \
	if [ -z "$$rigs" ]; then \
	  rigs=$$($(HOCONV) rigs --json | $(PYTHON) -c 'import json, sys; print(" ".join(r["name"] for r in json.load(sys.stdin)))'); \
	fi; \
	if [ -z "$$rigs" ]; then echo "make demo: no hand rigs ('hoconv rigs' lists none)" >&2; exit 1; fi; \
	for rig in $$rigs; do \
	  echo "+ hoconv rig rom $$rig $(OUT)/$${rig}_rom.glb"; \
	  $(HOCONV) rig rom "$$rig" "$(OUT)/$${rig}_rom.glb"; \
	  echo "+ hoconv preview $(OUT)/$${rig}_rom.glb -o $(OUT)/$${rig}_rom.png"; \
	  $(HOCONV) preview "$(OUT)/$${rig}_rom.glb" -o "$(OUT)/$${rig}_rom.png"; \
	done

golden: setup
	HOCONV_UPDATE_GOLDEN=1 $(PYTHON) -m pytest tests/test_golden.py $(PYTEST_ARGS)

bench: setup
	$(PYTHON) benchmarks/copy_vs_gltf_transform.py

clean:
	rm -rf $(STAMPS) .pytest_cache benchmarks/results/*.tmp
