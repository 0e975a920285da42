"""Plot helpers of the report: each takes a matplotlib ``Axes`` and never calls ``show()``.

Headless and stateless: figures are :class:`matplotlib.figure.Figure` objects (no pyplot
state machine), rendered with the Agg backend by :func:`render_png`. Long series are
decimated with a min/max envelope (:func:`decimate`) so that a one-hour, 40 Hz run plots a
few thousand points and still shows every spike; big lines are rasterized.

Units at this edge: degrees, gauss, metres, m/s, seconds; every axis label says which.
Angles are plotted wrapped to (-180, 180] with the line broken at each wrap.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")  # headless, whatever the user's default backend is

import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

__all__ = [
    "decimate",
    "break_wraps",
    "new_figure",
    "make_figures_ahead",
    "render_png",
    "plot_series",
    "plot_angle_series",
    "plot_mag_xy",
    "plot_track",
    "plot_scatter_compare",
    "plot_error_growth",
    "ellipse_points",
]

_MAX_POINTS = 4000
_COLORS = ("#0a5cad", "#d1495b", "#2a9d8f", "#e9a03b", "#6a4c93", "#444444")


def decimate(x: np.ndarray, *ys: np.ndarray, max_points: int = _MAX_POINTS):
    """``x`` and ``ys`` thinned to about ``max_points`` with a min/max envelope of ``ys[0]``.

    The samples are cut into ``max_points / 2`` buckets; from each, the samples holding the
    minimum and the maximum of the first series are kept (in time order), so peaks survive.
    Returns ``(x, *ys)``; short inputs come back unchanged. NaN-safe (an all-NaN bucket keeps
    its first sample).
    """
    x = np.asarray(x)
    n = x.shape[0]
    if n <= max_points or not ys:
        return (x, *ys)
    nb = max(1, max_points // 2)
    size = int(np.ceil(n / nb))
    nb = int(np.ceil(n / size))
    pad = nb * size - n
    key = np.asarray(ys[0], float)
    filled = np.where(np.isfinite(key), key, np.nan)
    padded = np.concatenate([filled, np.full(pad, np.nan)]).reshape(nb, size)
    allnan = np.all(np.isnan(padded), axis=1)
    safe_lo = np.where(np.isnan(padded), np.inf, padded)
    safe_hi = np.where(np.isnan(padded), -np.inf, padded)
    lo = np.argmin(safe_lo, axis=1)
    hi = np.argmax(safe_hi, axis=1)
    lo[allnan] = 0
    hi[allnan] = 0
    base = np.arange(nb) * size
    idx = np.unique(np.concatenate([base + lo, base + hi]))
    idx = idx[idx < n]
    return (x[idx], *(np.asarray(y)[idx] for y in ys))


def break_wraps(angle_deg: np.ndarray, jump_deg: float = 180.0) -> np.ndarray:
    """A float copy of a wrapped angle series with NaN where it jumps by more than
    ``jump_deg`` (so a plotted line does not draw a vertical stroke at the +/-180 wrap)."""
    a = np.asarray(angle_deg, float).copy()
    if a.shape[0] >= 2:
        jump = np.abs(np.diff(a)) > jump_deg
        a[1:][jump] = np.nan
    return a


_MADE: dict[tuple, list] = {}
"""Empty ``(Figure, axes)`` pairs made ahead by :func:`make_figures_ahead`, by layout."""


def make_figures_ahead(layouts: Sequence[tuple]) -> None:
    """Make the empty figures of ``layouts`` now (each ``(nrows, ncols, width_in,
    height_in, sharex, squeeze)``: :func:`new_figure`'s arguments), for :func:`new_figure`
    to hand out later: a process that waits for its data (the report's renderer) builds
    the axes meanwhile (an eighth of a report's drawing time). The same calls make the
    same empty figure whenever they run: the figures drawn on them are the same."""
    for lay in layouts:
        _MADE.setdefault(tuple(lay), []).append(_make_figure(*lay))


def new_figure(nrows: int = 1, ncols: int = 1, *, width_in: float = 9.0,
               height_in: float = 3.4, sharex: bool = False, squeeze: bool = True):
    """A headless ``(Figure, axes)`` pair; axes as ``Figure.subplots`` returns them (one
    made ahead for this layout if there is one, :func:`make_figures_ahead`).

    Margins are fixed in inches (room for a title, tick labels and axis labels) instead
    of matplotlib's constrained layout, which measures every text and took half of the
    rendering time of a report.
    """
    ahead = _MADE.get((nrows, ncols, width_in, height_in, sharex, squeeze))
    if ahead:
        return ahead.pop()
    return _make_figure(nrows, ncols, width_in, height_in, sharex, squeeze)


def _make_figure(nrows: int, ncols: int, width_in: float, height_in: float, sharex: bool,
                 squeeze: bool):
    fig = Figure(figsize=(width_in, height_in), dpi=100)
    row_h = height_in / nrows
    fig.subplots_adjust(left=0.8 / width_in, right=1.0 - 0.2 / width_in,
                        bottom=0.55 / height_in, top=1.0 - 0.32 / height_in,
                        wspace=0.75 * ncols / max(width_in, 1.0) + 0.05,
                        hspace=0.85 / max(row_h - 0.85, 0.5))
    # titles at y = 1 (plus their pad): where matplotlib's automatic placement puts them
    # when nothing is drawn above the axes (no top ticks or labels here), without measuring
    # every tick label of every axes at each draw to find that out (a fifth of the drawing)
    with matplotlib.rc_context({"axes.titley": 1.0}):
        axes = fig.subplots(nrows, ncols, sharex=sharex, squeeze=squeeze)
    return fig, axes


_MATHTEXT: dict[str, object] = {}
"""One matplotlib ``MathTextParser`` for every figure this process renders (see
:func:`render_png`)."""


def render_png(fig: Figure, *, dpi: int = 100) -> bytes:
    """The figure rendered to PNG bytes with Agg (fast zlib level: plots compress well
    anyway).

    Every Agg renderer makes its own mathtext parser, whose cache of parsed strings is
    keyed by the parser: the ``10^k`` labels of log axes were parsed again for every
    figure (pyparsing, 10-40 ms a label, half of a log-log plot's drawing). The figures of
    this process share one parser instead (the same parse of the same string, so the same
    pixels), and a renderer prepared with :func:`imunav.report.renderer.prepare_figures`
    hands its parsed labels down to the processes it forks.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)
    fig.set_dpi(dpi)  # savefig draws at ``dpi``: the renderer made here is the one it uses
    renderer = canvas.get_renderer()
    if hasattr(renderer, "mathtext_parser"):
        if "agg" not in _MATHTEXT:
            _MATHTEXT["agg"] = renderer.mathtext_parser
        renderer.mathtext_parser = _MATHTEXT["agg"]
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, pil_kwargs={"compress_level": 2})
    return buf.getvalue()


def _finish(ax: Axes, xlabel: str, ylabel: str, title: str | None, legend: bool) -> None:
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title, fontsize=11)
    ax.grid(True, alpha=0.3)
    if legend and ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8, loc="best")


