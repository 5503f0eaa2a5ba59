# palro — see README.md. `make demo` and `make test` set up everything from nothing.
PYTHON ?= python3
VENV   ?= .venv
PY      = $(VENV)/bin/python
PIP     = $(PY) -m pip
DEMO_OUT ?= demo-report

# torch. PyPI's Linux wheel is the multi-GB CUDA build, so on Linux without an
# NVIDIA GPU (no nvidia-smi) the CPU build comes from PyTorch's CPU index.
#   make TORCH_VARIANT=cu128   a CUDA build from PyTorch's index (cu126, cu128, ...)
#   make TORCH_INDEX=          PyPI's default build (CUDA on Linux)
#   make TORCH_INDEX=URL       any index or mirror of PyTorch's
# Where TORCH_INDEX cannot be reached (an offline mirror, CI) the one attempt
# fails within seconds (--timeout, --retries 0) and torch comes from the
# default index instead, with a warning.
TORCH_SPEC ?= torch==2.13.0
ifeq ($(shell uname -s),Linux)
ifeq ($(shell command -v nvidia-smi),)
TORCH_VARIANT ?= cpu
endif
endif
TORCH_INDEX ?= $(if $(TORCH_VARIANT),https://download.pytorch.org/whl/$(TORCH_VARIANT))
TORCH_NET ?= --timeout 5 --retries 0

# `make test` runs the suite on this many pytest-xdist workers (auto: one per
# core), a test file to a worker (tests/conftest.py); TEST_WORKERS=0 runs it in
# this one process.
TEST_WORKERS ?= auto

.PHONY: venv install test test-fast compose-test docs docs-serve demo bench proto clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PIP) install --quiet --upgrade pip
	$(if $(TORCH_INDEX),$(PIP) install --quiet $(TORCH_NET) --index-url "$(TORCH_INDEX)" "$(TORCH_SPEC)" \
	  || { echo "warning: $(TORCH_INDEX) could not be reached; installing $(TORCH_SPEC) from the default index" >&2; \
	       $(PIP) install --quiet "$(TORCH_SPEC)"; },$(PIP) install --quiet "$(TORCH_SPEC)")
	$(PIP) install --quiet -e '.[test]'
	touch $@

venv install: $(VENV)/.installed

test: $(VENV)/.installed
	$(PY) -m pytest -q -n $(TEST_WORKERS)

# The loop while changing code: every package, without the slow, process-level,
# network-namespace and Docker tests (markers in pyproject.toml; the files they
# cover are marked in tests/conftest.py). `make test` stays the whole suite.
test-fast: $(VENV)/.installed
	$(PY) -m pytest -q -n $(TEST_WORKERS) -m "not slow and not process and not netns and not docker"

# The stack in Docker for real: builds the image (on a local stand-in base when
# no registry is reachable: docker/build-base.sh, as root), brings it up with
# host networking on loopback and runs the demo through it; then the same
# behind the secure profile (docker/compose.secure.yml).
compose-test: $(VENV)/.installed
	$(PY) -m pytest -q -s tests/test_compose.py tests/test_compose_secure.py

# The documentation site (mkdocs.yml) into site/; docs-serve rebuilds it on
# every change at http://127.0.0.1:8000.
docs: $(VENV)/.installed
	$(VENV)/bin/mkdocs build --strict

docs-serve: $(VENV)/.installed
	$(VENV)/bin/mkdocs serve

demo: $(VENV)/.installed
	$(VENV)/bin/palro demo --out $(DEMO_OUT)

bench: $(VENV)/.installed
	$(PY) bench/run_all.py

proto: $(VENV)/.installed
	$(PY) proto/generate.py

clean:
	rm -rf $(VENV) $(DEMO_OUT) .pytest_cache site
