"""Where numba keeps the compiled kernels: a user cache directory, not the install tree.

numba's default cache sits in ``__pycache__`` next to the source. An install
(colcon's ``install/.../site-packages``, a system package) may not be
writable, and a reinstall replaces that folder, so every fresh install would
compile all kernels again (about a minute on a busy machine). A per-user
directory survives reinstalls: ``$XDG_CACHE_HOME/deformable_haptics/numba``
(default ``~/.cache/deformable_haptics/numba``). numba keys each entry on the
source file's path, modification time and size, and on the CPU, so a changed
or moved source compiles again and stale entries are never used. A
``NUMBA_CACHE_DIR`` the user set wins.

This module must run before numba compiles anything; ``deformable_sim``
imports it first.
"""
from __future__ import annotations

import os
import sys

ENV_VAR = 'NUMBA_CACHE_DIR'


def default_cache_dir() -> str:
    """The per-user numba cache directory of this project (not created here)."""
    base = os.environ.get('XDG_CACHE_HOME') or os.path.join(os.path.expanduser('~'), '.cache')
    return os.path.join(base, 'deformable_haptics', 'numba')


def configure_cache_dir() -> str:
    """Point numba's kernel cache at :func:`default_cache_dir` unless the user chose one.

    Returns:
        The cache directory numba uses, or '' when none could be created (numba
        then falls back to its own locations, and compiles when none is writable).
    """
    chosen = os.environ.get(ENV_VAR)
    if chosen:
        return chosen
    path = default_cache_dir()
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:
        return ''
    os.environ[ENV_VAR] = path  # for child processes (the servo process, tests' nodes)
    numba = sys.modules.get('numba')
    if numba is not None:
        # numba read the environment when it was imported; its cache locator reads the
        # config each time a cached function is decorated, so this still applies to ours.
        numba.config.CACHE_DIR = path
    return path


CACHE_DIR = configure_cache_dir()
