"""What the paper study's figures share: a style per method, figures drawn
without pyplot (so that tests can inspect them unsaved), plain tick labels
and how they are written."""

from __future__ import annotations

import os

import numpy as np

from pidjax import paper

# One marker per method, in the order of the study's methods (ZN, IM, then
# the GA for MSE, IAE, ISE, ITAE, ITSE), beside its colour C0 to C6.
MARKERS = ("o", "s", "v", "^", "D", "P", "X")
LEGEND_SIZE = 9
MISSING = "x"
MISSING_LABEL = f"did not happen within the {paper.HORIZON:g} s horizon (drawn at the top)"


def new_figure(**kwargs):
    """A Figure with constrained layout and its own Agg canvas: drawn and
    saved without pyplot's global state, nothing to close."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(layout="constrained", **kwargs)
    FigureCanvasAgg(figure)
    return figure


def method_style(method: str, position: int) -> dict:
    """Line keywords of a method at ``position`` in the study's order. GA
    MSE minimises ISE / 1501, so its optimum is GA ISE's and their lines
    lie on each other: GA MSE's is drawn dashed with hollow markers above
    GA ISE's, so that both show."""
    style = {"color": f"C{position}", "marker": MARKERS[position % len(MARKERS)], "ls": "-"}
    if method == "ga_MSE":
        style.update(ls="--", mfc="none", zorder=3)
    return style


def method_label(method: str, label: str, values: dict | None = None) -> str:
    """``label``, and for GA MSE whether its line lies on GA ISE's (from the
    plotted ``values`` by method, when given)."""
    if method != "ga_MSE" or values is None or "ga_ISE" not in values:
        return label
    if np.allclose(values["ga_MSE"], values["ga_ISE"], rtol=1e-6, equal_nan=True):
        return f"{label} (dashed: on GA ISE's line, the same optimum)"
    return label


def mark_missing(ax, xs, color, marker=MISSING):
    """Points whose value did not happen within the horizon, at ``xs`` on the
    top edge of ``ax``, so that the axis keeps the range of the real data."""
    if len(xs):
        ax.plot(xs, [0.97] * len(xs), marker, ms=9, mew=2, color=color, ls="none", transform=ax.get_xaxis_transform())


def missing_handle(label: str = MISSING_LABEL):
    """The legend entry of :func:`mark_missing`'s points."""
    from matplotlib.lines import Line2D

    return Line2D([], [], marker=MISSING, ms=9, mew=2, color="0.3", ls="none", label=label)


def plain_log(ax, which: str = "xy"):
    """Tick labels as plain numbers (0.01, 0.5, 20) on the log axes of
    ``ax`` named in ``which``, none in powers of ten; call once its limits
    are final (ticks 1-2-5 per decade on a few decades, finer on less than
    one, decades only on many)."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    for name in which:
        axis = ax.xaxis if name == "x" else ax.yaxis
        if axis.get_scale() != "log":
            continue
        low, high = ax.get_xlim() if name == "x" else ax.get_ylim()
        decades = abs(np.log10(high / low))
        subs = (1.0,) if decades > 4 else (1.0, 2.0, 5.0) if decades > 1 else (1.0, 1.2, 1.5, 2.0, 3.0, 5.0, 7.0)
        axis.set_major_locator(LogLocator(subs=subs))
        axis.set_major_formatter(FuncFormatter(lambda value, _: f"{value:g}"))
        axis.set_minor_formatter(NullFormatter())


def percent_above(ax, linear_below: float = 0.1):
    """A y axis for percentages above a best value (>= 0), linear up to
    ``linear_below`` % and logarithmic beyond, ticks as plain numbers
    (0, 0.1, 1, 10, 100)."""
    from matplotlib.ticker import FuncFormatter, NullFormatter

    ax.set_yscale("symlog", linthresh=linear_below, linscale=0.5)
    ax.set_ylim(bottom=0)
    ax.yaxis.set_major_formatter(FuncFormatter(lambda value, _: f"{value:g}"))
    ax.yaxis.set_minor_formatter(NullFormatter())


def legend_axes(ax, handles, title=None, **kwargs):
    """``ax`` given over to a legend: its frame and ticks removed."""
    ax.axis("off")
    ax.legend(handles=handles, loc="center", fontsize=LEGEND_SIZE, title=title, **kwargs)


def save_figures(out: str, figures: dict) -> list[str]:
    """Each ``{file name: Figure}`` written to ``out`` as PNG; the names."""
    for name, figure in figures.items():
        figure.savefig(os.path.join(out, name), dpi=110)
    return list(figures)
