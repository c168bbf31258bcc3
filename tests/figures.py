"""What makes a figure readable, checked by matplotlib itself: every axes
labelled, nothing overlapping, nothing cut off at the figure's edges."""

from __future__ import annotations

import itertools

from matplotlib.transforms import Bbox


def _labelled(ax, which):
    """Whether ``ax`` or an axes sharing that axis with it has a label."""
    shared = ax.get_shared_x_axes() if which == "x" else ax.get_shared_y_axes()
    return any(getattr(other, f"get_{which}label")() for other in shared.get_siblings(ax) if other.axison)


def _overlap(first: Bbox, second: Bbox) -> bool:
    meet = Bbox.intersection(first, second)
    return meet is not None and meet.width > 0.5 and meet.height > 0.5


def _inside(box: Bbox, frame: Bbox) -> bool:
    """Within the figure, to half a pixel."""
    low = box.x0 >= frame.x0 - 0.5 and box.y0 >= frame.y0 - 0.5
    return low and box.x1 <= frame.x1 + 0.5 and box.y1 <= frame.y1 + 0.5


def assert_readable(name, fig):
    """Every axes of ``fig`` has an x and a y label (its own or that of an
    axes it shares the axis with) unless it is given over to a legend; no
    two of the figure's titles, axis labels and legends overlap, nor do two
    axes' extents with their tick labels; and every one of them lies within
    the figure, none cut off at its edges."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    texts, extents, legends = [], [], []
    for k, ax in enumerate(fig.axes):
        extents.append((f"axes {k}", ax.get_tightbbox(renderer)))
        if not ax.axison:
            assert ax.get_legend() is not None, f"{name}: axes {k} is neither drawn nor a legend"
            texts.append((f"legend of axes {k}", ax.get_legend().get_window_extent(renderer)))
            continue
        if hasattr(ax, "_colorbar"):
            # A colorbar is labelled along its length only.
            assert ax.get_xlabel() or ax.get_ylabel(), f"{name}: the colorbar of axes {k} lacks a label"
        else:
            assert _labelled(ax, "x") and _labelled(ax, "y"), f"{name}: axes {k} lacks an axis label"
        for part in (ax.title, ax.xaxis.label, ax.yaxis.label):
            if part.get_text():
                texts.append((f"axes {k} {part.get_text()!r}", part.get_window_extent(renderer)))
        if ax.get_legend() is not None:
            legends.append((f"legend of axes {k}", ax.get_legend().get_window_extent(renderer)))
    if fig._suptitle is not None:
        texts.append(("suptitle", fig._suptitle.get_window_extent(renderer)))
        extents.append(("suptitle", texts[-1][1]))
    for k, legend in enumerate(fig.legends):
        texts.append((f"figure legend {k}", legend.get_window_extent(renderer)))
        extents.append(texts[-1])
    for what, box in texts + extents + legends:
        assert _inside(box, fig.bbox), f"{name}: {what} is cut off at the figure's edge"
    for (a, box_a), (b, box_b) in itertools.chain(
        itertools.combinations(texts + legends, 2), itertools.combinations(extents, 2)
    ):
        assert not _overlap(box_a, box_b), f"{name}: {a} overlaps {b}"
