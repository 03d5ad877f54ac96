"""bimanual.launch.py as ``launch`` builds it (needs a sourced ROS 2 with launch; make test-ros).

The launch description is built and its Node actions' substitutions performed by
the ``ros2`` CLI's own Python (which has ``launch`` and ``launch_ros``), against a
package prefix holding this checkout's config/ folder; the nodes are not run
(test_system_bimanual.py runs the same three nodes as processes). Checked: one
simulator on simulator.yaml then bimanual_simulator.yaml, one bridge in each tool's
namespace, and, resolving each node's parameter files with rcl's node-selector
rules (ros_runtime.rosargs), each bridge gets its own side's press and the
simulator the two tools.
"""
import json
import os
import pathlib
import shutil
import subprocess
import textwrap

import pytest

from ros_required import require_ros

require_ros(__name__, need_cli=True)

from repo_paths import ROOT  # noqa: E402
from ros_runtime.rosargs import load_params_sections, node_selector_matches  # noqa: E402

LAUNCH = pathlib.Path(ROOT) / 'launch' / 'bimanual.launch.py'

PROBE = textwrap.dedent("""
    import importlib.util, json, sys
    from launch import LaunchContext
    from launch.actions import DeclareLaunchArgument
    from launch_ros.actions import Node

    spec = importlib.util.spec_from_file_location('bimanual_launch', sys.argv[1])
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    description = module.generate_launch_description()
    context = LaunchContext()
    for e in description.entities:
        if isinstance(e, DeclareLaunchArgument):
            e.visit(context)                 # fills in the defaults
    nodes = []
    for n in description.entities:
        if isinstance(n, Node):
            n._perform_substitutions(context)    # name, namespace, parameter files
            # No namespace given: the launch's own, the root one here.
            name = n.node_name.replace(Node.UNSPECIFIED_NODE_NAMESPACE, '')
            nodes.append({'executable': n.node_executable, 'name': name,
                          'files': [path for path, _ in
                                    n._Node__expanded_parameter_arguments]})
    print(json.dumps(nodes))
""")


def _ros_python() -> str:
    first = pathlib.Path(shutil.which('ros2')).read_text().splitlines()[0]
    return first[2:].strip() if first.startswith('#!') else 'python3'


@pytest.fixture(scope='module')
def nodes(tmp_path_factory):
    """The launch's nodes: executable, fully qualified name, parameter files in order."""
    prefix = tmp_path_factory.mktemp('prefix')
    index = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages'
    index.mkdir(parents=True)
    (index / 'deformable_haptics').write_text('')
    share = prefix / 'share' / 'deformable_haptics'
    shutil.copytree(pathlib.Path(ROOT) / 'config', share / 'config')
    env = dict(os.environ)
    env['AMENT_PREFIX_PATH'] = os.pathsep.join(
        p for p in (str(prefix), env.get('AMENT_PREFIX_PATH', '')) if p)
    proc = subprocess.run([_ros_python(), '-c', PROBE, str(LAUNCH)], env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1]), share / 'config'


def _parameters(node) -> dict:
    """The values the node's parameter files give it (later files win), as rcl picks them."""
    values = {}
    for path in node['files']:
        for selector, section in load_params_sections(path):
            if node_selector_matches(selector, node['name']):
                values.update(section)
    return values


def test_one_simulator_on_both_files_and_a_bridge_per_tool_namespace(nodes):
    found, config = nodes
    by_name = {n['name']: n for n in found}
    assert set(by_name) == {'/simulator', '/left/haptic_bridge', '/right/haptic_bridge'}
    assert by_name['/simulator']['executable'] == 'simulator'
    assert by_name['/simulator']['files'] == [str(config / 'simulator.yaml'),
                                              str(config / 'bimanual_simulator.yaml')]
    assert _parameters(by_name['/simulator'])['tools.names'] == ['left', 'right']
    for tool, sign in (('left', 1.0), ('right', -1.0)):
        bridge = by_name[f'/{tool}/haptic_bridge']
        assert bridge['executable'] == 'haptic_bridge'
        assert bridge['files'][0] == str(config / 'bimanual_bridges.yaml')
        p = _parameters(bridge)
        assert p['device'] == 'mock' and p['mock.scenario'] == 'press'
        # Its own side's press: from -x along +x (left), from +x along -x (right).
        assert p['mock.direction'] == [sign, 0.0, 0.0]
        assert p['mock.point'][0] * sign < 0.0
