"""Fixtures shared by the physics-core tests."""
import tracemalloc

import pytest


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
