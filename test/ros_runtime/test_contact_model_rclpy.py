"""ContactModel between rclpy (the colcon-built interface package) and our Cyclone nodes.

Needs a sourced ROS 2 Jazzy and colcon. ``make test-ros`` builds
deformable_haptics_interfaces and sources it before the suite; run alone, this module
builds it into a temporary directory first. Each direction runs in two processes: an
rclpy one with the package's generated class and a Cyclone-backend one with
ros_runtime's IdlStruct.
"""
import json
import os
import pathlib
import subprocess
import sys
import textwrap

import pytest

from ros_required import require_ros

require_ros(__name__, need_cli=True)

from node_processes import child_env  # noqa: E402
from repo_paths import REPO  # noqa: E402
from ros_runtime._idl_msgs import ContactModel  # noqa: E402
from ros_runtime.typehash import type_hash  # noqa: E402

pytestmark = pytest.mark.slow      # a colcon build (unless make test-ros did it) and peers

PACKAGE = REPO / 'deformable_haptics_interfaces'

TALKER = """
import sys, time
import ros_runtime as rt
from ros_runtime.msgs import ContactModel
assert ContactModel is not None, 'ContactModel class missing on this backend'
rt.init(sys.argv)
node = rt.Node('contact_talker_' + rt.backend())
pub = node.create_publisher(ContactModel, 'contact_interop', rt.QOS_DEFAULT)
msg = ContactModel()
msg.header.frame_id = 'haptic_base'
msg.header.stamp.sec, msg.header.stamp.nanosec = 12, 345
msg.sequence = 2 ** 40 + 7
msg.in_contact, msg.sticking = True, True
msg.proxy.x, msg.proxy.y, msg.proxy.z = 0.01, -0.02, 0.03
msg.normal.z = 1.0
msg.tissue_stiffness_n_per_m = [float(i) + 0.5 for i in range(9)]
msg.coupling_stiffness_n_per_m, msg.friction_static, msg.friction_kinetic = 200.0, 0.6, 0.4
deadline = time.monotonic() + 30.0
while time.monotonic() < deadline:
    pub.publish(msg)
    rt.spin_once(node, timeout_sec=0.02)
"""

LISTENER = """
import os, sys
import ros_runtime as rt
from ros_runtime.msgs import ContactModel
rt.init(sys.argv)
node = rt.Node('contact_listener_' + rt.backend())
def heard(m):
    print('GOT', rt.backend(), m.sequence, m.in_contact, m.sticking, m.proxy.y, m.normal.z,
          [float(v) for v in m.tissue_stiffness_n_per_m], m.coupling_stiffness_n_per_m,
          m.friction_static, m.friction_kinetic, m.header.frame_id, m.header.stamp.nanosec,
          flush=True)
    os._exit(0)
node.create_subscription(ContactModel, 'contact_interop', heard, rt.QOS_DEFAULT)
print('READY', flush=True)
rt.spin(node)
"""


@pytest.fixture(scope='module')
def interfaces(tmp_path_factory):
    """The install prefix whose local_setup.bash provides the interface package."""
    try:
        import deformable_haptics_interfaces.msg  # noqa: F401  (make test-ros sourced it)
        prefix = os.environ.get('DEFORMABLE_HAPTICS_INTERFACES_INSTALL', '')
        if prefix:
            return pathlib.Path(prefix)
    except ImportError:
        pass
    base = tmp_path_factory.mktemp('interfaces')
    build = subprocess.run(
        ['colcon', 'build', '--base-paths', os.fspath(PACKAGE),
         '--build-base', os.fspath(base / 'build'), '--install-base', os.fspath(base / 'install')],
        cwd=base, capture_output=True, text=True, timeout=900)
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    return base / 'install'


def _run(script, tmp_path, name, env, prefix):
    path = tmp_path / f'{name}.py'
    path.write_text(textwrap.dedent(script))
    setup = prefix / 'local_setup.bash'
    return subprocess.Popen(['bash', '-c', f'source {setup} && exec {sys.executable} {path}'],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _expect(line, backend):
    fields = line.split(' ', 2)
    assert fields[:2] == ['GOT', backend], line
    assert str(2 ** 40 + 7) in line and 'True True -0.02 1.0' in line
    assert str([float(i) + 0.5 for i in range(9)]) in line
    assert '200.0 0.6 0.4 haptic_base 345' in line


@pytest.mark.parametrize('talker,listener', [('rclpy', 'cyclonedds'), ('cyclonedds', 'rclpy')])
def test_contact_model_crosses_between_rclpy_and_cyclone(talker, listener, interfaces,
                                                         tmp_path, ros_domain):
    env = child_env(ros_domain, inherit_pythonpath=True, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    listen_env = dict(env, DEFORMABLE_HAPTICS_BACKEND=listener)
    talk_env = dict(env, DEFORMABLE_HAPTICS_BACKEND=talker)
    lis = _run(LISTENER, tmp_path, 'listener', listen_env, interfaces)
    tal = None
    try:
        assert lis.stdout.readline().strip() == 'READY', lis.stderr.read()
        tal = _run(TALKER, tmp_path, 'talker', talk_env, interfaces)
        out, err = lis.communicate(timeout=60)
        _expect(out.strip().splitlines()[-1] if out.strip() else err[-2000:], listener)
    finally:
        for proc in (lis, tal):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()


def test_rosidl_type_hash_is_ours(interfaces):
    desc = interfaces / 'deformable_haptics_interfaces' / 'share' / \
        'deformable_haptics_interfaces' / 'msg' / 'ContactModel.json'
    if not desc.exists():   # a merged install layout
        desc = next(interfaces.rglob('ContactModel.json'))
    hashes = json.loads(desc.read_text())['type_hashes']
    ours = {h['type_name']: h['hash_string'] for h in hashes}
    assert ours['deformable_haptics_interfaces/msg/ContactModel'] == type_hash(ContactModel)
