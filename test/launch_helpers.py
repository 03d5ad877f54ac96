"""What the launch and config tests share: the parameter sections of config/*.yaml, a
point's distance to a surface mesh, and launch descriptions built by the ``ros2`` CLI's
own Python (which has ``launch`` and ``launch_ros``) against a package prefix holding
this checkout's files, and the stop of a process group that a test started (``ros2
launch``, ``ros2 run``: the nodes are in the group of the process the test holds).
"""
import json
import os
import pathlib
import shutil
import signal
import subprocess
import time
from typing import Optional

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


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _kill_group(pgid: int, sig: int) -> None:
    try:
        os.killpg(pgid, sig)
    except ProcessLookupError:
        pass


def _leader_ended(proc: subprocess.Popen) -> bool:
    """The leader has exited. Looked at without reaping it (WNOWAIT): its pid, the group's
    id, stays taken until the group has been killed.
    """
    if proc.returncode is not None:
        return True
    try:
        return os.waitid(os.P_PID, proc.pid, os.WEXITED | os.WNOHANG | os.WNOWAIT) is not None
    except ChildProcessError:
        return True


def stop_process_group(proc: subprocess.Popen, sig: Optional[int] = signal.SIGINT, *,
                       timeout_s: float = 30.0, gone_timeout_s: float = 10.0) -> int:
    """End the process group that ``proc`` leads (started with ``start_new_session=True``)
    whatever state it is in; the leader's exit code.

    Sends ``sig`` to the group (``None``: it was already signalled), waits up to
    ``timeout_s`` for the leader, then SIGKILLs the whole group (what the leader left
    behind too: a node that outlived ``ros2 launch``), reaps the leader and waits up
    to ``gone_timeout_s`` for the group to be empty. A leader that had to be killed
    answers -SIGKILL. Call it from a ``finally`` (or a fixture's teardown), so that a
    failed assertion or a timeout in the test leaves no node running.
    """
    pgid = proc.pid                     # a session leader's group id is its pid
    if sig is not None and not _leader_ended(proc):
        _kill_group(pgid, sig)
    deadline = time.monotonic() + timeout_s
    while not _leader_ended(proc) and time.monotonic() < deadline:
        time.sleep(0.1)
    _kill_group(pgid, signal.SIGKILL)
    code = proc.wait()
    deadline = time.monotonic() + gone_timeout_s
    while _group_alive(pgid) and time.monotonic() < deadline:
        time.sleep(0.1)
    return code
