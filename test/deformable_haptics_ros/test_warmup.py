"""Kernels compile at start-up, not at first contact; numba's cache lives in a user directory."""
import os
import subprocess
import sys

import pytest

from deformable_sim import _numba_cache, warmup
import node_processes
from repo_paths import ROOT


# Run in a fresh interpreter so nothing compiled by other tests hides a lazily compiled
# kernel. Builds simulator nodes for the configurations that take different code paths,
# compiles the kernels, then drives each node's own step through approach, contact,
# hold, release, rest (sleep) and a run-time refinement, and prints every kernel that
# gained a compiled signature after the warm-up.
_SCRIPT = r"""
import os, sys
import numpy as np
import ros_runtime as rt
from deformable_haptics_ros import conversions as conv
from deformable_haptics_ros.simulator_node import SimulatorNode
from deformable_sim import warmup

CONFIG = os.path.join(sys.argv[1], 'config', 'simulator.yaml')
VARIANTS = [[], ['-p', 'material.bulk_modulus_pa:=20000.0'],
            ['-p', 'integrator:=semi_implicit_euler'], ['-p', 'floating:=true'],
            ['-p', 'shape:=breast_phantom', '-p', 'material.gravity:=true'],
            ['-p', 'interaction:=force']]
rt.init(args=['simulator', '--ros-args', '--params-file', CONFIG])
nodes = [SimulatorNode(cli_args=['--ros-args', *extra]) for extra in VARIANTS]
warmup.compile_kernels()
before = {name: len(d.signatures) for name, d in warmup.kernel_dispatchers()}

def drive(node, z, force=None):
    now = node._now_ns()
    from ros_runtime.msgs import Header
    h = Header()
    conv.ns_to_stamp(now, h.stamp)
    node._pose = (now, np.array([0.0, 0.0, z]), h.stamp)
    if force is not None:
        node._wrench = (now, np.asarray(force, float), h.stamp)
    node._step()

for node in nodes:
    top = float(node.scene.sim.state.particle_q[:, 2].max())
    force = (0.0, 0.0, -0.5) if node.scene.interaction.value == 'force' else None
    for z in np.linspace(top + 0.01, top - 0.015, 40):
        drive(node, z, force)
    for _ in range(30):
        drive(node, top - 0.015, force)
    node._pose = None
    node._wrench = None
    for _ in range(60):          # released: the body comes to rest and sleeps
        node._step()
    node._publish_mesh()
    node._publish_diagnostics()
    drive(node, top - 0.005, force)
    node.refine_at_tool(0.01)
    for z in np.linspace(top, top - 0.01, 10):
        drive(node, z, force)
after = {name: len(d.signatures) for name, d in warmup.kernel_dispatchers()}
print('LAZY', sorted(name for name in after if after[name] > before[name]))
"""


@pytest.mark.slow          # a fresh interpreter compiles every kernel
def test_no_kernel_compiles_after_the_warm_up_in_any_node_configuration(domain_id):
    env = node_processes.child_env(domain_id, inherit_pythonpath=True,
                                   ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    out = subprocess.run([sys.executable, '-c', _SCRIPT, ROOT], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    lazy = [line for line in out.stdout.splitlines() if line.startswith('LAZY')]
    assert lazy == ['LAZY []'], out.stdout[-2000:]


def test_warm_up_compiles_the_contact_implicit_and_volume_kernels():
    report = warmup.compile_kernels()
    compiled = {name for name, d in warmup.kernel_dispatchers() if d.signatures}
    # The contact query's entry points: _contacts itself is called only from compiled
    # code (loaded from the cache with its callers, it has no signature of its own).
    for name in ('contact._proxy_solve', 'contact._scan_query', 'implicit_kernels.sym_pcg',
                 'implicit_kernels.diagonal_blocks', 'kernels.symplectic_euler',
                 'kernels.volume_forces_add', 'kernels.energies', 'volume.volume_kernel',
                 'local_centres._cast'):
        assert name in compiled, name
    assert report.kernels == len(compiled)
    assert report.signatures_added >= 0


def test_cache_dir_defaults_to_the_user_cache(monkeypatch, tmp_path):
    monkeypatch.delenv('NUMBA_CACHE_DIR', raising=False)
    monkeypatch.setenv('XDG_CACHE_HOME', str(tmp_path))
    import numba
    monkeypatch.setattr(numba.config, 'CACHE_DIR', numba.config.CACHE_DIR)
    path = _numba_cache.configure_cache_dir()
    assert path == os.path.join(str(tmp_path), 'deformable_haptics', 'numba',
                                _numba_cache.sources_stamp())
    assert os.path.isdir(path)
    assert os.environ['NUMBA_CACHE_DIR'] == path
    assert numba.config.CACHE_DIR == path   # numba was imported already: set there too


def test_cache_folder_changes_with_any_kernel_source(tmp_path):
    """numba keys an entry on its own file only: a helper edited in another kernel file
    must still give a fresh folder; a file without kernels changes nothing.
    """
    pkg = tmp_path / 'pkg'
    (pkg / 'sub').mkdir(parents=True)
    (pkg / 'kernels.py').write_text('import numba\ndef helper():\n    return 1\n')
    (pkg / 'sub' / 'implicit.py').write_text('import numba\nx = 1\n')
    (pkg / 'scene.py').write_text('y = 1\n')
    first = _numba_cache.sources_stamp(str(pkg))
    assert _numba_cache.sources_stamp(str(pkg)) == first
    (pkg / 'scene.py').write_text('y = 2\n')
    assert _numba_cache.sources_stamp(str(pkg)) == first
    (pkg / 'kernels.py').write_text('import numba\ndef helper():\n    return 2\n')
    second = _numba_cache.sources_stamp(str(pkg))
    assert second != first
    (pkg / 'sub' / 'implicit.py').write_text('import numba\nx = 2\n')
    assert _numba_cache.sources_stamp(str(pkg)) not in (first, second)


def test_stale_cache_folders_of_other_versions_are_removed(tmp_path):
    keep, old, recent = (tmp_path / n for n in ('keep', 'old', 'recent'))
    for d in (keep, old, recent):
        d.mkdir()
    now = 1e9
    os.utime(old, (now - 2 * _numba_cache.STALE_AFTER_S,) * 2)
    os.utime(recent, (now - 60.0,) * 2)
    assert _numba_cache.prune_stale(str(keep), now_s=now) == [str(old)]
    assert keep.is_dir() and recent.is_dir() and not old.exists()


def test_cache_dir_a_user_set_wins(monkeypatch, tmp_path):
    monkeypatch.setenv('NUMBA_CACHE_DIR', str(tmp_path / 'mine'))
    monkeypatch.setenv('XDG_CACHE_HOME', str(tmp_path / 'xdg'))
    assert _numba_cache.configure_cache_dir() == str(tmp_path / 'mine')
    assert not (tmp_path / 'xdg').exists()


def test_cache_dir_unwritable_leaves_numba_its_default(monkeypatch, tmp_path):
    blocker = tmp_path / 'file'
    blocker.write_text('not a directory')
    monkeypatch.delenv('NUMBA_CACHE_DIR', raising=False)
    monkeypatch.setenv('XDG_CACHE_HOME', str(blocker))
    assert _numba_cache.configure_cache_dir() == ''
    assert 'NUMBA_CACHE_DIR' not in os.environ
