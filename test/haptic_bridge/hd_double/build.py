"""Compile the HD test double (hd_double.c) into a shared library with gcc.

Used by the test fixtures: ``build_hd_double(directory)`` returns the path of
``libhd_double.so`` built there (``-shared -fPIC -pthread``).
"""
import os
import shutil
import subprocess

SOURCE = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'hd_double.c')


def build_hd_double(directory) -> str:
    """Build libhd_double.so in ``directory`` and return its path.

    Raises:
        RuntimeError: gcc is missing or the build failed (with gcc's output).
    """
    gcc = shutil.which('gcc') or shutil.which('cc')
    if gcc is None:
        raise RuntimeError('gcc is needed to build the HD test double (apt-get install gcc)')
    out = os.path.join(os.fspath(directory), 'libhd_double.so')
    cmd = [gcc, '-shared', '-fPIC', '-pthread', '-O2', '-Wall', '-o', out, SOURCE, '-lm']
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f'building the HD double failed: {" ".join(cmd)}\n{proc.stderr}')
    return out
