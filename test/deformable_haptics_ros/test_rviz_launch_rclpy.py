"""teleop.launch.py's ``rviz`` and ``profile`` arguments (needs a sourced ROS 2 with
``launch``; make test-ros).

rviz2 is not part of the Jazzy build here, so the launch is not run: the launch
description is built by the ``ros2`` CLI's own Python (which has ``launch`` and
``launch_ros``) against a package prefix holding this checkout's rviz/ folder, and
the rviz2 Node action is checked: present, run only with ``rviz:=true``, with
``-d`` naming the installed rviz/teleop.rviz (or ``rviz_config``).
"""
import pathlib
import textwrap

import pytest

from ros_required import require_ros

require_ros(__name__, need_cli=True)

from launch_helpers import run_launch_probe  # noqa: E402
from repo_paths import ROOT  # noqa: E402

LAUNCH = pathlib.Path(ROOT) / 'launch' / 'teleop.launch.py'

PROBE = textwrap.dedent("""
    import importlib.util, json, sys
    from launch import LaunchContext
    from launch.actions import DeclareLaunchArgument
    from launch.utilities import perform_substitutions
    from launch_ros.actions import Node
    from launch_ros.parameter_descriptions import ParameterFile

    def resolve(context, part):
        try:
            return perform_substitutions(context, part)
        except AttributeError:          # the ros-args a Node fills in when it runs
            return None

    spec = importlib.util.spec_from_file_location('teleop_launch', sys.argv[1])
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    description = module.generate_launch_description()
    arguments = {e.name: e.default_value and perform_substitutions(LaunchContext(),
                                                                   e.default_value)
                 for e in description.entities if isinstance(e, DeclareLaunchArgument)}
    out = {'arguments': arguments, 'cases': {}}
    for case, given in (('default', {}), ('true', {'rviz': 'true'}),
                        ('false', {'rviz': 'false'}),
                        ('other', {'rviz': 'true', 'rviz_config': '/tmp/x.rviz'}),
                        ('transparent', {'profile': 'transparent'})):
        context = LaunchContext()
        context.launch_configurations.update(given)
        for e in description.entities:
            if isinstance(e, DeclareLaunchArgument):
                e.visit(context)             # fills in the defaults, checks the choices
        nodes = [e for e in description.entities if isinstance(e, Node)]
        out['cases'][case] = [
            {'package': n.node_package, 'executable': n.node_executable,
             'runs': n.condition is None or n.condition.evaluate(context),
             'args': [resolve(context, part) for part in n.cmd[1:]],
             # The parameter files in order (launch_ros keeps them in a private field).
             'files': [perform_substitutions(context, p.param_file)
                       for p in getattr(n, '_Node__parameters', None) or []
                       if isinstance(p, ParameterFile)]}
            for n in nodes]
    print(json.dumps(out))
""")


@pytest.fixture(scope='module')
def launch_probe(tmp_path_factory):
    """What the launch description holds, built with a package prefix of this checkout."""
    return run_launch_probe(PROBE, LAUNCH, tmp_path_factory.mktemp('prefix'), ['rviz', 'config'])


def _rviz(nodes):
    found = [n for n in nodes if n['package'] == 'rviz2']
    assert len(found) == 1, nodes
    return found[0]


def test_rviz_argument_is_declared_off_by_default(launch_probe):
    probe, share = launch_probe
    assert probe['arguments']['rviz'] == 'false'
    assert probe['arguments']['rviz_config'] == str(share / 'rviz' / 'teleop.rviz')
    assert (share / 'rviz' / 'teleop.rviz').is_file()


def test_rviz2_runs_only_with_rviz_true_and_opens_the_installed_config(launch_probe):
    probe, share = launch_probe
    cases = probe['cases']
    assert not _rviz(cases['default'])['runs'] and not _rviz(cases['false'])['runs']
    node = _rviz(cases['true'])
    assert node['runs'] and node['executable'] == 'rviz2'
    args = node['args']
    assert args[args.index('-d') + 1] == str(share / 'rviz' / 'teleop.rviz')
    other = _rviz(cases['other'])['args']
    assert other[other.index('-d') + 1] == '/tmp/x.rviz'
    # The simulator and the bridge run in every case.
    for case in cases.values():
        assert {n['executable'] for n in case if n['runs']} >= {'simulator', 'haptic_bridge'}


def test_profile_transparent_loads_the_overlays_after_each_nodes_file(launch_probe):
    probe, share = launch_probe
    assert probe['arguments']['profile'] == 'default'
    config = share / 'config'
    for case, overlay in (('default', None), ('transparent', 'transparent')):
        running = {n['executable']: n['files'] for n in probe['cases'][case] if n['runs']}
        assert set(running) == {'simulator', 'haptic_bridge'}, case     # one pair runs
        for executable, file in (('simulator', 'simulator'), ('haptic_bridge', 'haptic_bridge')):
            expected = [str(config / f'{file}.yaml')]
            if overlay:
                short = 'bridge' if executable == 'haptic_bridge' else 'simulator'
                expected.append(str(config / f'{overlay}_{short}.yaml'))
            assert running[executable] == expected, (case, running)
            assert all(pathlib.Path(f).is_file() for f in expected)
