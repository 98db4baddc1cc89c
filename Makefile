# breadcrumb: `make demo` runs the main job, `make test` runs every check CI runs.
# Both install what they need first (idempotently: nothing is installed twice).

SHELL := /bin/bash
# A failed command on the left of a pipe (`bench | tee`) fails the recipe.
.SHELLFLAGS := -o pipefail -c
CARGO ?= cargo
APT_PACKAGES := libopencv-dev clang libclang-dev pkg-config python3-venv
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
BIN := $(or $(CARGO_TARGET_DIR),target)/release/breadcrumb

.PHONY: demo test deps system-deps toolchain test-venv bench bench-python clean

deps: system-deps toolchain

system-deps:
	@missing=""; \
	for p in $(APT_PACKAGES); do \
	  dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q "ok installed" || missing="$$missing $$p"; \
	done; \
	if [ -n "$$missing" ]; then \
	  echo "installing:$$missing"; \
	  $(SUDO) apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq --no-install-recommends $$missing; \
	fi

toolchain:
	@command -v $(CARGO) >/dev/null || { echo "cargo not found: install Rust with rustup first"; exit 1; }
	@$(CARGO) fmt --version >/dev/null 2>&1 || rustup component add rustfmt
	@$(CARGO) clippy --version >/dev/null 2>&1 || rustup component add clippy

# The independent implementations the tests check against (a venv, made once): pymavlink plays
# the autopilot for the MAVLink link's tests. Pinned, so a release on PyPI changes nothing here.
PYTEST := .venv-test/bin/python
test-venv:
	@$(PYTEST) -c "import pymavlink, serial" 2>/dev/null || { python3 -m venv .venv-test && $(PYTEST) -m pip install -q pymavlink==2.4.50 pyserial==3.5; }

test: deps test-venv
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --workspace --all-targets --locked -- -D warnings
	@# The whole-graph tests start the service binaries: build them first (same profile).
	$(CARGO) build --workspace --bins --locked
	$(CARGO) test --workspace --locked

demo: deps
	$(CARGO) build --release --locked --workspace --bins
	@echo "== breadcrumb demo: the whole service graph builds pyramid:5,3,1 (35 blocks, 3 markers) in the simulated world"
	@echo "   sim, camera (1440 x 1080 fisheye render), detector, noise, fusion, bookkeeping, planner, mission"
	$(BIN) demo --pretty --structure pyramid:5,3,1 --markers 3 --radius 1.5 --report demo-report.json
	@echo "== report: demo-report.json, drawing: demo-report.svg"
	@echo "== The assembly planner: the paper's Table I on a 200-block pyramid, 3 markers"
	$(BIN) sweep --structure pyramid:10,8,6 --markers 3 --radius 1.0,1.5,2.0,2.5

# Python with OpenCV for the authors' baseline (a venv, made once).
PYBENCH := .venv-bench/bin/python
bench-python:
	@$(PYBENCH) -c "import cv2" 2>/dev/null || { python3 -m venv .venv-bench && $(PYBENCH) -m pip install -q opencv-python-headless numpy; }

bench: deps bench-python
	@# The binaries first: the loop bench runs them.
	$(CARGO) build --release --locked --workspace --bins
	$(CARGO) bench -p breadcrumb-benches
	mkdir -p docs/bench
	@# Each result replaces the committed one only once its run has succeeded.
	$(BIN) bench --pretty --python $(PYBENCH) --svg docs/bench/hop_latency.svg > docs/bench/bench.json.new
	mv docs/bench/bench.json.new docs/bench/bench.json && cat docs/bench/bench.json
	$(BIN) bench --pretty --python $(PYBENCH) --cpu-latency off > docs/bench/bench-cpu-latency-off.json.new
	mv docs/bench/bench-cpu-latency-off.json.new docs/bench/bench-cpu-latency-off.json && cat docs/bench/bench-cpu-latency-off.json

clean:
	$(CARGO) clean
