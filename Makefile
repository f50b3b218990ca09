# mfdi — two commands: `make demo` (set up and run) and `make test` (set up and test).
# Every target is idempotent and incremental: stamps under .venv/.stamps record what is done.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMPS := $(VENV)/.stamps
MSG_SOURCES := $(wildcard msg_defs/msg/*.msg msg_defs/srv/*.srv) msg_defs/CMakeLists.txt \
               msg_defs/package.xml msg_defs/cmake/fix_wheel_includes.cmake
# Isolation for anything that touches DDS from make itself (tests pick their own domains).
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export PIP_DISABLE_PIP_VERSION_CHECK := 1

.PHONY: setup test lint demo benchmarks clean check-tools

setup: check-tools $(STAMPS)/package

# Stop before doing anything if the build tools are missing (Debian package names given).
check-tools:
	@command -v cmake >/dev/null 2>&1 || { echo "mfdi setup: 'cmake' not found; install it (Debian/Ubuntu: apt-get install cmake)" >&2; exit 1; }
	@{ command -v cc >/dev/null 2>&1 || command -v gcc >/dev/null 2>&1; } || { echo "mfdi setup: no C compiler ('cc'/'gcc') found; install one (Debian/Ubuntu: apt-get install gcc g++, or build-essential)" >&2; exit 1; }
	@command -v c++ >/dev/null 2>&1 || command -v g++ >/dev/null 2>&1 || { echo "mfdi setup: no C++ compiler ('c++'/'g++') found; install one (Debian/Ubuntu: apt-get install g++, or build-essential)" >&2; exit 1; }
	@command -v make >/dev/null 2>&1 || { echo "mfdi setup: 'make' not found (Debian/Ubuntu: apt-get install make)" >&2; exit 1; }
	@$(PYTHON) -c 'import sys, venv; assert sys.version_info[:2] >= (3, 10)' 2>/dev/null || { echo "mfdi setup: $(PYTHON) >= 3.10 with the venv module is required (Debian/Ubuntu: apt-get install python3 python3-venv python3-dev)" >&2; exit 1; }

$(STAMPS)/venv:
	$(PYTHON) -m venv $(VENV)
	@mkdir -p $(STAMPS) && touch $@

$(STAMPS)/wheels: requirements.txt $(STAMPS)/venv
	$(BIN)/pip install -q -r requirements.txt
	@touch $@

# Build mfdi_msgs with plain CMake and install it into the venv prefix (no env needed at run time).
$(STAMPS)/msgs: $(MSG_SOURCES) $(STAMPS)/wheels
	@mkdir -p build/mfdi_msgs
	cd build/mfdi_msgs && AMENT_PREFIX_PATH=$(CURDIR)/$(VENV) CMAKE_PREFIX_PATH=$(CURDIR)/$(VENV) \
	  cmake $(CURDIR)/msg_defs -DCMAKE_INSTALL_PREFIX=$(CURDIR)/$(VENV) \
	    -DPython3_EXECUTABLE=$(CURDIR)/$(BIN)/python3 -DBUILD_TESTING=OFF > cmake.log \
	  && $(MAKE) --no-print-directory -j2 install > make.log \
	  || { tail -n 40 cmake.log make.log; exit 1; }
	$(BIN)/python -c "from mfdi_msgs.msg import StatorCurrents, CompressedSignal, FaultEstimate; from mfdi_msgs.srv import EvaluateModel"
	@touch $@

$(STAMPS)/package: setup.py setup.cfg package.xml $(STAMPS)/msgs
	$(BIN)/pip install -q --no-deps --no-build-isolation -e .
	@# setup.cfg puts console scripts where `ros2 run` looks (lib/mfdi); also expose them on the venv's PATH
	@for s in $(VENV)/lib/mfdi/*; do ln -sf ../lib/mfdi/$$(basename $$s) $(BIN)/$$(basename $$s); done
	@touch $@

test: setup
	$(BIN)/python -m pytest tests

lint: setup
	$(BIN)/ruff check .

# The README's main command: start the graph with an injected incipient fault, run one manoeuvre,
# print injected vs identified k, save results/demo_summary.png (see mfdi_ros/demo.py).
demo: setup
	$(BIN)/python scripts/demo.py

benchmarks: setup
	@for b in benchmarks/*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

clean:
	rm -rf build install log $(VENV)
