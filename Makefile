# flexjoint: two commands on a fresh machine (Python 3.11 + pip): `make demo`, `make test`.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
PIP_VERSION := 26.3

# Each test run gets its own DDS domain (test/conftest.py documents the whole scheme): unless
# ROS_DOMAIN_ID is set, one of the Linux-safe IDs 1..101, 215..232 derived from the pid of the
# shell make starts (ROS_DOMAIN_SEED overrides the pid); discovery never leaves this machine.
ifndef ROS_DOMAIN_ID
ROS_DOMAIN_SEED ?= $(shell echo $$$$)
ROS_DOMAIN_ID := $(shell n=$$(( $(ROS_DOMAIN_SEED) % 119 )); \
	if [ $$n -lt 101 ]; then echo $$(( n + 1 )); else echo $$(( n + 114 )); fi)
endif
export ROS_DOMAIN_ID
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST

.PHONY: venv test demo lint bench clean ros-env

venv: $(STAMP)

# Re-run whenever the pins or the packaging change (new console scripts need a reinstall); the
# last steps write the bytecode (imports read it even where PYTHONDONTWRITEBYTECODE=1 keeps them
# from writing it: 0.1 s of every start-up) and compile the numba kernels into their on-disk cache
# (flexjoint_common/jit.py), so that no node or test pays the compilation at start-up.
$(STAMP): requirements.txt setup.py setup.cfg package.xml pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check pip==$(PIP_VERSION)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements.txt
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
	$(PY) -m compileall -q flexjoint_common flexjoint_bag flexjoint_sim flexjoint_control flexjoint_tools
	$(PY) -m flexjoint_common.jit
	touch $(STAMP)

# pytest exits 5 when it collects no test: any non-zero status fails the target.
test: venv
	$(PY) -m ruff check .
	$(PY) -m pytest -q --durations=30 test

demo: venv
	$(VENV)/bin/flexjoint demo

lint: venv
	$(PY) -m ruff check .

bench: venv
	for b in bench/*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

# what a test run would get (used by test/test_packaging.py)
ros-env:
	@echo "ROS_DOMAIN_ID=$$ROS_DOMAIN_ID ROS_AUTOMATIC_DISCOVERY_RANGE=$$ROS_AUTOMATIC_DISCOVERY_RANGE"

clean:
	rm -rf $(VENV) build install log runs .pytest_cache
