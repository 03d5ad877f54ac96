"""Node processes and DDS domains for the tests that run nodes as real processes.

One copy of what the process tests need: a domain id of their own (so two test
runs on one host, or two modules in one run, never see each other), the child
environment (the repository on PYTHONPATH, no inherited DDS configuration), and
start/stop of ``python -m <module> --ros-args ...`` with its output in a log file,
and this process's own environment for the domain while a module-scoped run lasts.
conftest.py turns these into fixtures (``domain_id``, ``node_env``, ``spawn_node``).
"""
from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
from typing import Optional

from repo_paths import ROOT

DOMAIN_BASE = 100
"""Process tests use domains 100..232; test_ros_cli keeps 10..89 for itself."""
DOMAIN_SPAN = 133

INHERITED_DDS_KEYS = ('CYCLONEDDS_URI', 'ROS_LOCALHOST_ONLY', 'ROS_AUTOMATIC_DISCOVERY_RANGE',
                      'ROS_STATIC_PEERS')
"""Environment a child must not inherit from the developer's shell."""


_DOMAIN_SLOTS: dict = {}
"""(base, span) -> {key: slot}: the keys of this process in the order they asked."""


def domain_for(key: str, *, base: int = DOMAIN_BASE, span: int = DOMAIN_SPAN) -> int:
    """A ROS_DOMAIN_ID for ``key`` (a test module's name) in this pytest process.

    Within ``[base, base + span)``. Each new key takes the next slot, so the modules
    of one run never share a domain (up to ``span`` of them); the slots start at an
    offset set by the process id, so concurrent runs on one host usually differ too.
    The same key always gets the same id.
    """
    slots = _DOMAIN_SLOTS.setdefault((base, span), {})
    slot = slots.setdefault(key, len(slots))
    return base + (7 * os.getpid() + slot) % span


def child_env(domain_id: int, *, inherit_pythonpath: bool = False, **extra: str) -> dict:
    """Environment of a node process: this one's, minus inherited DDS settings, plus the
    domain, the repository on PYTHONPATH and ``extra``.

    With ``inherit_pythonpath`` this process's PYTHONPATH follows the repository (under a
    sourced ROS 2 the child then imports rclpy and runs on the backend this process
    does); without, the repository is all of it.
    """
    env = {k: v for k, v in os.environ.items() if k not in INHERITED_DDS_KEYS}
    paths = [ROOT, os.environ.get('PYTHONPATH', '')] if inherit_pythonpath else [ROOT]
    env.update(ROS_DOMAIN_ID=str(domain_id), PYTHONPATH=os.pathsep.join(p for p in paths if p))
    env.update(extra)
    return env


@contextlib.contextmanager
def domain_environ(domain_id: int):
    """This process in ``domain_id`` (``rt.init`` reads os.environ) with no inherited DDS
    settings, as its node processes get them; os.environ is restored on exit.

    For module-scoped runs (monkeypatch is per test).
    """
    keys = ('ROS_DOMAIN_ID', *INHERITED_DDS_KEYS)
    saved = {key: os.environ.pop(key, None) for key in keys}
    os.environ['ROS_DOMAIN_ID'] = str(domain_id)
    try:
        yield
    finally:
        for key, value in saved.items():
            os.environ.pop(key, None)
            if value is not None:
                os.environ[key] = value


def spawn_module(module: str, log_path, *ros_args: str, env: dict) -> subprocess.Popen:
    """Start ``python -m module --ros-args *ros_args`` in the repository, output to log_path.

    The child gets its own session, so a signal sent to the test runner's group does
    not reach it; stop it with :func:`stop`.
    """
    log = open(log_path, 'w')
    try:
        argv = [sys.executable, '-m', module]
        if ros_args:
            argv += ['--ros-args', *ros_args]
        return subprocess.Popen(argv, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True)
    finally:
        log.close()      # the child holds its own descriptor


def stop(proc: subprocess.Popen, sig: Optional[int] = signal.SIGINT,
         timeout_s: float = 30.0) -> int:
    """Send ``sig`` if the process still runs, wait; kill it after ``timeout_s``. Exit code.

    ``sig=None`` only waits: for a process already signalled (a second SIGINT is the
    nodes' "interrupt a hanging clean-up" and ends them with -2).
    """
    if proc.poll() is None:
        if sig is not None:
            proc.send_signal(sig)
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=timeout_s)
    return proc.returncode


def read_json(path):
    """A JSON file a node process wrote (its exit summary, summary_path), parsed."""
    with open(path) as fh:
        return json.load(fh)
