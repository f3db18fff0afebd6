# Two entry points that do all set-up on a fresh machine (Python 3.10+ with venv and pip):
#   make demo   - install into .venv and run the main job (`airdet demo`) on the embedded default
#   make test   - install into .venv (with test extras) and run the test suite (make test-quick: without slow tests)
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

$(BIN)/python:
	$(PY) -m venv $(VENV)

$(VENV)/.installed: $(BIN)/python pyproject.toml
	$(BIN)/pip install -q --upgrade pip
	# torch/torchvision pinned to the versions served locally on the project's machines; any >=2.1 works.
	$(BIN)/pip install -q torch==2.14.1 torchvision==0.29.1
	$(BIN)/pip install -q -e '.[test]'
	touch $@

install: $(VENV)/.installed

demo: install
	$(BIN)/airdet demo

test: install
	$(BIN)/python -m pytest --durations=20

# The quick tier for development: everything but the tests marked slow (make test runs them all, as CI does).
test-quick: install
	$(BIN)/python -m pytest -m "not slow" --durations=10

# The ROS 1 node's tests on Debian's ROS packages (as root): installs them, lets .venv see Debian's rospy, runs
# tests/ros. `make test` skips the node test (with its reason) where rospy is not importable.
ROS_DEBS := ros-core python3-rospy python3-sensor-msgs python3-std-msgs
test-ros: install
	command -v roscore >/dev/null || apt-get install -y --no-install-recommends $(ROS_DEBS)
	$(BIN)/python -c "import site, pathlib; pathlib.Path(site.getsitepackages()[0], 'zz-debian-ros.pth').write_text('/usr/lib/python3/dist-packages\n')"
	$(BIN)/python -m pytest tests/ros

.PHONY: install demo test test-quick test-ros
