# Two entry points: `make demo` and `make test` (lint, then pytest). Both build .venv themselves.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo lint test test-stress bench clean

$(STAMP): pyproject.toml constraints.txt Makefile
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	# torch first and pinned: the CPU build on this machine's disk, never a multi-GB CUDA build.
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -c constraints.txt -e '.[test,cluster,rl,camera]'
	# pyrealsense2 (the camera extra) loads the system's libusb-1.0: Debian's libusb-1.0-0, got here as root.
	@/sbin/ldconfig -p 2>/dev/null | grep -q libusb-1.0.so.0 || \
		if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
			apt-get update -qq && apt-get install -y -qq libusb-1.0-0; \
		else echo "make: pyrealsense2 needs libusb-1.0: sudo apt-get install libusb-1.0-0 (or your system's libusb 1.0)"; fi
	touch $(STAMP)

demo: $(STAMP)
	MUJOCO_GL=egl $(VENV)/bin/dualarm demo --out demo_out

# ruff's rules and mypy's strictness are in pyproject.toml ([tool.ruff], [tool.mypy]); no ruff format check
# (why: the comment at [tool.ruff]).
lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy

test: lint
	MUJOCO_GL=egl $(PY) -m pytest

# The hardware and deploy tests N times over (make test-stress N=20): their threads, ptys and signals show
# a race only now and then; the first failing round stops it.
N ?= 5
test-stress: $(STAMP)
	@for i in $$(seq 1 $(N)); do \
		echo "test-stress: round $$i of $(N)"; \
		MUJOCO_GL=egl $(PY) -m pytest tests/hardware || { echo "test-stress: round $$i of $(N) failed"; exit 1; }; \
	done; \
	echo "test-stress: all $(N) rounds passed"

bench: $(STAMP)
	$(VENV)/bin/dualarm bench

clean:
	rm -rf $(VENV) demo_out .pytest_cache
