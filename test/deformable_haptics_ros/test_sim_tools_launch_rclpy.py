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
import pathlib
import textwrap

import pytest

from ros_required import require_ros

require_ros(__name__, need_cli=True)

from launch_helpers import run_launch_probe  # noqa: E402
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


@pytest.fixture(scope='module')
def nodes(tmp_path_factory):
    """The launch's nodes: executable, fully qualified name, parameter files in order."""
    found, share = run_launch_probe(PROBE, LAUNCH, tmp_path_factory.mktemp('prefix'), ['config'])
    return found, share / 'config'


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
