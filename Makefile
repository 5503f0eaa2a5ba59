# palro — see README.md. `make demo` and `make test` set up everything from nothing.
PYTHON ?= python3
VENV   ?= .venv
PY      = $(VENV)/bin/python
PIP     = $(PY) -m pip
# A CPU build of torch; an unpinned torch pulls a multi-GB CUDA build.
TORCH_SPEC ?= torch==2.13.0
DEMO_OUT ?= demo-report

.PHONY: venv install test test-fast compose-test demo bench proto clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PIP) install --quiet --upgrade pip
	$(PIP) install --quiet "$(TORCH_SPEC)"
	$(PIP) install --quiet -e '.[test]'
	touch $@

venv install: $(VENV)/.installed

test: $(VENV)/.installed
	$(PY) -m pytest -q

# The loop while changing code: every package, without the slow, process-level,
# network-namespace and Docker tests (markers in pyproject.toml; the files they
# cover are marked in tests/conftest.py). `make test` stays the whole suite.
test-fast: $(VENV)/.installed
	$(PY) -m pytest -q -m "not slow and not process and not netns and not docker"

# The stack in Docker for real: builds the image (on a local stand-in base when
# no registry is reachable: docker/build-base.sh, as root), brings it up with
# host networking on loopback and runs the demo through it; then the same
# behind the secure profile (docker/compose.secure.yml).
compose-test: $(VENV)/.installed
	$(PY) -m pytest -q -s tests/test_compose.py tests/test_compose_secure.py

demo: $(VENV)/.installed
	$(VENV)/bin/palro demo --out $(DEMO_OUT)

bench: $(VENV)/.installed
	$(PY) bench/run_all.py

proto: $(VENV)/.installed
	$(PY) proto/generate.py

clean:
	rm -rf $(VENV) $(DEMO_OUT) .pytest_cache
