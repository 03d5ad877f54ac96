"""What the launch and config tests share: the parameter sections of config/*.yaml, a
point's distance to a surface mesh, and launch descriptions built by the ``ros2`` CLI's
own Python (which has ``launch`` and ``launch_ros``) against a package prefix holding
this checkout's files.
"""
import json
import os
import pathlib
import shutil
import subprocess

import numpy as np
import yaml

from repo_paths import CONFIG, REPO

PACKAGE = 'deformable_haptics'


def flatten(d: dict, prefix: str = '') -> dict:
    """Nested mappings as one dict with dotted names: ``{'a': {'b': 1}}`` -> ``{'a.b': 1}``."""
    out = {}
    for key, value in d.items():
        if isinstance(value, dict):
            out.update(flatten(value, f'{prefix}{key}.'))
        else:
            out[f'{prefix}{key}'] = value
    return out


def config_sections(file: str) -> dict:
    """config/``file``'s sections: node selector -> its ``ros__parameters``, flattened."""
    with open(CONFIG / file) as fh:
        return {key: flatten(value['ros__parameters'])
                for key, value in yaml.safe_load(fh).items()}


def surface_distance(vertices, faces, point) -> float:
    """Distance [m] from ``point`` (3,) [m] to the nearest point of the triangle mesh
    (``vertices`` (N, 3) [m], ``faces`` (F, 3) vertex indices).
    """
    import trimesh            # only the geometry tests pay for the import
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    _, distance, _ = trimesh.proximity.closest_point_naive(mesh, np.asarray([point]))
    return float(distance[0])


def ros_python() -> str:
    """The Python that runs the ``ros2`` CLI (its shebang; ``python3`` without one)."""
    first = pathlib.Path(shutil.which('ros2')).read_text().splitlines()[0]
    return first[2:].strip() if first.startswith('#!') else 'python3'


def run_launch_probe(probe: str, launch, prefix, folders) -> tuple:
    """Run ``probe`` (Python source; ``sys.argv[1]`` is the ``launch`` file's path) with
    the ``ros2`` CLI's Python, the package installed in the empty folder ``prefix``
    with this checkout's ``folders`` (e.g. ``['config']``) in its share folder and
    ``prefix`` first on AMENT_PREFIX_PATH.

    Returns:
        (the probe's last stdout line parsed as JSON, the package's share folder).
    """
    prefix = pathlib.Path(prefix)
    index = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages'
    index.mkdir(parents=True)
    (index / PACKAGE).write_text('')
    share = prefix / 'share' / PACKAGE
    for folder in folders:
        shutil.copytree(REPO / folder, share / folder)
    env = dict(os.environ)
    env['AMENT_PREFIX_PATH'] = os.pathsep.join(
        p for p in (str(prefix), env.get('AMENT_PREFIX_PATH', '')) if p)
    proc = subprocess.run([ros_python(), '-c', probe, str(launch)], env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1]), share
