"""Paths the tests use, all inside the repository (tests never read ../shared)."""
import os
import pathlib

TEST_DIR = pathlib.Path(__file__).resolve().parent
REPO = TEST_DIR.parent
DATA = TEST_DIR / 'data'
MESHES = DATA / 'meshes'
INTERFACES = DATA / 'ros2_jazzy_interfaces'
CONFIG = REPO / 'config'
HD_DOUBLE = TEST_DIR / 'haptic_bridge' / 'hd_double'

ROOT = os.fspath(REPO)
"""The repository root as a string (the working directory of the subprocess tests)."""
