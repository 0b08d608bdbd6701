# softmpc — two commands do all the set-up: `make run` and `make test`.
PY ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
# The CPU wheel of torch; a CUDA deployment installs torch from the CUDA wheels instead (see the Dockerfile).
TORCH_VERSION ?= 2.13.0
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
PYTEST_ARGS ?=

.PHONY: install run test lint typecheck browser test-only clean

install: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==$(TORCH_VERSION)
	$(BIN)/pip install -q -e '.[dev,ros2,ray]'
	touch $@

run: install
	$(BIN)/softmpc serve

# Debian's chromium for the real-browser tests (never `playwright install`: it downloads a browser).
browser:
	@command -v chromium >/dev/null 2>&1 || { $(SUDO) apt-get update -q && $(SUDO) apt-get install -y -q chromium; }

lint: install
	$(BIN)/ruff check core app tests
	$(BIN)/ruff format --check core app tests
	$(BIN)/hadolint Dockerfile

typecheck: install
	$(BIN)/mypy

test-only: install
	$(BIN)/pytest $(PYTEST_ARGS)

test: install browser lint typecheck test-only

clean:
	rm -rf $(VENV) .mypy_cache .ruff_cache .pytest_cache test-artifacts
