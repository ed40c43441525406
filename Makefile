# Two entry points for a fresh machine: `make demo` and `make test`.
# Both create .venv on first use (and again whenever pyproject.toml changes).
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
# torch is pinned here, not in pyproject: this pin takes the local CPU build,
# a looser one pulls a multi-GB CUDA build.
TORCH  := torch==2.13.0

.PHONY: demo test lint bench-sim screenshot screenshot-live

$(STAMP): pyproject.toml
	@test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q $(TORCH)
	$(PY) -m pip install -q -e '.[train,dev,cluster]'
	@touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/ohsn up local --episodes 3

# The README picture of a recording (default the newest), taken headless: needs Debian's
# xvfb and mesa-vulkan-drivers. The X screen is larger than the window so that the pointer,
# at the screen's centre, hovers nothing; RUST_LOG=error keeps rerun's warnings (software
# rasterizer, Docker) out of the picture; the viewer renders at 2x, halved for the repo.
RRD    ?= $(lastword $(sort $(wildcard recordings/*.rrd)))
PNG    ?= docs/recording.png
screenshot: $(STAMP)
	@test -n "$(RRD)" || { echo "no recording in recordings/: run make demo first" >&2; exit 1; }
	RUST_LOG=error xvfb-run -a -s "-screen 0 3840x2160x24" $(VENV)/bin/rerun $(RRD) \
		--window-size 1600x900 --screenshot-to $(PNG)
	$(PY) -c 'import sys; from PIL import Image; im = Image.open(sys.argv[1]).convert("RGB"); \
		im.resize((im.width // 2, im.height // 2), Image.LANCZOS).save(sys.argv[1], optimize=True)' $(PNG)

# The README picture of the live view (`ohsn view` of a running `ohsn up local`), headless too.
screenshot-live: $(STAMP)
	tools/live_screenshot.sh docs/live_view.png

test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy
	$(PY) -m pytest

lint: $(STAMP)
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .
	$(VENV)/bin/mypy
