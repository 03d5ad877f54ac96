"""The spin watchdog: a stuck callback is dumped and ended with exit 1; an idle node lives on.

Each case runs a small node as a process (the watchdog is process-wide), on the
Cyclone backend and, where a ROS 2 Jazzy is sourced, on rclpy.
"""
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from ros_runtime import hang_watchdog as hw

import node_processes
from repo_paths import ROOT
from ros_required import REQUIRE_VAR, missing_ros

BACKENDS = ('cyclonedds', 'rclpy')
WAIT_S = 60.0           # upper bound of each wait on a loaded machine, not a timing check

NODE = textwrap.dedent("""
    import sys, time
    import ros_runtime as rt

    def stuck_callback():
        print('stuck', flush=True)
        time.sleep(600)                 # a call that never returns, as a blocked DDS write

    rt.init()
    node = rt.Node('watched')
    if sys.argv[1] == 'stuck':
        node.create_timer(0.2, stuck_callback)
    print('spinning', flush=True)
    rt.spin(node)
    print('clean exit', flush=True)
    node.destroy_node()
    rt.try_shutdown()
""")


def _backend_or_skip(backend):
    if backend == 'rclpy':
        why = missing_ros()
        if why:
            if os.environ.get(REQUIRE_VAR, '') not in ('', '0'):
                pytest.fail(f'{why}, but {REQUIRE_VAR} is set (make test-ros)')
            pytest.skip(why)


def _spawn(backend, mode, timeout_s, tmp_path):
    env = node_processes.child_env(node_processes.domain_for(f'{__name__}.{backend}.{mode}'),
                                   inherit_pythonpath=backend == 'rclpy',
                                   DEFORMABLE_HAPTICS_BACKEND=backend)
    env[hw.ENV_VAR] = str(timeout_s)
    log = tmp_path / f'{backend}_{mode}.log'
    with open(log, 'w') as fh:
        proc = subprocess.Popen([sys.executable, '-c', NODE, mode], cwd=ROOT, env=env,
                                stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)
    return proc, log


def _wait_for(log, text):
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        if text in log.read_text():
            return True
        time.sleep(0.1)
    return False


@pytest.mark.parametrize('backend', BACKENDS)
def test_a_stuck_callback_is_dumped_and_the_node_ends_with_exit_1(backend, tmp_path):
    _backend_or_skip(backend)
    proc, log = _spawn(backend, 'stuck', 3, tmp_path)
    try:
        rc = proc.wait(timeout=WAIT_S + 20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    text = log.read_text()
    assert rc == 1, text
    assert 'stuck' in text and 'Timeout (0:00:03)!' in text, text
    assert 'stuck_callback' in text, text        # where it hung, from faulthandler's dump
    assert 'clean exit' not in text


@pytest.mark.parametrize('backend', BACKENDS)
def test_an_idle_node_outlives_the_timeout_and_exits_0_on_sigint(backend, tmp_path):
    _backend_or_skip(backend)
    proc, log = _spawn(backend, 'idle', 2, tmp_path)
    try:
        assert _wait_for(log, 'spinning'), log.read_text()
        time.sleep(5.0)              # over twice the timeout with nothing to do
        assert proc.poll() is None, log.read_text()
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=WAIT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    text = log.read_text()
    assert rc == 0, text
    assert 'clean exit' in text and 'Timeout' not in text, text


def test_the_timeout_comes_from_the_environment():
    assert hw.timeout_from_env({}) == hw.DEFAULT_TIMEOUT_S
    assert hw.timeout_from_env({hw.ENV_VAR: '0'}) == 0.0
    assert hw.timeout_from_env({hw.ENV_VAR: ' 12.5 '}) == 12.5
    for bad in ('soon', '-1', 'nan', 'inf', '0.5'):
        with pytest.raises(ValueError, match=hw.ENV_VAR):
            hw.timeout_from_env({hw.ENV_VAR: bad})


def test_off_and_wait_caps():
    off = hw.HangWatchdog(0.0)
    assert not off.active and off.wait_s(None) is None and off.wait_s(5.0) == 5.0
    on = hw.HangWatchdog(30.0)
    try:
        assert on.active
        assert on.wait_s(None) == hw.REARM_PERIOD_S
        assert on.wait_s(0.1) == 0.1 and on.wait_s(5.0) == hw.REARM_PERIOD_S
    finally:
        on.__exit__(None, None, None)
    with pytest.raises(ValueError, match='timeout_s'):
        hw.HangWatchdog(-1.0)
