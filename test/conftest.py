"""Suite-wide isolation and the fixtures the process tests share.

Every test talks DDS on loopback only: with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
no test sees another machine's nodes. Under rclpy it also keeps one discovery
configuration per process: rmw_cyclonedds refuses a second node in a domain whose
discovery parameters differ from the first one's.

Fixtures (helpers in node_processes.py):
- ``domain_id``: a ROS_DOMAIN_ID of the test module's own (int);
- ``ros_domain``: this process joins that domain for one test (nodes made in the test);
- ``node_env``: the environment for a node process in that domain;
- ``spawn_node``: ``spawn_node(module, log_path, *ros_args, env=None)`` starts a node
  process; every process it started is stopped (SIGINT, then kill) at teardown.

Kernel prewarm (a run of whole test folders, e.g. ``make test``): on a cold numba cache
(a clean clone, a fresh CI machine) every kernel compiles once, about two and a half
minutes of one core. So ``kernel_prewarm.py`` starts in a background process when the
session starts (nice 10: the timing-sensitive servo and DDS tests keep their core), the
files that use no kernel (:data:`KERNEL_FREE`: the bridge, the DDS runtime, lint) run
first, and the first test outside them, or the first numba compile in this process,
waits until the prewarm has ended. The prewarm is then the only writer of the cache
while it runs (numba's cache is not safe against two processes saving different
signatures of one function at once, numba issue #4807), and the later tests and their
node processes load the kernels instead of compiling them. On a warm cache the prewarm
only loads and ends in seconds. A selection of files or tests, or
``DEFORMABLE_HAPTICS_TEST_PREWARM=0``, runs without it, in the usual order.

Hypothesis runs the same examples every time (profile ``repeatable``: derandomized, so a
green CI run is not a draw; the property tests' counterexamples found so far are pinned
with ``@example``). ``HYPOTHESIS_PROFILE=explore`` searches new examples, as a separate,
deliberate run.
"""
import os
import subprocess
import sys
import tempfile
import time

import pytest
from hypothesis import settings

import node_processes
from repo_paths import ROOT, TEST_DIR

settings.register_profile('repeatable', derandomize=True, database=None)
settings.register_profile('explore', derandomize=False)
settings.load_profile(os.environ.get('HYPOTHESIS_PROFILE', 'repeatable'))


@pytest.fixture(autouse=True)
def _loopback_discovery(monkeypatch):
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    monkeypatch.delenv('ROS_LOCALHOST_ONLY', raising=False)
    monkeypatch.delenv('ROS_STATIC_PEERS', raising=False)


@pytest.fixture(scope='module')
def domain_id(request) -> int:
    """A ROS_DOMAIN_ID that only this test module (in this pytest process) uses."""
    return node_processes.domain_for(request.module.__name__)


@pytest.fixture
def ros_domain(monkeypatch, domain_id) -> int:
    """This process in the module's domain for one test, without an inherited
    CYCLONEDDS_URI; the domain id.
    """
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain_id))
    monkeypatch.delenv('CYCLONEDDS_URI', raising=False)
    return domain_id


@pytest.fixture(scope='module')
def node_env(domain_id) -> dict:
    """Environment of a node process in the module's domain."""
    return node_processes.child_env(domain_id)


@pytest.fixture
def spawn_node(node_env):
    """Factory starting node processes; all of them are stopped when the test ends."""
    procs = []

    def spawn(module, log_path, *ros_args, env=None):
        proc = node_processes.spawn_module(module, log_path, *ros_args, env=env or node_env)
        procs.append(proc)
        return proc

    yield spawn
    for proc in procs:
        node_processes.stop(proc)


# --- kernel prewarm ---------------------------------------------------------------------

PREWARM_VAR = 'DEFORMABLE_HAPTICS_TEST_PREWARM'
"""'0' runs the suite without the background kernel prewarm."""
PREWARM_MIN_KERNEL_FREE = 100
"""Fewer kernel-free tests selected than this: too little to overlap, no prewarm."""
PREWARM_TIMEOUT_S = 900.0
"""A prewarm still running after this is stopped (the tests then compile for themselves)."""
KERNEL_FREE = ('deformable_haptics_common/', 'haptic_bridge/', 'ros_runtime/', 'test_lint.py',
               'deformable_haptics_ros/test_haptic_node.py',
               'deformable_haptics_ros/test_haptic_signals.py',
               'deformable_haptics_ros/test_record.py')
