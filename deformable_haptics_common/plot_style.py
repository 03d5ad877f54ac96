"""Plot styling shared by the experiments and benchmarks: every series visible, titles that fit.

Two series with the same values (scheme C and C_barycentric, A and B at small
loads) used to be drawn in one colour style each, the later one exactly on top
of the earlier, so the reader saw one line. :func:`series_style` gives series
``k`` its own colour, marker, line style and a line width and marker size that
shrink with ``k``: a later series drawn over an earlier one shows as a thin
dashed line with small markers inside the earlier one's wide line and large
hollow markers. On long series the markers are staggered (``markevery``
offsets), so coinciding curves show alternating markers.

:func:`subplots` makes a figure with matplotlib's constrained layout (titles,
labels and legends are kept inside the figure) on the Agg backend;
:func:`wrap_title` wraps a title to the width of its axes instead of letting
it run past the figure's edge; :func:`finish_axes` does title, labels, grid
and legend in one call.

matplotlib is imported only by :func:`subplots` (it is the ``plots`` extra);
the other functions work on the axes they are given.
"""
from __future__ import annotations

import textwrap

__all__ = ['MARKERS', 'LINESTYLES', 'series_style', 'subplots', 'wrap_title', 'finish_axes']

#: Marker per series index (cycled), chosen to differ in outline, not only in size.
MARKERS = ('o', 's', '^', 'D', 'v', 'P', 'X', '<', '>', '*')
#: Line style per series index (cycled).
LINESTYLES = ('-', '--', '-.', ':')


def series_style(index: int, *, points: int | None = None, marker_count: int = 12,
                 filled: bool = False) -> dict:
    """Keyword arguments for ``ax.plot`` that keep series ``index`` visible over the others.

    Args:
        index: the series' position among those on the axes (0 first), >= 0.
        points: the number of points the series has; above ``marker_count`` the
            markers are thinned to about ``marker_count`` and staggered by series,
            None: a marker on every point.
        marker_count: markers per long series.
        filled: filled markers (default hollow, so a marker under another shows).

    Returns:
        dict with color, marker, linestyle, linewidth, markersize,
        markerfacecolor, markeredgewidth and, for long series, markevery.
    """
    if not isinstance(index, int) or index < 0:
        raise ValueError(f'index must be a series position >= 0, got {index!r}')
    if marker_count < 1:
        raise ValueError(f'marker_count must be >= 1, got {marker_count!r}')
    style = {
        'color': f'C{index % 10}',
        'marker': MARKERS[index % len(MARKERS)],
        'linestyle': LINESTYLES[index % len(LINESTYLES)],
        # Earlier series wider: a later identical one stays visible inside it.
        'linewidth': max(2.8 - 0.55 * index, 0.9),
        'markersize': max(9.0 - 1.5 * index, 3.5),
        'markeredgewidth': 1.3,
    }
    if not filled:
        style['markerfacecolor'] = 'none'
    if points is not None and points > marker_count:
        every = max(1, points // marker_count)
        # Stagger the markers of successive series along the curve.
        style['markevery'] = ((index * every) // 4 % every, every)
    return style


def subplots(nrows: int = 1, ncols: int = 1, *, figsize=None, **kwargs):
    """``matplotlib.pyplot.subplots`` on the Agg backend with constrained layout.

    ``squeeze`` defaults to False (axes always a 2-D array); other keywords are
    passed on. Returns (figure, axes).
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    kwargs.setdefault('squeeze', False)
    kwargs.setdefault('layout', 'constrained')
    return plt.subplots(nrows, ncols, figsize=figsize, **kwargs)


def wrap_title(ax, title: str, *, fontsize: float | None = None, **kwargs) -> None:
    """Set ``title`` on ``ax``, wrapped onto lines that fit the axes' width.

    The width comes from the axes' position in its figure (inches) and the
    title font size, about 0.55 em per character.
    """
    fig = ax.get_figure()
    if fontsize is None:
        import matplotlib
        fontsize = matplotlib.rcParams['axes.titlesize']
        if isinstance(fontsize, str):
            from matplotlib.font_manager import FontProperties
            fontsize = FontProperties(size=fontsize).get_size_in_points()
    width_in = ax.get_position().width * fig.get_figwidth()
    chars = max(12, int(width_in * 72.0 / (0.55 * float(fontsize))))
    text = '\n'.join(textwrap.fill(part, chars) for part in str(title).split('\n'))
    ax.set_title(text, fontsize=fontsize, **kwargs)


def finish_axes(ax, title: str, xlabel: str, ylabel: str, *, legend: bool = True,
                **legend_kwargs) -> None:
    """Wrapped title, axis labels, a light grid and (when there are labelled series) a legend.

    ``legend_kwargs`` are passed to ``ax.legend`` (e.g. fontsize, ncol, loc).
    """
    wrap_title(ax, title)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, which='both', alpha=0.3)
    if legend:
        handles, labels = ax.get_legend_handles_labels()
        if handles:
            legend_kwargs.setdefault('fontsize', 8)
            ax.legend(**legend_kwargs)