def plot_series(ax: Axes, t_s: np.ndarray, series: Mapping[str, np.ndarray], *,
                ylabel: str, xlabel: str = "time since first IMU sample (s)",
                title: str | None = None, max_points: int = _MAX_POINTS,
                styles: Mapping[str, dict] | None = None) -> Axes:
    """Time series on one axis: ``series`` maps a legend label to an array like ``t_s``."""
    for i, (label, y) in enumerate(series.items()):
        tt, yy = decimate(np.asarray(t_s, float), np.asarray(y, float), max_points=max_points)
        kw = {"color": _COLORS[i % len(_COLORS)], "lw": 1.0}
        if styles and label in styles:
            kw.update(styles[label])
        ax.plot(tt, yy, label=label, rasterized=tt.shape[0] > 2000, **kw)
    _finish(ax, xlabel, ylabel, title, legend=len(series) > 1 or bool(styles))
    return ax


def plot_angle_series(ax: Axes, t_s: np.ndarray, series: Mapping[str, np.ndarray], *,
                      ylabel: str, title: str | None = None,
                      xlabel: str = "time since first IMU sample (s)",
                      max_points: int = _MAX_POINTS,
                      styles: Mapping[str, dict] | None = None) -> Axes:
    """Angle series in degrees, wrapped to (-180, 180], lines broken at the wrap."""
    for i, (label, y) in enumerate(series.items()):
        tt, yy = decimate(np.asarray(t_s, float), np.asarray(y, float), max_points=max_points)
        yy = break_wraps(180.0 - np.mod(180.0 - yy, 360.0))
        kw = {"color": _COLORS[i % len(_COLORS)], "lw": 1.0}
        if styles and label in styles:
            kw.update(styles[label])
        ax.plot(tt, yy, label=label, rasterized=tt.shape[0] > 2000, **kw)
    ax.set_ylim(-185, 185)
    ax.set_yticks([-180, -90, 0, 90, 180])
    _finish(ax, xlabel, ylabel, title, legend=len(series) > 1)
    return ax


def ellipse_points(center: Sequence[float], axes: Sequence[float], angle_rad: float,
                   n: int = 361) -> tuple[np.ndarray, np.ndarray]:
    """Points of an ellipse (centre, semi-axes, tilt of the first axis from +x)."""
    th = np.linspace(0.0, 2.0 * np.pi, n)
    a, b = float(axes[0]), float(axes[1])
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    x = a * np.cos(th)
    y = b * np.sin(th)
    return center[0] + c * x - s * y, center[1] + s * x + c * y


