"""Ctrl-C and SIGTERM reach the whole process group: the servo process still stops cleanly."""
import json
import os
import signal
import time

import pytest

import node_processes
from repo_paths import CONFIG

pytestmark = pytest.mark.slow          # a bridge process (and its servo process) per signal

WAIT_S = 60.0   # upper bound for the bridge to open its device on a loaded 2-core machine


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_group_signal_stops_servo_through_its_stop_path(tmp_path, sig, domain_id):
    summary, log = tmp_path / 'summary.json', tmp_path / 'bridge.log'
    proc = node_processes.spawn_module(
        'deformable_haptics_ros.bridge_node', log,
        '--params-file', os.fspath(CONFIG / 'haptic_bridge.yaml'), '-p', 'scenario:=poke',
        '-p', f'summary_path:={summary}',
        env=node_processes.child_env(domain_id, inherit_pythonpath=True,
                                     PYTHONUNBUFFERED='1'))
    try:
        deadline = time.monotonic() + WAIT_S
        while 'open' not in log.read_text() and time.monotonic() < deadline:  # device opened
            assert proc.poll() is None, 'bridge exited before opening the device'
            time.sleep(0.05)
        time.sleep(1.0)
        os.killpg(proc.pid, sig)           # like Ctrl-C in a terminal: the whole group
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    out = log.read_text()
    assert proc.returncode == 0, out
    doc = json.loads(summary.read_text())
    assert doc['fault'] == ''                       # the servo process sent its summary
    assert doc['servo']['ticks'] > 100
    assert doc['servo']['ticks'] == doc['ticks']
