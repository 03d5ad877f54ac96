"""Ctrl-C and SIGTERM reach the whole process group: the servo process still stops cleanly."""
import json
import os
import signal
import subprocess
import sys
import time

import pytest
from repo_paths import ROOT



@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_group_signal_stops_servo_through_its_stop_path(tmp_path, sig):
    summary = tmp_path / 'summary.json'
    env = dict(os.environ, ROS_DOMAIN_ID=str(100 + (os.getpid() + sig) % 120))
    proc = subprocess.Popen(
        [sys.executable, '-m', 'deformable_haptics_ros.bridge_node', '--ros-args', '--params-file',
         os.path.join(ROOT, 'config', 'haptic_bridge.yaml'), '-p', 'scenario:=poke',
         '-p', f'summary_path:={summary}'],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        line = ''
        while 'open' not in line and time.monotonic() < deadline:    # device opened
            line = proc.stdout.readline()
            assert line or proc.poll() is None, 'bridge exited before opening the device'
        time.sleep(1.0)
        os.killpg(proc.pid, sig)           # like Ctrl-C in a terminal: the whole group
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 0, out
    doc = json.loads(summary.read_text())
    assert doc['fault'] == ''                       # the servo process sent its summary
    assert doc['servo']['ticks'] > 100
    assert doc['servo']['ticks'] == doc['ticks']
