"""Benchmarks of deformable_haptics: ``python -m benchmarks <name> --out DIR [--quick]``.

Each benchmark writes DIR/results.json (machine-readable, with the machine
info), DIR/report.md (tables) and PNG plots. Set-up happens outside the
timed regions, inputs are seeded, numba kernels are warmed up before timing
and every figure is the median of repeats (the minimum is kept beside it:
this machine is shared, and the minimum is the less contended figure).
Benchmarks measure; the tests in test/benchmarks/ only check that
each one runs and writes well-formed results.
"""
