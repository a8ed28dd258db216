# The two commands of the README. Each sets up everything it needs on a fresh machine and reuses
# what an earlier run installed: the virtual environment (.venv) and the colcon build (install/).
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.requirements-installed
# Sources whose change needs a colcon rebuild (entry points, data files); code is symlink-installed.
BUILD_INPUTS := setup.py setup.cfg package.xml $(shell find config launch models -type f 2>/dev/null)
BUILD_STAMP := install/wm_monitor/share/wm_monitor/package.xml
# activate.bash (also for users' shells): the venv active and as the underlay (what /opt/ros/jazzy is
# on a stock install: message packages' share/ and ament index live there), the install/ overlay
# sourced on top, and the package's executables (install/wm_monitor/lib/wm_monitor) on PATH.
RUN := source ./activate.bash &&

.PHONY: venv build demo test bench clean

venv: $(STAMP)

$(STAMP): requirements.txt requirements-core.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	touch $(VENV)/COLCON_IGNORE
	$(VENV)/bin/pip install --quiet --disable-pip-version-check -r requirements.txt
	touch $@

build: $(BUILD_STAMP)

$(BUILD_STAMP): $(STAMP) $(BUILD_INPUTS)
	source $(VENV)/bin/activate && colcon build --paths . --build-base build --install-base install \
		--symlink-install --event-handlers console_cohesion- summary-
	touch $@

# The main job: the demo flight with an injected fault, on the shipped model.
demo: build
	$(RUN) $(PY) -m wm_monitor.tools.demo $(DEMO_ARGS)

# The tests. Each test run gets its own ROS_DOMAIN_ID range (see test/conftest.py).
test: build
	$(RUN) $(PY) -m pytest test $(PYTEST_ARGS)

clean:
	rm -rf build install log
