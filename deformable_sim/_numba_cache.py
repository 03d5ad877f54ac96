"""Where numba keeps the compiled kernels: a user cache directory, not the install tree.

numba's default cache sits in ``__pycache__`` next to the source. An install
(colcon's ``install/.../site-packages``, a system package) may not be
writable, and a reinstall replaces that folder, so every fresh install would
compile all kernels again (about a minute on a busy machine). A per-user
directory survives reinstalls: ``$XDG_CACHE_HOME/deformable_haptics/numba/<stamp>``
(default ``~/.cache/deformable_haptics/numba/<stamp>``).

numba keys each entry on its own source file's path, modification time and size,
and on the CPU, but not on the files of the functions it inlined or called: a
kernel of implicit_kernels.py that calls a helper of kernels.py keeps running the
old helper after kernels.py changes (measured with numba 0.68.1). So the folder is
named by :func:`sources_stamp`, a hash of every source file of this package that
mentions numba: any change to a kernel file starts a fresh folder (an edit elsewhere,
e.g. scene.py, compiles nothing), and folders of other versions
unused for :data:`STALE_AFTER_S` are removed. A ``NUMBA_CACHE_DIR`` the user set
wins (and is then the user's to clear after an edit).

This module must run before numba compiles anything; ``deformable_sim``
imports it first.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import sys
import time

ENV_VAR = 'NUMBA_CACHE_DIR'
PACKAGE_DIR = os.path.dirname(os.path.abspath(__file__))
STALE_AFTER_S = 7 * 86400.0
"""Cache folders of other source versions untouched this long are removed [s]."""


def sources_stamp(package_dir: str = PACKAGE_DIR) -> str:
    """A 16-hex-digit hash of the names and contents of the .py files under package_dir
    that mention numba (the kernel files and their helpers).
    """
    digest = hashlib.sha1()
    for root, dirs, files in os.walk(package_dir):
        dirs[:] = sorted(d for d in dirs if d != '__pycache__')
        for name in sorted(f for f in files if f.endswith('.py')):
            path = os.path.join(root, name)
            with open(path, 'rb') as fh:
                text = fh.read()
            if b'numba' in text:
                digest.update(os.path.relpath(path, package_dir).encode())
                digest.update(text)
    return digest.hexdigest()[:16]


def cache_root() -> str:
    """The per-user folder holding one cache folder per source version."""
    base = os.environ.get('XDG_CACHE_HOME') or os.path.join(os.path.expanduser('~'), '.cache')
    return os.path.join(base, 'deformable_haptics', 'numba')


def default_cache_dir() -> str:
    """The per-user numba cache directory of these sources (not created here)."""
    return os.path.join(cache_root(), sources_stamp())


def prune_stale(keep: str, now_s: float | None = None) -> list:
    """Remove the sibling cache folders of ``keep`` unused for STALE_AFTER_S; their paths."""
    root = os.path.dirname(keep)
    now_s = time.time() if now_s is None else now_s
    removed = []
    try:
        entries = list(os.scandir(root))
    except OSError:
        return removed
    for entry in entries:
        if entry.path == keep or not entry.is_dir(follow_symlinks=False):
            continue
        try:
            if now_s - entry.stat().st_mtime > STALE_AFTER_S:
                shutil.rmtree(entry.path)
                removed.append(entry.path)
        except OSError:
            pass                 # in use or gone: another process's business
    return removed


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
        os.utime(path)                  # in use: not stale for prune_stale
    except OSError:
        return ''
    prune_stale(path)
    os.environ[ENV_VAR] = path  # for child processes (the servo process, tests' nodes)
    numba = sys.modules.get('numba')
    if numba is not None:
        # numba read the environment when it was imported; its cache locator reads the
        # config each time a cached function is decorated, so this still applies to ours.
        numba.config.CACHE_DIR = path
    return path


CACHE_DIR = configure_cache_dir()
