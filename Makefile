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
	@# the report's browser test runs in Debian's chromium (driven by playwright, which downloads no browser)
	@if ! command -v chromium >/dev/null 2>&1; then \
	  echo "installing the Debian package chromium (the report's browser test)"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; \
	fi
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q $(TORCH)
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $(STAMP)

# The main job: digitize the shipped example photo with the shipped PIFu model (trained
# by `recon train pifu`, docs/PIFU.md) and evaluate the mesh against the example's GT
# scan; then the data pipeline on data it generates in well under a minute: two
# synthetic clothed scans, their single-image renders, a short multi-view clip
# (ZJU-MoCap layout), and the shared stack on a scan (mesh field -> adaptive marching
# cubes -> Taubin smoothing) with its evaluation. Re-running skips finished items.
DEMO := out/demo
EXAMPLE := examples/digitize
demo: setup
	mkdir -p $(DEMO)
	$(BIN)/recon digitize $(EXAMPLE)/rgb.png --mask $(EXAMPLE)/mask.png --camera $(EXAMPLE)/camera.json \
	  -o $(DEMO)/digitized.ply --stats $(DEMO)/digitize.json --force
	$(BIN)/recon eval $(DEMO)/digitized.ply $(EXAMPLE)/scan.ply \
	  --json $(DEMO)/digitize_eval.json --heatmap $(DEMO)/digitize_heatmap.png --force
	$(BIN)/recon synth scans --count 2 --tiny -o $(DEMO)/scans
	$(BIN)/recon synth single-image $(DEMO)/scans -o $(DEMO)/single_image --yaw-step-deg 90 --resolutions 512
	$(BIN)/recon synth video --frames 4 --views 6 --train-views 4 --resolution 256 --tiny -o $(DEMO)/video --force
	$(BIN)/recon extract --field mesh:$(DEMO)/scans/scan_00000/scan.ply --resolution 256 --smooth taubin \
	  -o $(DEMO)/scan_00000_extracted.ply --stats $(DEMO)/extract.json --force
	$(BIN)/recon eval $(DEMO)/scan_00000_extracted.ply $(DEMO)/scans/scan_00000/scan.ply \
	  --json $(DEMO)/eval.json --heatmap $(DEMO)/heatmap.png --force

test: setup
	$(BIN)/python -m pytest -q

bench-extract: setup
	$(BIN)/recon bench extract --output-dir out/bench_extract --force

clean:
	rm -rf out .pytest_cache
