"""config/simulator.yaml holds exactly the declared parameters with their defaults."""
import os

import yaml

from deformable_haptics_ros.simulator_node import PARAMETERS
from repo_paths import CONFIG as CONFIG_DIR

CONFIG = os.fspath(CONFIG_DIR / 'simulator.yaml')


def _flatten(d, prefix=''):
    out = {}
    for key, value in d.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            out.update(_flatten(value, name + '.'))
        else:
            out[name] = value
    return out


def test_simulator_yaml_matches_declared_defaults():
    with open(CONFIG) as fh:
        doc = yaml.safe_load(fh)
    values = _flatten(doc['simulator']['ros__parameters'])
    assert set(values) == set(PARAMETERS)
    for name, spec in PARAMETERS.items():
        assert values[name] == spec.default, name
        assert type(values[name]) is type(spec.default), name   # floats stay floats (1.0, not 1)


# --- "(live)" / "(read-only)" in the YAML comments --------------------------------------

BRIDGE_CONFIG = os.fspath(CONFIG_DIR / 'haptic_bridge.yaml')
MARKERS = {'(live)': False, '(read-only)': True}     # marker: read_only


def _comment_markers(path):
    """Dotted parameter name -> the markers in the comment block right above it."""
    stack, block, out = [], [], {}
    with open(path) as fh:
        for line in fh:
            text = line.strip()
            if text.startswith('#'):
                block.append(text)
                continue
            if not text:
                block = []
                continue
            indent = len(line) - len(line.lstrip())
            key, _, rest = text.partition(':')
            while stack and stack[-1][0] >= indent:
                stack.pop()
            if rest.strip():
                # Keys under node_name: ros__parameters: only.
                name = '.'.join([k for _, k in stack[2:]] + [key])
                out[name] = [m for m in MARKERS if any(m in c for c in block)]
            else:
                stack.append((indent, key))
            block = []
    return out


def test_simulator_yaml_marks_live_and_read_only_as_declared():
    from deformable_haptics_ros.simulator_node import LIVE_PARAMETERS
    markers = _comment_markers(CONFIG)
    assert set(markers) == set(PARAMETERS)
    for name, found in markers.items():
        assert len(found) == 1, (name, found)
        assert MARKERS[found[0]] == (name not in LIVE_PARAMETERS), name


def test_bridge_yaml_marks_live_and_read_only_as_declared():
    from deformable_haptics_ros.bridge_node import PARAMETERS as BRIDGE_PARAMETERS
    markers = _comment_markers(BRIDGE_CONFIG)
    assert set(markers) == set(BRIDGE_PARAMETERS)
    for name, found in markers.items():
        assert len(found) == 1, (name, found)
        assert MARKERS[found[0]] == (not BRIDGE_PARAMETERS[name].live), name
