"""config/simulator.yaml holds exactly the declared parameters with their defaults."""
import os

import yaml

from deformable_sim.node import PARAMETERS

CONFIG = os.path.join(os.path.dirname(__file__), '..', 'config', 'simulator.yaml')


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
    for name, (default, _description, _extra) in PARAMETERS.items():
        assert values[name] == default, name
        assert type(values[name]) is type(default), name   # floats stay floats (1.0, not 1)