def plot_mag_xy(ax: Axes, raw_xy: np.ndarray, corrected_xy: np.ndarray | None = None, *,
                ellipse_xy: tuple[np.ndarray, np.ndarray] | None = None,
                unit: str = "gauss", title: str | None = None,
                max_points: int = _MAX_POINTS) -> Axes:
    """Magnetometer horizontal components (body x, y) before and after correction.

    ``raw_xy``/``corrected_xy`` are (N, 2) in ``unit``; ``ellipse_xy`` the fitted ellipse
    outline (x, y) in the same unit.
    """
    raw_xy = np.asarray(raw_xy, float)
    step = max(1, raw_xy.shape[0] // max_points)
    ax.plot(raw_xy[::step, 0], raw_xy[::step, 1], ".", ms=2, color=_COLORS[1], alpha=0.5,
            label="before (raw)", rasterized=True)
    if corrected_xy is not None:
        c = np.asarray(corrected_xy, float)
        ax.plot(c[::step, 0], c[::step, 1], ".", ms=2, color=_COLORS[0], alpha=0.5,
                label="after hard/soft-iron correction", rasterized=True)
    if ellipse_xy is not None:
        ax.plot(ellipse_xy[0], ellipse_xy[1], "-", color="k", lw=1.2, label="fitted ellipse")
    ax.axhline(0, color="#999", lw=0.6)
    ax.axvline(0, color="#999", lw=0.6)
    ax.set_aspect("equal", adjustable="datalim")
    _finish(ax, f"magnetic field, body x (forward) ({unit})",
            f"magnetic field, body y (right) ({unit})", title, legend=True)
    return ax


def plot_track(ax: Axes, tracks: Mapping[str, tuple[np.ndarray, np.ndarray]], *,
               title: str | None = None, max_points: int = _MAX_POINTS,
               origin: tuple[float, float] | None = None,
               styles: Mapping[str, dict] | None = None) -> Axes:
    """Trajectories in a local east/north frame (m), equal axes.

    ``tracks`` maps a label to (east m, north m) arrays (UTM); ``origin`` is subtracted
    (default: the first point of the first track) so that the axes read in metres from
    the start.
    """
    items = list(tracks.items())
    if origin is None and items:
        e0, n0 = items[0][1]
        ok = np.isfinite(e0) & np.isfinite(n0)
        origin = (float(e0[ok][0]), float(n0[ok][0])) if ok.any() else (0.0, 0.0)
    ox, oy = origin or (0.0, 0.0)
    for i, (label, (e, n)) in enumerate(items):
        e = np.asarray(e, float)
        n = np.asarray(n, float)
        step = max(1, e.shape[0] // max_points)
        kw = {"color": _COLORS[i % len(_COLORS)], "lw": 1.2}
        if styles and label in styles:
            kw.update(styles[label])
        ax.plot(e[::step] - ox, n[::step] - oy, label=label, rasterized=e.shape[0] > 2000, **kw)
        ok = np.isfinite(e) & np.isfinite(n)
        if ok.any():
            ax.plot(e[ok][0] - ox, n[ok][0] - oy, "o", color=kw["color"], ms=5)
    ax.set_aspect("equal", adjustable="datalim")
    _finish(ax, "east from start (m)", "north from start (m)", title, legend=len(items) > 1)
    return ax


def plot_scatter_compare(ax: Axes, x: np.ndarray, y: np.ndarray, *, xlabel: str,
                         ylabel: str, title: str | None = None,
                         max_points: int = _MAX_POINTS) -> Axes:
    """``y`` against ``x`` with the 1:1 line (e.g. w*X' against y''_obs)."""
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    step = max(1, x.shape[0] // max_points)
    ax.plot(x[::step], y[::step], ".", ms=2, alpha=0.4, color=_COLORS[0], rasterized=True)
    if x.size:
        lo = float(min(np.percentile(x, 0.5), np.percentile(y, 0.5)))
        hi = float(max(np.percentile(x, 99.5), np.percentile(y, 99.5)))
        ax.plot([lo, hi], [lo, hi], "--", color="k", lw=1, label="1:1")
    _finish(ax, xlabel, ylabel, title, legend=True)
    return ax


def plot_error_growth(ax: Axes, horizon_s: np.ndarray, curves: Mapping[str, np.ndarray], *,
                      threshold_m: float | None = 2.0, title: str | None = None) -> Axes:
    """Position error against time since the start (fix) of dead reckoning."""
    for i, (label, err) in enumerate(curves.items()):
        h = np.asarray(horizon_s, float)
        e = np.asarray(err, float)
        ok = (h > 0) & (e > 0)  # log axis: the zero at the fix itself is not drawn
        ax.plot(h[ok], e[ok], color=_COLORS[i % len(_COLORS)], lw=1.4, label=label)
    if threshold_m is not None:
        ax.axhline(threshold_m, color="k", ls="--", lw=1, label=f"{threshold_m:g} m")
    ax.set_yscale("log")
    _finish(ax, "time since dead reckoning started (s)", "position error (m)", title,
            legend=True)
    return ax
