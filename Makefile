# recon: set up, run the demo, run the tests.  `make demo` / `make test`.
# Setup is idempotent: a second run only re-installs when setup.cfg changed.

PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.stamp-setup
# The CPU wheel of torch lies on this kind of machine; an unpinned torch would pull
# a multi-GB CUDA build.
TORCH  ?= torch==2.13.0

.PHONY: setup demo test bench-extract clean

setup: $(STAMP)

$(STAMP): setup.cfg pyproject.toml
	@# open3d needs libusb at import time.
	@if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then \
	  echo "installing the Debian package libusb-1.0-0 (needed by open3d)"; \
	  apt-get update -qq && apt-get install -y -qq libusb-1.0-0 >/dev/null; \
	fi
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q $(TORCH)
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $(STAMP)

# The main job on shipped default data: extract a watertight mesh of the built-in
# stick figure with adaptive marching cubes and write it with its stats record.
demo: setup
	mkdir -p out/demo
	$(BIN)/recon extract --field capsules --resolution 256 --smooth taubin \
	  -o out/demo/capsules.ply --stats out/demo/capsules.json --force

test: setup
	$(BIN)/python -m pytest -q

bench-extract: setup
	$(BIN)/recon bench extract --output-dir out/bench_extract --force

clean:
	rm -rf out .pytest_cache
