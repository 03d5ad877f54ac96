"""Each benchmark runs in quick mode and writes well-formed results (no timing asserts)."""
import json
import math
import os

import numpy as np
import pytest

from benchmarks.__main__ import BENCHMARKS, main as bench_main
from benchmarks.reference_integrators import ReferenceImplicitEuler, ReferenceSemiImplicitEuler
from deformable_sim import Material, build_model, shapes
from deformable_sim.integrators import ImplicitEuler, SemiImplicitEuler


def _numbers(obj):
    if isinstance(obj, bool) or obj is None:
        return
    if isinstance(obj, (int, float)):
        yield obj
    elif isinstance(obj, dict):
        for v in obj.values():
            yield from _numbers(v)
    elif isinstance(obj, list):
        for v in obj:
            yield from _numbers(v)


EXPECTED_KEYS = {
    'step': ['explicit', 'implicit', 'reference_figures', 'sizes'],
    'work_precision': ['scenarios', 'recommendation'],
    'stability': ['runs', 'counts', 'volume_band_pct'],
    'skip': ['zero_terms', 'sleep', 'active_region'],
    'scaling': ['sizes', 'results'],
}


@pytest.fixture(scope='module')
def quick_runs(tmp_path_factory):
    """Each benchmark's quick run, made once and shared by the tests that read it."""
    runs = {}

    def run(name):
        if name not in runs:
            out = str(tmp_path_factory.mktemp(name))
            assert bench_main([name, '--out', out, '--quick']) == 0
            with open(os.path.join(out, 'results.json')) as fh:
                runs[name] = (out, json.load(fh))
        return runs[name]
    return run


@pytest.mark.slow
@pytest.mark.parametrize('name', sorted(EXPECTED_KEYS))
def test_benchmark_quick_run_writes_results(name, quick_runs):
    out, res = quick_runs(name)
    assert res['benchmark'] == name and res['quick'] is True
    for key in ['machine'] + EXPECTED_KEYS[name]:
        assert key in res, key
    assert res['machine']['cpu_count'] >= 1 and res['machine']['numba']
    nums = list(_numbers(res))
    assert nums and all(math.isfinite(x) for x in nums)
    report = open(os.path.join(out, 'report.md')).read()
    assert report.startswith(f'# Benchmark `{name}`')
    assert res['figures'] and all(os.path.getsize(os.path.join(out, f)) > 0
                                  for f in res['figures'])


@pytest.mark.slow
def test_step_results_cover_both_kernels_and_sizes(quick_runs):
    _, res = quick_runs('step')
    for n in res['sizes']:
        assert set(res['explicit'][str(n)]) == {'fast', 'reference'}
        assert res['explicit'][str(n)]['fast']['ms_per_substep'] > 0


@pytest.mark.slow
def test_stability_counts_add_up(quick_runs):
    _, res = quick_runs('stability')
    assert sum(res['counts'].values()) == len(res['runs'])
    assert all(r['status'] in ('stable', 'recovered', 'refused', 'failed') for r in res['runs'])
    # The explicit integrator refuses (up front, with the reason) what its cap would bind.
    refused = [r for r in res['runs'] if r['status'] == 'refused']
    assert all(r['integrator'] == 'explicit' and 'substep cap' in r['cause'] for r in refused)


def test_servo_entry_is_registered_and_dispatches_or_explains(tmp_path, capsys):
    assert 'servo' in BENCHMARKS and BENCHMARKS['servo'][0] == 'benchmarks.servo_loop'
    try:
        import benchmarks.servo_loop  # noqa: F401
    except ModuleNotFoundError:
        assert bench_main(['servo', '--out', str(tmp_path), '--quick']) == 3
        assert 'not available' in capsys.readouterr().err
    else:
        # The haptics developer's module: its own tests run it; here only the seam.
        assert callable(benchmarks.servo_loop.main)


def test_unknown_benchmark_name_is_rejected(capsys):
    assert bench_main(['nope']) == 2
    assert 'unknown benchmark' in capsys.readouterr().err


@pytest.mark.parametrize('product, reference', [(SemiImplicitEuler, ReferenceSemiImplicitEuler),
                                                (ImplicitEuler, ReferenceImplicitEuler)],
                         ids=['explicit', 'implicit'])
def test_product_kernels_match_the_reference_baseline(product, reference):
    """The step benchmark's baseline (the first kernels) integrates what the product does."""
    phantom = shapes.breast_phantom(2)
    model = build_model(phantom.mesh, fixed_nodes=phantom.fixed, material=Material.tissue())
    ctl = model.control()
    ctl.set_force(phantom.apex, (0.0, 0.1, -0.5))
    ctl.set_attachments([1, 2], [[0.0, 0.0, 0.03], [0.01, 0.0, 0.03]], 50.0)
    if product is ImplicitEuler:
        integrators = [product(model, cg_tolerance=1e-12),
                       reference(model, cg_tolerance=1e-12)]
    else:
        fast = product(model)
        integrators = [fast, reference(model, substeps=fast.substeps_for(2e-3, ctl))]
    out = []
    for integ in integrators:
        s0, s1 = model.state(), model.state()
        work = 0.0
        for _ in range(20):
            work += integ.step(s0, s1, 2e-3, ctl).external_work_j
            s0, s1 = s1, s0
        out.append((s0.particle_q.copy(), work))
    (qa, wa), (qb, wb) = out
    scale = np.abs(qb - model.particle_rest_q).max()
    assert scale > 1e-5
    assert np.abs(qa - qb).max() < 1e-8 * scale + 1e-12
    assert wa == pytest.approx(wb, rel=1e-6)
    assert np.all(qa[phantom.fixed] == model.particle_rest_q[phantom.fixed])
