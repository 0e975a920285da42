"""The figures' renderer: a process forked at the start of a command that prepares
matplotlib while the command reads and analyses its data, then draws the figures.

Importing matplotlib and the report's plot code costs about 0.8 s of CPU, and its first
figure more (fonts loaded, the mathtext parser built for the log axes' ``10^k`` labels).
On two cores that work need not wait for the analysis: :func:`start_renderer` forks a
:class:`imunav._parallel.Helper` that runs :func:`prepare_figures` on the second core
while this process goes on (it never imports matplotlib itself); the command then hands
it the finished values and the function that draws them (``helper.submit(fn, *values)``),
and it draws them, sharing them with one more forked process (``fork_map``), with the
same code on the same values as in one process. Where nothing can be forked the same
call runs here.

This module imports nothing heavy: the command imports it before its own work.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial

from .._parallel import Helper, start_helper

__all__ = ["REPORT_LAYOUTS", "prepare_figures", "start_renderer", "draw_figures",
           "draw_report"]


def prepare_figures(dpi: int = 100, layouts: Sequence[tuple] = ()) -> None:
    """Import matplotlib and the report's figure code, and draw one throwaway figure at
    ``dpi`` with what the figures use (lines, markers, a legend, a title, log axes with
    their mathtext tick labels) so that its fonts, glyphs and parser are ready; then make
    the empty figures of ``layouts`` ahead (:func:`imunav.report.figures.make_figures_ahead`)."""
    import numpy as np

    from . import document  # noqa: F401 - matplotlib, the figure helpers, the captions
    from . import figures as F

    fig, ax = F.new_figure(1, 2)
    t = np.linspace(1.0, 1000.0, 50)
    F.plot_series(ax[0], t, {"a": np.sin(t), "b": np.cos(t)}, ylabel="value (unit)",
                  title="prepare")
    ax[1].loglog(t, 1e-3 * t, "o-", ms=3, label="x")
    ax[1].loglog(t, 1e-4 / np.sqrt(t), ":", label="y")
    ax[1].grid(True, which="both", alpha=0.3)
    ax[1].legend(fontsize="small", title="fit", title_fontsize="x-small")
    F.render_png(fig, dpi=dpi)
    F.make_figures_ahead(layouts)


REPORT_LAYOUTS = (
    (1, 1, 6.5, 5.5, False, True), *[(1, 1, 9.0, 3.4, False, True)] * 6,
    (2, 2, 11, 6.5, True, True), (1, 2, 13, 4.2, False, True), (1, 3, 14, 5, False, True),
    (2, 1, 9, 6, True, True), (1, 3, 13, 4.2, False, True),
)
"""The layouts (:func:`imunav.report.figures.new_figure` arguments) the report's figures
ask for, made ahead by the renderer while the analysis runs (a layout missing here is
made when asked)."""


def draw_figures(analysis, metrics: dict):
    """:func:`imunav.report.document.draw_figures` of the values: every figure but the
    fusion's, what a command hands to its renderer while its fusion still runs."""
    from .document import draw_figures as draw

    return draw(analysis, metrics)


def draw_report(analysis, metrics: dict, drawn=None, later=()):
    """:func:`imunav.report.document.build_report` of the values, the figures of ``drawn``
    (:func:`draw_figures`' answer) not drawn again and those of ``later`` left out (what a
    command hands to its renderer: this module's name is all the command needs to import
    for it)."""
    from .document import build_report

    return build_report(analysis, metrics, drawn=drawn, later=later)


def start_renderer(dpi: int = 100, layouts: Sequence[tuple] = REPORT_LAYOUTS) -> Helper:
    """A :class:`~imunav._parallel.Helper` preparing the figures at ``dpi`` (and the empty
    figures of ``layouts``: default the report's) on another core from now on (use it as
    ``with start_renderer() as r: ... r.submit(draw, values) ... r.result()``)."""
    return start_helper(partial(prepare_figures, dpi, tuple(layouts)))
