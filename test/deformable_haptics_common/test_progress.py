"""Progress lines (deformable_haptics_common.progress) and plot styles (plot_style)."""
import io

import pytest

from deformable_haptics_common.plot_style import (LINESTYLES, MARKERS, finish_axes,
                                                  series_style, subplots, wrap_title)
from deformable_haptics_common.progress import Progress, format_duration


class FakeClock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_a_line_per_case_with_elapsed_and_eta():
    clock, out = FakeClock(), io.StringIO()
    progress = Progress('gravity', total=4, stream=out, clock=clock, enabled=True)
    clock.t += 2.0
    progress.done('sphere A')
    clock.t += 4.0
    line = progress.done('sphere B', note='stable')
    assert line == '[gravity 2/4  50%] sphere B: 4.0 s (stable) | elapsed 6.0 s, ETA 6.0 s'
    clock.t += 3.0
    progress.done('sphere C')
    clock.t += 3.0
    last = progress.done('sphere D')
    assert last == '[gravity 4/4 100%] sphere D: 3.0 s | total 12.0 s'
    assert out.getvalue().splitlines() == progress.lines
    assert len(progress.lines) == 4


def test_weighted_work_scales_the_eta():
    clock = FakeClock()
    progress = Progress('step', total=10.0, clock=clock, enabled=False, cases=3)
    clock.t += 1.0
    progress.done('642 nodes', work=1.0)
    # 1 s for 1 unit of 10: 9 units (9 s) left, whatever the case count.
    assert progress.eta_s() == pytest.approx(9.0)
    assert progress.lines[0].startswith('[step 1/3  10%] 642 nodes: 1.0 s')


def test_track_writes_after_each_body_and_to_stderr(capsys):
    progress = Progress('stability', total=3, enabled=True)
    seen = []
    for item in progress.track(['a', 'b', 'c'], name=lambda s: f'case {s}'):
        seen.append((item, progress.count))
    assert seen == [('a', 0), ('b', 1), ('c', 2)]
    err = capsys.readouterr().err.splitlines()
    assert [e.split(']')[1].split(':')[0] for e in err] == [' case a', ' case b', ' case c']
    assert err[-1].startswith('[stability 3/3 100%]')


def test_environment_switch_silences(monkeypatch, capsys):
    monkeypatch.setenv('DEFORMABLE_HAPTICS_PROGRESS', '0')
    progress = Progress('quiet', total=1)
    progress.done('only')
    assert capsys.readouterr().err == ''
    assert len(progress.lines) == 1


@pytest.mark.parametrize('total', [0, -1, float('nan'), 'many', None])
def test_bad_total_is_refused_with_what_to_do(total):
    with pytest.raises(ValueError, match='total must be the number of cases'):
        Progress('run', total=total)


def test_bad_label_and_work():
    with pytest.raises(ValueError, match='label'):
        Progress('', total=1)
    with pytest.raises(ValueError, match='work must be >= 0'):
        Progress('run', total=1, enabled=False).done('x', work=-1)


def test_format_duration():
    assert format_duration(0.25) == '0.25 s'
    assert format_duration(12.34) == '12.3 s'
    assert format_duration(125) == '2 min 05 s'
    assert format_duration(3 * 3600 + 180) == '3 h 03 min'
    assert format_duration(float('nan')) == '?'


def test_series_styles_differ_in_every_respect_for_the_first_four():
    styles = [series_style(k) for k in range(4)]
    for key in ('color', 'marker', 'linestyle', 'linewidth', 'markersize'):
        assert len({s[key] for s in styles}) == 4, key
    # Each later series is thinner with smaller markers: it shows inside an earlier one.
    assert all(a['linewidth'] > b['linewidth'] for a, b in zip(styles, styles[1:]))
    assert all(a['markersize'] > b['markersize'] for a, b in zip(styles, styles[1:]))
    assert styles[0]['markerfacecolor'] == 'none'
    assert set(MARKERS[:4]) == {s['marker'] for s in styles}
    assert set(LINESTYLES) == {s['linestyle'] for s in styles}


def test_long_series_get_staggered_markers():
    a, b = series_style(0, points=400), series_style(1, points=400)
    assert a['markevery'][1] == b['markevery'][1] == 33
    assert a['markevery'][0] != b['markevery'][0]
    assert 'markevery' not in series_style(0, points=5)
    with pytest.raises(ValueError, match='index'):
        series_style(-1)


def test_identical_series_both_show_in_the_picture(tmp_path):
    """Two equal curves with series_style: the later one's colour is visible in the PNG."""
    import matplotlib.image as mpimg
    import matplotlib.colors as mcolors
    import numpy as np
    fig, axes = subplots(1, 1, figsize=(4, 3))
    ax = axes[0][0]
    x = np.linspace(0, 1, 200)
    for k in range(2):
        ax.plot(x, x ** 2, label=f's{k}', **series_style(k, points=x.size))
    finish_axes(ax, 'a long title ' * 8, 'x', 'y', legend=False)
    assert '\n' in ax.get_title()            # wrapped to the axes' width
    path = tmp_path / 'two.png'
    fig.savefig(path, dpi=80)
    image = mpimg.imread(path)[..., :3]
    for k in range(2):
        colour = np.array(mcolors.to_rgb(f'C{k}'))
        close = np.all(np.abs(image - colour) < 0.08, axis=-1)
        assert close.sum() > 50, f'series {k} (C{k}) hardly visible: {close.sum()} pixels'


def test_wrapped_title_fits_its_figure(tmp_path):
    fig, axes = subplots(1, 2, figsize=(6, 3))
    for ax in axes[0]:
        wrap_title(ax, 'irregular_sphere, patch load: standard deviation of deviation')
        ax.plot([0, 1], [0, 1])
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    width = fig.bbox.width
    for ax in axes[0]:
        box = ax.title.get_window_extent(renderer)
        assert 0 <= box.x0 and box.x1 <= width, (box, width)
