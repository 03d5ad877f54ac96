"""The package as a ROS 2 user meets it: colcon build, ros2 run/launch, the real CLI.

Needs a sourced ROS 2 Jazzy (``make test-ros`` sources one; ``make test``
skips this module without one). The package is colcon-built once into a
temporary workspace; then for each backend (the installed executables under
rclpy, and the same executables forced onto Cyclone DDS with
``DEFORMABLE_HAPTICS_BACKEND=cyclonedds``) the simulator and the bridge are
started with ``ros2 run`` and inspected with ``ros2 node/topic/service/param``
in their own ROS domain. The tests that start nodes of their own (the SIGTERM/SIGINT
exits, the launch) each get a domain of their own as well: the module's ``nodes``
(the last backend's) still run in the module's domain until the module ends. Every
process group a test starts is gone when the test ends, passed or failed
(:func:`launch_helpers.stop_process_group`).
"""
import os
import pathlib
import re
import shutil
import signal
import subprocess
import sys
import time

import pytest
import yaml

import node_processes
from launch_helpers import stop_process_group
from ros_required import require_ros
from repo_paths import REPO

require_ros(__name__, need_cli=True)
pytestmark = pytest.mark.slow          # a colcon build, then the nodes under ros2 run/launch

# 10..89: apart from the other modules' 100..232.
DOMAIN = str(node_processes.domain_for(__name__, base=10, span=80))
READY_TIMEOUT_S = 300.0                         # a cold numba cache on a loaded machine


def _ros_python_site() -> str:
    """site-packages of the Python that runs colcon (ros2's own venv)."""
    colcon = shutil.which('colcon')
    assert colcon, 'colcon not on PATH: source a ROS 2 Jazzy (env.sh or setup.bash)'
    first = pathlib.Path(colcon).read_text().splitlines()[0]
    ros_python = first[2:].strip() if first.startswith('#!') else sys.executable
    out = subprocess.run([ros_python, '-c', 'import colcon_core, os; '
                          'print(os.path.dirname(os.path.dirname(colcon_core.__file__)))'],
                         capture_output=True, text=True, check=True)
    return out.stdout.strip()


def _copy_sources(dest: pathlib.Path) -> None:
    """The package's tracked files (or the tree without build outputs) into dest."""
    try:
        files = subprocess.run(['git', 'ls-files', '-co', '--exclude-standard'], cwd=REPO,
                               capture_output=True, text=True, check=True).stdout.split()
    except (OSError, subprocess.CalledProcessError):
        files = None
    if files:
        for rel in files:
            src = REPO / rel
            if src.is_file():
                (dest / rel).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(src, dest / rel)
    else:
        shutil.copytree(REPO, dest, dirs_exist_ok=True, ignore=shutil.ignore_patterns(
            '.venv', 'build', 'install', 'log', 'out', '.git', '__pycache__'))