"""Test files (paths under test/) that neither run a numba kernel nor start a process that
does: the bridge, the servo, the DDS runtime, the recorder, lint. They run first while
the prewarm compiles."""


class _Prewarm:
    """The background kernel prewarm of this session (see the module docstring)."""

    def __init__(self):
        self.proc = None
        self.started = self.ended = None        # time.monotonic() [s]
        self.waited_s = 0.0                     # how long tests waited for it [s]
        self.output = ''
        self._log = None                        # its stdout and stderr (a temporary file)
        self._compile = None                    # numba's Dispatcher.compile, while hooked

    def start(self):
        env = dict(os.environ)
        env['PYTHONPATH'] = os.pathsep.join(p for p in (ROOT, env.get('PYTHONPATH')) if p)
        self._log = tempfile.TemporaryFile(mode='w+')
        self.proc = subprocess.Popen(
            [sys.executable, os.fspath(TEST_DIR / 'kernel_prewarm.py')], cwd=ROOT, env=env,
            stdout=self._log, stderr=subprocess.STDOUT, preexec_fn=lambda: os.nice(10))
        # In pytest's session, not a new one: with the kernel's autogroup scheduling a
        # new session is its own group, which shares the CPU equally whatever its nice.
        self.started = time.monotonic()
        # A kernel compiled here before the prewarm ends waits for it first.
        from numba.core import dispatcher
        original = self._compile = dispatcher.Dispatcher.compile
        prewarm = self

        def compile_after_prewarm(disp, sig):
            prewarm.wait()
            return original(disp, sig)
        dispatcher.Dispatcher.compile = compile_after_prewarm

    def running(self) -> bool:
        return self.proc is not None and self.ended is None

    def wait(self):
        """Block until the prewarm has ended (or stop it after PREWARM_TIMEOUT_S)."""
        if not self.running():
            return
        t0 = time.monotonic()
        try:            # nothing left to yield to: back to normal priority where allowed
            os.setpriority(os.PRIO_PROCESS, self.proc.pid, 0)
        except OSError:
            pass
        try:
            self.proc.wait(timeout=max(1.0, PREWARM_TIMEOUT_S - (t0 - self.started)))
            note = ''
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            note = f'stopped after {PREWARM_TIMEOUT_S:.0f} s'
        self.waited_s += time.monotonic() - t0
        self._end(note)

    def stop(self):
        """End it now (a selection too small to gain from it, or the session is over)."""
        if not self.running():
            return
        self.proc.kill()
        self.proc.wait()
        self._end('stopped: not needed')

    def _end(self, note):
        self.ended = time.monotonic()
        self._log.seek(0)
        self.output = self._log.read() + note
        self._log.close()
        if self._compile is not None:
            from numba.core import dispatcher
            dispatcher.Dispatcher.compile = self._compile
            self._compile = None

    def summary(self) -> str:
        last = [line for line in self.output.splitlines() if line.strip()][-1:] or ['']
        return (f'kernel prewarm: ended {self.ended - self.started:.0f} s after the start, '
                f'tests waited {self.waited_s:.0f} s for it; {last[0]}')


_PREWARM = _Prewarm()


def _kernel_free(item) -> bool:
    path = os.path.relpath(os.fspath(item.path), TEST_DIR).replace(os.sep, '/')
    return path.startswith(KERNEL_FREE)


def pytest_sessionstart(session):
    config = session.config
    if os.environ.get(PREWARM_VAR, '1') == '0' or config.option.collectonly:
        return
    # Whole folders only (make test's `test`): a chosen file or test runs as it always did.
    args = [a.split('::')[0] for a in config.args] or [os.fspath(TEST_DIR)]
    if all(os.path.isdir(a) for a in args):
        _PREWARM.start()


def pytest_collection_modifyitems(session, config, items):
    if not _PREWARM.running():
        return
    free = [item for item in items if _kernel_free(item)]
    if len(free) < PREWARM_MIN_KERNEL_FREE or len(free) == len(items):
        _PREWARM.stop()
        return
    others = [item for item in items if not _kernel_free(item)]
    items[:] = free + others            # each group in its usual order


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    if _PREWARM.running() and not _kernel_free(item):
        _PREWARM.wait()


def pytest_terminal_summary(terminalreporter):
    if _PREWARM.proc is not None and _PREWARM.ended is not None:
        terminalreporter.write_line(_PREWARM.summary())


def pytest_unconfigure(config):
    _PREWARM.stop()
