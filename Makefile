# softmpc — two commands do all the set-up: `make run` and `make test`.
PY ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
# Where torch's CPU build (pinned in requirements/lock.txt) comes from: pip's find-links where one is configured
# (machines that keep the wheel on disk), else the CPU index. The CUDA image uses PyPI's torch (docs/deploy.md).
TORCH_INDEX ?= $(if $(shell $(PY) -m pip config get global.find-links 2>/dev/null),,https://download.pytorch.org/whl/cpu)
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
PYTEST_ARGS ?=

.PHONY: install run test lint typecheck browser test-only clean

install: $(VENV)/.installed

# The image's lock first (every package pinned with its hashes, torch's CPU build: requirements/lock.sh), then
# the project editable with the dev and ray extras on top of it (what the lock pins stays as it is).
$(VENV)/.installed: pyproject.toml requirements/lock.txt
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q --require-hashes --no-deps --only-binary=:all: -r requirements/lock.txt \
		$(if $(TORCH_INDEX),--extra-index-url $(TORCH_INDEX))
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
