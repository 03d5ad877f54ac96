"""Fixtures of the tests on the OpenHaptics binding's C test double (hd_double/hd_double.c).

- ``hd_path``: the double built once per test module (``libhd_double.so``, gcc);
- ``hd``: the double loaded with ctypes, its state reset before and after the test.
"""
import ctypes
import importlib.util
import os

import pytest

from repo_paths import HD_DOUBLE

_spec = importlib.util.spec_from_file_location('hd_double_build',
                                               os.fspath(HD_DOUBLE / 'build.py'))
_build = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_build)


@pytest.fixture(scope='module')
def hd_path(tmp_path_factory):
    return _build.build_hd_double(tmp_path_factory.mktemp('hd_double'))


@pytest.fixture
def hd(hd_path):
    lib = ctypes.CDLL(hd_path)
    lib.hdDoubleMaxForceSet.restype = ctypes.c_double
    lib.hdDoubleForceSets.restype = ctypes.c_long
    lib.hdDoubleNonzeroForcesAfterFault.restype = ctypes.c_long
    lib.hdDoubleTicks.restype = ctypes.c_long
    lib.hdDoubleRampTicksLeft.restype = ctypes.c_long
    lib.hdDoubleSetPoseRamp.argtypes = [ctypes.c_double * 3, ctypes.c_long]
    lib.hdDoubleInjectFaultAfterTicks.argtypes = [ctypes.c_long]
    lib.hdDoubleSetNominal.argtypes = [ctypes.c_double] * 4
    lib.hdDoubleReset()
    yield lib
    lib.hdDoubleReset()
