"""Peer scripts of the ros_runtime process tests: start one, wait for READY, stop it.

A peer is a small Python script (a node on one backend) that prints ``READY``
once its entities exist and then spins; the test process is the other peer.
Its stdout and stderr are pipes the test reads when the peer has stopped.
"""
import signal
import subprocess
import sys
import time

import pytest

WAIT_S = 20.0
"""Upper bound for a peer's start-up, discovery and exit on a loaded 2-core machine."""


def start_peer(script, *args: str, env: dict, what: str = 'peer') -> subprocess.Popen:
    """Run ``python script *args`` and wait for its ``READY`` line; fail the test if not.

    Args:
        script: path of the peer script.
        args: its command line (``--ros-args ...`` included).
        env: its environment.
        what: name of the peer in the failure message.
    """
    proc = subprocess.Popen([sys.executable, str(script), *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    if line.strip() != 'READY':
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f'{what} did not start: {line}{out}{err}')
    return proc


def stop_peer(proc: subprocess.Popen, sig: int = signal.SIGTERM, *,
              timeout_s: float = WAIT_S, fail_if_stuck: bool = True):
    """Send ``sig`` and collect the peer's output; kill it after ``timeout_s`` [s].

    Args:
        proc: a process of :func:`start_peer`.
        sig: the signal that should end it normally.
        timeout_s: how long it may take to exit.
        fail_if_stuck: fail the test when it had to be killed.

    Returns:
        (exit code, stdout, stderr).
    """
    proc.send_signal(sig)
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        if fail_if_stuck:
            pytest.fail(f'peer did not exit on {sig!r}: {err}')
    return proc.returncode, out, err


def spin_until(spin_once, node, predicate, timeout_s: float = WAIT_S) -> bool:
    """Spin ``node`` with ``spin_once(node, timeout_sec=)`` until ``predicate()`` holds.

    With ``node=None`` it only sleeps between the checks (another thread spins).

    Returns:
        The last value of ``predicate()``.
    """
    deadline = time.monotonic() + timeout_s
    while not predicate() and time.monotonic() < deadline:
        if node is not None:
            spin_once(node, timeout_sec=0.05)
        else:
            time.sleep(0.05)
    return predicate()
