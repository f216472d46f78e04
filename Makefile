# VOKE set-up and checks. `make demo` and `make test` do the whole set-up on a fresh machine.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.voke-installed
# Pinned for the reference machine (Python 3.11, x86_64); the package itself accepts torch>=2.4.
TORCH_PIN ?= torch==2.14.1 torchvision==0.29.1
SYSTEM_PACKAGES := libegl1 libgl1-mesa-dri chromium
PYTEST_ARGS ?=
export MUJOCO_GL ?= egl

.PHONY: setup system-deps demo test bench bench-accuracy lint format clean

setup: system-deps $(STAMP)

# Debian packages: EGL + Mesa for headless MuJoCo rendering, Chromium for the browser tests.
system-deps:
	@if ! command -v dpkg >/dev/null 2>&1; then \
	  echo "note: not a Debian system; install EGL/Mesa (headless OpenGL) and Chromium yourself"; \
	  exit 0; \
	fi; \
	missing=""; \
	for p in $(SYSTEM_PACKAGES); do \
	  dpkg -s $$p 2>/dev/null | grep -q '^Status: install ok installed' || missing="$$missing $$p"; \
	done; \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = 0 ]; then \
	    echo "installing Debian packages:$$missing"; \
	    apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q $$missing; \
	  else \
	    echo "VOKE needs these Debian packages:$$missing"; \
	    echo "install them with:  sudo apt-get install -y$$missing"; \
	  fi; \
	fi

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install $(TORCH_PIN) -e '.[dev]'
	@touch $(STAMP)

demo: setup
	$(BIN)/voke-align serve --demo

test: setup
	$(BIN)/python -m pytest $(PYTEST_ARGS)

# The speed benchmark times the accuracy benchmark's trained run when there is one (a trained
# network's sparse fc1 inputs make the default back-end faster than an untrained one's).
BENCH_RUN := $(wildcard .cache/bench-accuracy/run/best.pt)
bench: setup
	$(BIN)/voke bench $(if $(BENCH_RUN),--run .cache/bench-accuracy/run)

bench-accuracy: setup
	$(BIN)/voke bench-accuracy

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: setup
	$(BIN)/ruff check --fix .
	$(BIN)/ruff format .

clean:
	rm -rf .cache .pytest_cache .ruff_cache build *.egg-info
