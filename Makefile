# Two entry points that do all set-up on a fresh machine (Python 3.10+ with venv and pip):
#   make demo   - install the package into .venv and run the main job (`airdet demo`) on the embedded default
#   make test   - install into .venv with the test extras and run the test suite (make test-quick: without slow tests);
#                 it also builds .venv-runtime (the torch-free runtime, airdet[runtime]) that one test runs in
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

$(BIN)/python:
	$(PY) -m venv $(VENV)

# The demo needs the package alone; the tests add their extras (ONNX Runtime, the console's server and browser
# driver, the tracker, scikit-image) on top. pip's progress is shown: a cold install takes minutes.
$(VENV)/.installed: $(BIN)/python pyproject.toml
	@echo "make: installing pip, then torch, then airdet into $(VENV) (a few minutes on a cold machine)"
	$(BIN)/pip install --progress-bar on --upgrade pip
	# torch/torchvision pinned to the versions served locally on the project's machines; any >=2.6 works (earlier ones are refused: torch.load could run code before 2.6).
	$(BIN)/pip install --progress-bar on torch==2.14.1 torchvision==0.29.1
	$(BIN)/pip install --progress-bar on -e '.[torch]'
	touch $@

$(VENV)/.installed-test: $(VENV)/.installed
	@echo "make: installing the test extras into $(VENV)"
	$(BIN)/pip install --progress-bar on -e '.[test]'
	@# ROS 2 (rclpy, Fast DDS) as PyPI wheels for tests/ros2; where they cannot be had, those tests skip, saying so
	$(BIN)/pip install --progress-bar on -e '.[ros2]' || echo "make: the ROS 2 wheels could not be installed: tests/ros2 skips"
	touch $@

# The light install for a robot's computer: numpy, Pillow, ONNX Runtime, OpenCV; no torch (docs/runtime.md).
RT_VENV ?= .venv-runtime
$(RT_VENV)/.installed: pyproject.toml
	@echo "make: installing the torch-free runtime (airdet[runtime]) into $(RT_VENV)"
	$(PY) -m venv $(RT_VENV)
	$(RT_VENV)/bin/pip install --progress-bar on --upgrade pip
	$(RT_VENV)/bin/pip install --progress-bar on -e '.[runtime]'
	touch $@

install: $(VENV)/.installed

install-test: $(VENV)/.installed-test

runtime-venv: $(RT_VENV)/.installed

demo: install
	$(BIN)/airdet demo

test: install-test runtime-venv
	$(BIN)/python -m pytest --durations=20

# The quick tier on the lowest versions pyproject.toml allows (.ci/floors.py pins each floor's release series), so
# that a floor that no longer works fails here, not on a user's machine.
FLOOR_VENV ?= .venv-floors
test-floors:
	$(PY) -m venv $(FLOOR_VENV)
	$(FLOOR_VENV)/bin/pip install --progress-bar on --upgrade pip
	$(PY) .ci/floors.py > $(FLOOR_VENV)/floors.txt
	$(FLOOR_VENV)/bin/pip install --progress-bar on -c $(FLOOR_VENV)/floors.txt -e '.[test]'
	$(FLOOR_VENV)/bin/python -m pytest -m "not slow" -q

# The quick tier for development: everything but the tests marked slow (make test runs them all, as CI does).
test-quick: install-test
	$(BIN)/python -m pytest -m "not slow" --durations=10

# The ROS 1 node's tests on Debian's ROS packages (as root): installs them, lets .venv see Debian's rospy, runs
# tests/ros. `make test` skips the node test (with its reason) where rospy is not importable.
ROS_DEBS := ros-core python3-rospy python3-sensor-msgs python3-std-msgs
test-ros: install-test
	command -v roscore >/dev/null || apt-get install -y --no-install-recommends $(ROS_DEBS)
	$(BIN)/python -c "import site, pathlib; pathlib.Path(site.getsitepackages()[0], 'zz-debian-ros.pth').write_text('/usr/lib/python3/dist-packages\n')"
	$(BIN)/python -m pytest tests/ros

.PHONY: install install-test runtime-venv demo test test-quick test-ros test-floors