@pytest.fixture(scope='module')
def install(tmp_path_factory):
    """colcon build of this package (with this venv's Python, so the executables have
    numpy/numba/...), returns the install prefix.
    """
    ws = tmp_path_factory.mktemp('colcon_ws')
    pkg = ws / 'src' / 'deformable_haptics'
    pkg.mkdir(parents=True)
    _copy_sources(pkg)
    # colcon runs setup.py with its own sys.executable, and that interpreter becomes the
    # executables' shebang: run colcon with this venv's Python (numpy, numba, ... ) and
    # colcon's packages on PYTHONPATH, for the build only.
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join(p for p in (env.get('PYTHONPATH', ''),
                                                    _ros_python_site()) if p)
    proc = subprocess.run(
        [sys.executable, '-c',
         'import sys; from colcon_core.command import main; sys.exit(main())',
         'build', '--base-paths', 'src', '--packages-select', 'deformable_haptics',
         '--event-handlers', 'console_direct-', 'status-'],
        cwd=ws, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, \
        f'colcon build failed:\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}'
    prefix = ws / 'install'
    assert (prefix / 'setup.bash').exists()
    share = prefix / 'deformable_haptics' / 'share' / 'deformable_haptics'
    assert (share / 'config' / 'simulator.yaml').exists()
    assert (share / 'launch' / 'teleop.launch.py').exists()
    assert (prefix / 'deformable_haptics' / 'lib' / 'deformable_haptics' / 'simulator').exists()
    return prefix


def _own_domain(key: str) -> str:
    """A domain (in DOMAIN's range, apart from it and every other key's) for one test."""
    return str(node_processes.domain_for(f'{__name__}::{key}', base=10, span=80))


def _env(backend: str, domain: str = DOMAIN) -> dict:
    env = dict(os.environ, ROS_DOMAIN_ID=domain, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1')
    env.pop('ROS_LOCALHOST_ONLY', None)
    if backend == 'cyclonedds':
        env['DEFORMABLE_HAPTICS_BACKEND'] = 'cyclonedds'
    else:
        env.pop('DEFORMABLE_HAPTICS_BACKEND', None)
    return env


def _sh(install, cmd: str, backend: str, timeout: float = 60.0,
        domain: str = DOMAIN) -> subprocess.CompletedProcess:
    """Run ``cmd`` in bash with the workspace sourced on top of the underlay.

    In a session of its own: on a timeout (subprocess.TimeoutExpired, raised) or any
    other exit the whole group goes, not just bash (a ``ros2`` CLI left behind).
    """
    proc = subprocess.Popen(['bash', '-c', f'source "{install}/setup.bash" && {cmd}'],
                            env=_env(backend, domain), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
    except BaseException:
        stop_process_group(proc, signal.SIGKILL, timeout_s=5.0)
        proc.communicate()
        raise
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


class Running:
    """The two nodes started with ``ros2 run``, each in its own session."""

    def __init__(self, install, backend: str, logdir: pathlib.Path, domain: str = DOMAIN):
        share = install / 'deformable_haptics' / 'share' / 'deformable_haptics' / 'config'
        self.install, self.backend, self.domain = install, backend, domain
        self.summaries = {'simulator': logdir / f'{backend}_simulator.json',
                          'haptic_bridge': logdir / f'{backend}_bridge.json'}
        self.logs = {k: logdir / f'{backend}_{k}.log' for k in self.summaries}
        args = {
            'simulator': f'--params-file {share}/simulator.yaml '
                         f'-p summary_path:={self.summaries["simulator"]}',
            'haptic_bridge': f'--params-file {share}/haptic_bridge.yaml -p mock.scenario:=press '
                             f'-p summary_path:={self.summaries["haptic_bridge"]}',
        }
        self.procs = {}
        for name, extra in args.items():
            log = open(self.logs[name], 'w')
            self.procs[name] = subprocess.Popen(
                ['bash', '-c', f'source "{install}/setup.bash" && exec ros2 run '
                 f'deformable_haptics {name} --ros-args {extra}'],
                env=_env(backend, domain), stdout=log, stderr=subprocess.STDOUT,
                start_new_session=True)

    def log(self, name: str) -> str:
        return self.logs[name].read_text(errors='replace')

    def node_pid(self, name: str) -> int:
        """PID of the node process under ``ros2 run``."""
        ros2run = self.procs[name].pid
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            try:
                children = pathlib.Path(f'/proc/{ros2run}/task/{ros2run}/children').read_text()
            except OSError:
                children = ''
            if children.split():
                return int(children.split()[0])
            time.sleep(0.1)
        raise AssertionError(f'no child process under ros2 run ({name})')

    def wait_ready(self) -> None:
        deadline = time.monotonic() + READY_TIMEOUT_S
        while time.monotonic() < deadline:
            for name, proc in self.procs.items():
                assert proc.poll() is None, f'{name} exited early:\n{self.log(name)[-3000:]}'
            out = _sh(self.install, 'ros2 node list --no-daemon', self.backend,
                      domain=self.domain).stdout.split()
            if '/simulator' in out and '/haptic_bridge' in out and 'ready' in self.log(
                    'simulator'):
                return
            time.sleep(1.0)
        raise AssertionError(f'nodes not ready after {READY_TIMEOUT_S} s: '
                             + self.log('simulator')[-2000:])

    def stop(self, sig=signal.SIGINT) -> dict:
        """Signal both groups, then end each (SIGKILL after 30 s); the exit codes."""
        for proc in self.procs.values():
            try:
                os.killpg(proc.pid, sig)        # what is left of the group, if anything
            except ProcessLookupError:
                pass
        return {name: stop_process_group(proc, None, timeout_s=30.0)
                for name, proc in self.procs.items()}


def _declared(config: str, node: str) -> set:
    """Parameter names (dotted) of a node's section in config/<config>."""
    data = yaml.safe_load((REPO / 'config' / config).read_text())
    params = data[node]['ros__parameters']
    names = set()

    def walk(prefix, value):
        if isinstance(value, dict):
            for k, v in value.items():
                walk(f'{prefix}{k}.', v)
        else:
            names.add(prefix[:-1])
    walk('', params)
    return names


@pytest.fixture(scope='module', params=['rclpy', 'cyclonedds'])
def nodes(request, install, tmp_path_factory):
    running = Running(install, request.param, tmp_path_factory.mktemp(f'logs_{request.param}'))
    try:
        running.wait_ready()
        yield running
    finally:
        running.stop()
        _sh(install, 'ros2 daemon stop', request.param)


def test_node_and_topic_graph(nodes):
    out = _sh(nodes.install, 'ros2 node list --no-daemon', nodes.backend).stdout.split()
    assert {'/simulator', '/haptic_bridge'} <= set(out)
    topics = _sh(nodes.install, 'ros2 topic list -t --no-daemon', nodes.backend).stdout
    for topic, kind in [('/haptic/pose', 'geometry_msgs/msg/PoseStamped'),
                        ('/haptic/feedback', 'geometry_msgs/msg/WrenchStamped'),
                        ('/haptic/proxy', 'geometry_msgs/msg/PoseStamped'),
                        ('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray'),
                        ('/parameter_events', 'rcl_interfaces/msg/ParameterEvent'),
                        ('/rosout', 'rcl_interfaces/msg/Log')]:
        assert f'{topic} [{kind}]' in topics, topics


def test_parameter_services_listed(nodes):
    out = _sh(nodes.install, 'ros2 service list -t --no-daemon', nodes.backend).stdout
    for node in ('/simulator', '/haptic_bridge'):
        for srv, kind in [('list_parameters', 'ListParameters'),
                          ('get_parameters', 'GetParameters'),
                          ('set_parameters', 'SetParameters'),
                          ('set_parameters_atomically', 'SetParametersAtomically'),
                          ('describe_parameters', 'DescribeParameters'),
                          ('get_parameter_types', 'GetParameterTypes')]:
            assert f'{node}/{srv} [rcl_interfaces/srv/{kind}]' in out, out


def test_param_list_shows_every_declared_parameter(nodes):
    for config, node in (('simulator.yaml', 'simulator'), ('haptic_bridge.yaml', 'haptic_bridge')):
        out = _sh(nodes.install, f'ros2 param list --no-daemon /{node}', nodes.backend)
        assert out.returncode == 0, out.stderr
        listed = {line.strip() for line in out.stdout.splitlines() if line.startswith('  ')}
        missing = _declared(config, node) - listed
        assert not missing, f'/{node} does not list {sorted(missing)}'


def test_param_get_describe_dump(nodes):
    got = _sh(nodes.install, 'ros2 param get --no-daemon /haptic_bridge pose_rate_hz',
              nodes.backend)
    assert got.stdout.strip() == 'Double value is: 1000.0', got.stdout + got.stderr
    desc = _sh(nodes.install, 'ros2 param describe --no-daemon /haptic_bridge pose_rate_hz',
               nodes.backend).stdout
    assert 'Type: double' in desc and 'Min value: 1.0' in desc and 'Max value: 1000.0' in desc
    dump = _sh(nodes.install, 'ros2 param dump --no-daemon /simulator', nodes.backend)
    assert dump.returncode == 0, dump.stderr
    data = yaml.safe_load(dump.stdout)
    assert 'ros__parameters' in data['/simulator']


def _bridge_diag(nodes, key: str, *, domain: str = DOMAIN, timeout: float = 60.0) -> str:
    """One value of the bridge's servo-loop status on /diagnostics (the next one published).

    ``nodes``: anything with ``install`` and ``backend`` (a Running). Raises
    subprocess.TimeoutExpired when none comes within ``timeout``.
    """
    out = _sh(nodes.install, 'ros2 topic echo --once --no-daemon /diagnostics '
              'diagnostic_msgs/msg/DiagnosticArray --field status --full-length '
              '--filter "any(\'servo loop\' in s.name for s in m)"',
              nodes.backend, timeout=timeout, domain=domain)
    for match in re.finditer(r"key='([^']*)', value='([^']*)'", out.stdout):
        if match.group(1) == key:
            return match.group(2)
    return ''


def test_param_set_live_changes_behaviour_and_read_only_is_refused(nodes):
    set_ = _sh(nodes.install,
               'ros2 param set --no-daemon /haptic_bridge coupling.stiffness_n_per_m 150.0',
               nodes.backend)
    assert 'Set parameter successful' in set_.stdout, set_.stdout + set_.stderr
    got = _sh(nodes.install,
              'ros2 param get --no-daemon /haptic_bridge coupling.stiffness_n_per_m',
              nodes.backend)
    assert got.stdout.strip() == 'Double value is: 150.0'
    deadline = time.monotonic() + 20.0
    value = ''
    while time.monotonic() < deadline:
        value = _bridge_diag(nodes, 'stiffness_n_per_m')
        if value and float(value) == 150.0:
            break
        time.sleep(0.5)
    assert value and float(value) == 150.0, f'diagnostics still say stiffness {value!r}'
    refused = _sh(nodes.install, 'ros2 param set --no-daemon /haptic_bridge device openhaptics',
                  nodes.backend)
    assert re.search(r'Set(ting)? parameter failed', refused.stdout + refused.stderr)
    assert 'read-only' in (refused.stdout + refused.stderr).lower()
    out_of_range = _sh(nodes.install,
                       'ros2 param set --no-daemon /haptic_bridge pose_rate_hz 5000.0',
                       nodes.backend)
    assert re.search(r'Set(ting)? parameter failed', out_of_range.stdout + out_of_range.stderr)
    still = _sh(nodes.install, 'ros2 param get --no-daemon /haptic_bridge pose_rate_hz',
                nodes.backend)
    assert still.stdout.strip() == 'Double value is: 1000.0'


@pytest.mark.parametrize('backend', ['rclpy', 'cyclonedds'])
def test_sigterm_and_sigint_are_normal_exits(install, backend, tmp_path):
    running = Running(install, backend, tmp_path, _own_domain(f'sigterm_{backend}'))
    try:
        running.wait_ready()
        time.sleep(2.0)          # timers, replies and mesh publishing are all running
        os.kill(running.node_pid('simulator'), signal.SIGTERM)
        os.kill(running.node_pid('haptic_bridge'), signal.SIGTERM)
        codes = {name: proc.wait(timeout=30) for name, proc in running.procs.items()}
    finally:
        running.stop(signal.SIGKILL)
    for name, code in codes.items():
        log = running.log(name)
        assert code == 0, f'{name} exit {code} after SIGTERM:\n{log[-3000:]}'
        assert 'Traceback' not in log, log[-3000:]
        assert 'Failed to publish' not in log, log[-3000:]
        assert running.summaries[name].exists(), f'{name} wrote no summary'


class Launched:
    """``ros2 launch deformable_haptics teleop.launch.py`` in a session (group) of its own."""

    def __init__(self, install, backend: str, domain: str, log: pathlib.Path, *launch_args):
        self.install, self.backend, self.log_path = install, backend, log
        with open(log, 'w') as out:          # the launch holds its own descriptor
            self.proc = subprocess.Popen(
                ['bash', '-c', f'source "{install}/setup.bash" && exec ros2 launch '
                 f'deformable_haptics teleop.launch.py {" ".join(launch_args)}'],
                env=_env(backend, domain), stdout=out, stderr=subprocess.STDOUT,
                start_new_session=True)

    def log(self) -> str:
        return self.log_path.read_text(errors='replace')


@pytest.mark.parametrize('backend', ['rclpy', 'cyclonedds'])
def test_launch_press_gives_a_contact_force(install, backend, tmp_path):
    """The press as a user launches it: the mock holds its start pose until the first
    reply (the launch's start_on_reply, true by default), since the scripted press lasts
    a few seconds and a cold simulator answers only once its kernels are compiled.
    """
    domain = _own_domain(f'launch_{backend}')
    launched = Launched(install, backend, domain, tmp_path / 'launch.log', 'scenario:=press')
    proc, peak = launched.proc, 0.0
    try:
        deadline = time.monotonic() + READY_TIMEOUT_S
        while time.monotonic() < deadline and proc.poll() is None:
            # The bridge's own status (the simulator publishes on /diagnostics too); none
            # within the timeout (both nodes still starting) is asked again, not a failure.
            try:
                value = _bridge_diag(launched, 'peak_force_n', domain=domain, timeout=30)
            except subprocess.TimeoutExpired:
                continue
            if value and float(value) > 0.0:
                peak = float(value)
                break
            time.sleep(1.0)
    finally:
        # SIGINT to the group (as Ctrl-C), then SIGKILL to whatever is left of it.
        code = stop_process_group(proc, signal.SIGINT, timeout_s=60.0)
    log = launched.log()
    assert peak > 0.0, f'no contact force from the default press:\n{log[-3000:]}'
    assert code == 0, f'ros2 launch exit {code}:\n{log[-3000:]}'
