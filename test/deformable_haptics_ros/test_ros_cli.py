"""The package as a ROS 2 user meets it: colcon build, ros2 run/launch, the real CLI.

Needs a sourced ROS 2 Jazzy (``make test-ros`` sources one; ``make test``
skips this module without one). The package is colcon-built once into a
temporary workspace; then for each backend (the installed executables under
rclpy, and the same executables forced onto Cyclone DDS with
``DEFORMABLE_HAPTICS_BACKEND=cyclonedds``) the simulator and the bridge are
started with ``ros2 run`` and inspected with ``ros2 node/topic/service/param``
in their own ROS domain.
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


def _env(backend: str) -> dict:
    env = dict(os.environ, ROS_DOMAIN_ID=DOMAIN, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1')
    env.pop('ROS_LOCALHOST_ONLY', None)
    if backend == 'cyclonedds':
        env['DEFORMABLE_HAPTICS_BACKEND'] = 'cyclonedds'
    else:
        env.pop('DEFORMABLE_HAPTICS_BACKEND', None)
    return env


def _sh(install, cmd: str, backend: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    """Run ``cmd`` in bash with the workspace sourced on top of the underlay."""
    return subprocess.run(['bash', '-c', f'source "{install}/setup.bash" && {cmd}'],
                          env=_env(backend), capture_output=True, text=True, timeout=timeout)


class Running:
    """The two nodes started with ``ros2 run``, each in its own session."""

    def __init__(self, install, backend: str, logdir: pathlib.Path):
        share = install / 'deformable_haptics' / 'share' / 'deformable_haptics' / 'config'
        self.install, self.backend = install, backend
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
                env=_env(backend), stdout=log, stderr=subprocess.STDOUT,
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
            out = _sh(self.install, 'ros2 node list --no-daemon', self.backend).stdout.split()
            if '/simulator' in out and '/haptic_bridge' in out and 'ready' in self.log(
                    'simulator'):
                return
            time.sleep(1.0)
        raise AssertionError(f'nodes not ready after {READY_TIMEOUT_S} s: '
                             + self.log('simulator')[-2000:])

    def stop(self, sig=signal.SIGINT) -> dict:
        codes = {}
        for name, proc in self.procs.items():
            if proc.poll() is None:
                os.killpg(proc.pid, sig)
        for name, proc in self.procs.items():
            try:
                codes[name] = proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                codes[name] = proc.wait()
        return codes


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


def _bridge_diag(nodes, key: str) -> str:
    """One value of the bridge's servo-loop status on /diagnostics (the next one published)."""
    out = _sh(nodes.install, 'ros2 topic echo --once --no-daemon /diagnostics '
              'diagnostic_msgs/msg/DiagnosticArray --field status --full-length '
              '--filter "any(\'servo loop\' in s.name for s in m)"',
              nodes.backend, timeout=60)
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
    running = Running(install, backend, tmp_path)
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


@pytest.mark.parametrize('backend', ['rclpy', 'cyclonedds'])
def test_launch_press_gives_a_contact_force(install, backend, tmp_path):
    summary = tmp_path / 'bridge.json'
    proc = subprocess.Popen(
        ['bash', '-c', f'source "{install}/setup.bash" && exec ros2 launch deformable_haptics '
         f'teleop.launch.py scenario:=press bridge_summary_path:={summary}'],
        env=_env(backend), stdout=open(tmp_path / 'launch.log', 'w'), stderr=subprocess.STDOUT,
        start_new_session=True)
    try:
        deadline = time.monotonic() + READY_TIMEOUT_S
        peak = 0.0
        while time.monotonic() < deadline and proc.poll() is None:
            text = _sh(install, 'ros2 topic echo --once --no-daemon /diagnostics '
                       'diagnostic_msgs/msg/DiagnosticArray --field status --full-length',
                       backend, timeout=30).stdout
            m = re.search(r"key='peak_force_n', value='([^']*)'", text)
            if m and float(m.group(1)) > 0.0:
                peak = float(m.group(1))
                break
            time.sleep(1.0)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
        code = proc.wait(timeout=60)
    log = (tmp_path / 'launch.log').read_text(errors='replace')
    assert peak > 0.0, f'no contact force from the default press:\n{log[-3000:]}'
    assert code == 0, f'ros2 launch exit {code}:\n{log[-3000:]}'
