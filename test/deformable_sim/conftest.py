"""Fixtures shared by the physics-core tests."""
import tracemalloc

import pytest

from benchmarks.real_meshes import _press_control


@pytest.fixture(scope='session')
def press():
    """``press(model, force_n=0.5, nodes=10)``: a control pressing the top of ``model``."""
    return _press_control


def _traced_peak(fn, reps: int) -> int:
    """Peak traced allocation [bytes] over ``reps`` calls of ``fn`` after one warm-up call
    (JIT, first-call caches).
    """
    fn()
    tracemalloc.start()
    tracemalloc.reset_peak()
    base = tracemalloc.get_traced_memory()[0]
    for _ in range(reps):
        fn()
    peak = tracemalloc.get_traced_memory()[1] - base
    tracemalloc.stop()
    return peak


@pytest.fixture
def traced_peak():
    """``traced_peak(fn, reps)``: what the hot path allocates at its peak [bytes]."""
    return _traced_peak


def _grown_bytes(integ, model, control, steps: int = 50) -> int:
    """Bytes that stay allocated [bytes] after ``steps`` steps of ``integ`` (dt 1 ms,
    ``control``), measured after three warm-up steps (JIT, warm start); tracemalloc's
    own bookkeeping excluded.
    """
    s0, s1 = model.state(), model.state()
    for _ in range(3):
        integ.step(s0, s1, 1e-3, control)
        s0, s1 = s1, s0
    tracemalloc.start()
    try:
        before = tracemalloc.take_snapshot()
        for _ in range(steps):
            integ.step(s0, s1, 1e-3, control)
            s0, s1 = s1, s0
        after = tracemalloc.take_snapshot()
    finally:
        tracemalloc.stop()
    return sum(d.size_diff for d in after.compare_to(before, 'filename') if d.size_diff > 0
               and 'tracemalloc' not in str(d.traceback))


@pytest.fixture
def grown_bytes():
    """``grown_bytes(integ, model, control, steps=50)``: what stepping leaves allocated."""
    return _grown_bytes
