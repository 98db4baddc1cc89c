# breadcrumb: `make demo` runs the main job, `make test` runs every check CI runs.
# Both install what they need first (idempotently: nothing is installed twice).

SHELL := /bin/bash
CARGO ?= cargo
APT_PACKAGES := libopencv-dev clang libclang-dev pkg-config
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
BIN := $(or $(CARGO_TARGET_DIR),target)/release/breadcrumb

.PHONY: demo test deps system-deps toolchain bench clean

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

test: deps
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --workspace --all-targets --locked -- -D warnings
	$(CARGO) test --workspace --locked

demo: deps
	$(CARGO) build --release --locked -p breadcrumb
	@echo "== The paper's 1D example: beacons at -0.1 and 0.1, Σ(r) = r², C = 1 - Σ >= 0.95, task at 0.7"
	$(BIN) walk --pretty --marker=-0.1 --marker=0.1 --target 0.7 --model quadratic --threshold 0.95
	@echo "== Noise of one marker's position reading, 1 m below the tank camera: 4000 simulated samples"
	$(BIN) simulate-noise --pretty --pixel-noise 0.15 --at 0.3,-0.2,1 --samples 4000
	@echo "== The shipped noise calibration (λ*(p), λs(p)) and its validation on the paper's test grid"
	$(BIN) calibration show --pretty
	@echo "== Coverage radius: camera 1 m above one marker, certainty 0.92, α = 2 cm"
	$(BIN) coverage-radius --pretty --standoff 1 --certainty 0.92
	@echo "== Three markers walk 6 m across the foundation (2D, that coverage radius)"
	$(BIN) walk --pretty --marker=0,0 --marker=0.4,0 --marker=0,0.4 --target 6,2 --radius 1.5
	@echo "== What the tank camera 1 m above the foundation predicts from two markers 0.4 m apart"
	$(BIN) coverage --pretty --marker 0:0,0,0 --marker 1:0.4,0,0:90 --at 0.2,0.1,1 --yaw 10

bench: deps
	$(CARGO) bench -p breadcrumb-benches

clean:
	$(CARGO) clean
