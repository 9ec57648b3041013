# The two commands of the README: `make run` and `make test`. Both set up what is missing and nothing else:
# Debian packages (installed with apt-get when run as root, listed otherwise), then .venv with the project
# installed in editable mode (torch pinned by constraints.txt). A second run finds everything in place
# and installs nothing. `make test` checks the code with ruff before the tests run.
SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# python3-venv makes the venv; the rest is what Qt's xcb plugin, Xvfb (GUI tests) and EGL off-screen
# rendering need (see ../shared/docs/stack-notes.md)
DEBS := python3 python3-venv xvfb xauth libxcb-icccm4 libxcb-keysyms1 libgl1 libegl1 libgl1-mesa-dri \
        libegl-mesa0 libglx-mesa0 libxkbcommon-x11-0 libxcb-cursor0 libfontconfig1 libdbus-1-3
SAMPLE := resources/samples/human_9.off
export XDG_CACHE_HOME ?= $(CURDIR)/.cache
export VTK_DEFAULT_OPENGL_WINDOW ?= vtkEGLRenderWindow
# temporary files (pytest's tmp_path, tempfile, xvfb-run's) stay in the repository, never in /tmp
export TMPDIR := $(CURDIR)/.tmp
$(shell mkdir -p $(TMPDIR))

.PHONY: run test setup debs screenshots bench

$(STAMP): pyproject.toml constraints.txt
	@test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install --quiet -c constraints.txt -e '.[train,dev]'
	@touch $(STAMP)

setup: $(STAMP)

debs:
	@missing=""; for p in $(DEBS); do \
	  dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q "install ok installed" || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = 0 ]; then echo "installing Debian packages:$$missing"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $$missing >/dev/null; \
	  else echo "missing Debian packages (run as root, or: sudo apt-get install$$missing)"; fi; \
	fi

run: debs setup
	@if [ -z "$$DISPLAY" ] && [ -z "$$WAYLAND_DISPLAY" ]; then \
	  echo "no display available: running the headless job instead (out/sample_labelled.ply, out/sample.png)"; \
	  $(VENV)/bin/sfcn demo $(SAMPLE) --out out; \
	else $(VENV)/bin/sfcn-viewer $(SAMPLE); fi

test: debs setup
	$(PY) -m ruff check .
	$(PY) -m pytest -q

screenshots: debs setup
	xvfb-run -a -s "-screen 0 1600x1000x24 -nolisten unix" $(PY) -m app.screenshots out/screenshots

bench: setup
	@for f in bench/bench_*.py; do echo "== $$f"; $(PY) $$f || exit 1; done
