# The two set-up commands: `make demo` and `make test`. Both build .venv/ first.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
OUT ?= out

.PHONY: venv test test-ros lint demo view browser experiments bench clean

# A ROS 2 Jazzy to test against: ROS_SETUP, else /opt/ros/jazzy (env.sh of the source
# build in ../shared/ros2-jazzy, or setup.bash of a binary install).
ROS_SETUP ?= $(firstword $(wildcard /opt/ros/jazzy/env.sh /opt/ros/jazzy/setup.bash))
# The rclpy-backend suite: the seam under rclpy and mixed with Cyclone, both nodes in
# process, the two-process system tests, and the package through colcon and the ros2 CLI.
ROS_TESTS := test/ros_runtime/test_ros_runtime_rclpy.py test/deformable_haptics_ros/test_sim_node.py \
	test/deformable_haptics_ros/test_haptic_node.py test/deformable_haptics_ros/test_haptic_signals.py \
	test/system/test_system_press.py test/ros_runtime/test_ros_runtime_services_rclpy.py \
	test/ros_runtime/test_hostile_wire_rclpy.py \
	test/deformable_haptics_ros/test_bridge_hostile.py test/system/test_system_security_rclpy.py \
	test/deformable_haptics_ros/test_ros_cli.py test/deformable_haptics_ros/test_tf_frames_rclpy.py \
	test/deformable_haptics_ros/test_rviz_launch_rclpy.py test/deformable_haptics_ros/test_tf_frames.py \
	test/deformable_haptics_ros/test_record.py test/system/test_system_record.py \
	test/ros_runtime/test_hang_watchdog.py test/system/test_system_hostile.py \
	test/ros_runtime/test_contact_model_rclpy.py \
	test/deformable_haptics_ros/test_sim_tools.py test/deformable_haptics_ros/test_sim_tools_launch_rclpy.py \
	test/deformable_haptics_ros/test_sim_solve_coupling.py \
	test/system/test_system_bimanual.py
# The interface package (ContactModel on haptic/contact), colcon-built for the rclpy suite.
IFACE := $(OUT)/interfaces

venv: $(STAMP)

$(STAMP): setup.py setup.cfg package.xml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -q -p no:cacheprovider test

lint: $(STAMP)
	$(PY) -m ruff check .

test-ros: $(STAMP)
	@if [ -z "$(ROS_SETUP)" ] || [ ! -f "$(ROS_SETUP)" ]; then \
	  echo "make test-ros: no ROS 2 Jazzy found. Set ROS_SETUP=/path/to/setup.bash, or build" \
	       "one: bash ../shared/ros2-jazzy/build.sh (about 20 min, once per machine)" >&2; \
	  exit 2; fi
	mkdir -p $(IFACE)
	bash -c 'source "$(ROS_SETUP)" && colcon --log-base $(IFACE)/log build \
	  --base-paths deformable_haptics_interfaces --build-base $(IFACE)/build \
	  --install-base $(IFACE)/install \
	  > $(IFACE).log 2>&1 || { tail -30 $(IFACE).log; exit 1; }'
	bash -c 'source "$(ROS_SETUP)" && source $(IFACE)/install/local_setup.bash && \
	  DEFORMABLE_HAPTICS_INTERFACES_INSTALL=$(abspath $(IFACE))/install DEFORMABLE_HAPTICS_REQUIRE_ROS=1 \
	  $(PY) -m pytest -q -p no:cacheprovider $(ROS_TESTS)'

# PROFILE=transparent: the nodes also load config/transparent_*.yaml (see launch/teleop.launch.py).
PROFILE ?= default
demo: $(STAMP)
	$(PY) -m deformable_haptics_ros.demo --out $(OUT)/demo --profile $(PROFILE)

# The demo with the browser view: open the URL it prints (VIEW_PORT, default 8080).
VIEW_PORT ?= 8080
view: $(STAMP)
	$(PY) -m deformable_haptics_ros.demo --view --view-port $(VIEW_PORT) --duration 60 \
	  --out $(OUT)/demo

# Headless Chromium for the browser view's test (test_view.py skips without it): Debian's
# chromium package, installed when missing (needs root and the Debian archive).
browser:
	@if command -v chromium >/dev/null 2>&1; then echo "browser: $$(command -v chromium)"; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
	    --no-install-recommends chromium; \
	else echo "make browser: no chromium; as root: apt-get install -y chromium" >&2; exit 2; fi

experiments: $(STAMP)
	$(PY) -m deformable_sim.experiments gravity --out $(OUT)/gravity
	$(PY) -m deformable_sim.experiments force --out $(OUT)/force

clean:
	rm -rf $(VENV) build *.egg-info $(OUT)
