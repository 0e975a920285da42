"""``imunav allan STATIONARY... -o OUT``: IMU noise from a stationary recording.

Writes ``OUT/allan.json`` (per sensor and axis N, B, K in SI and in quoted units, the
curve with its confidence interval, the VN-100 datasheet comparison and the navigation
budget), ``OUT/allan.txt`` (the table) and log-log plots ``OUT/allan_<sensor>.png`` and
``OUT/allan_budget.png``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
from dataclasses import replace
from pathlib import Path

from ..report.renderer import start_renderer
from ._common import add_common_args, import_options, set_result, warn

__all__ = ["register", "run"]

_DPI = 110
"""Resolution of the plots, dots per inch."""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "allan",
        help="Allan deviation and noise parameters (N, B, K) from a stationary recording",
        description=(
            "Overlapping Allan deviation of every gyro, accelerometer and magnetometer axis "
            "of a stationary recording, with confidence intervals; angle/velocity random "
            "walk N, bias instability B and rate random walk K with uncertainties; the "
            "VN-100 datasheet comparison and how long the IMU could navigate without GPS."
        ),
    )
    p.add_argument(
        "paths",
        nargs="+",
        metavar="STATIONARY",
        help="recording(s) of the unit at rest: bag, ROS 2 folder, CSV or text log",
    )
    p.add_argument("-o", "--out", default="allan-out", help="output folder (default: allan-out)")
    p.add_argument(
        "--taus",
        default="octave",
        help="averaging times: octave (default), decade, dense, or seconds "
        "separated by commas, e.g. 0.1,1,10,100",
    )
    p.add_argument(
        "--confidence",
        type=float,
        default=0.683,
        help="confidence level of the intervals (default 0.683 = 1 sigma)",
    )
    p.add_argument(
        "--edf",
        choices=["simple", "greenhall"],
        default="simple",
        help="equivalent degrees of freedom for the intervals: NIST SP 1065 "
        "simple formulas (default) or Greenhall's algorithm",
    )
    p.add_argument(
        "--sensors",
        default="gyro,accel,mag",
        help="comma-separated sensors to analyse (default gyro,accel,mag)",
    )
    p.add_argument(
        "--still",
        action="store_true",
        help="analyse only the longest segment where the unit did not move",
    )
    p.add_argument("--start", type=float, default=None, help="start, s since the first sample")
    p.add_argument("--end", type=float, default=None, help="end, s since the first sample")
    p.add_argument(
        "--bias-compensated",
        choices=["auto", "yes", "no"],
        default="auto",
        help="the gyro rates are already bias-compensated by the unit (auto: yes "
        "when the unit's own yaw/pitch/roll is recorded, i.e. VN-100 $VNYMR)",
    )
    p.add_argument(
        "--speed",
        type=float,
        default=10.0,
        help="vehicle speed for the navigation budget, m/s (default 10)",
    )
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    add_common_args(p, imports=True)
    p.set_defaults(func=run)


def _taus(text: str):
    import numpy as np

    from ..errors import ImunavError

    if text in ("octave", "decade", "dense"):
        return text
    try:
        vals = np.array([float(v) for v in text.split(",") if v.strip()])
    except ValueError as err:
        raise ImunavError(
            f"--taus {text!r}: not octave, decade, dense or a comma-separated list of seconds"
        ) from err
    if vals.size == 0 or not np.all(vals > 0):
        raise ImunavError(f"--taus {text!r}: averaging times must be positive seconds")
    return vals


def run(args: argparse.Namespace) -> int:
    import numpy as np

    # imported before the renderer is forked (it inherits them, and unpickles their values)
    from .. import allan, io, noise  # noqa: F401
    from ..errors import ImunavError

    sensors = tuple(s.strip() for s in args.sensors.split(",") if s.strip())
    bad = [s for s in sensors if s not in ("gyro", "accel", "mag")]
    if bad or not sensors:
        raise ImunavError(
            f"--sensors {args.sensors!r}: use a comma-separated subset of gyro,accel,mag"
        )
    if not (0.0 < args.confidence < 1.0):
        raise ImunavError(f"--confidence {args.confidence}: must be between 0 and 1 (e.g. 0.683)")
    if not (np.isfinite(args.speed) and args.speed >= 0):
        raise ImunavError(f"--speed {args.speed}: must be a non-negative speed in m/s")
    taus = _taus(args.taus)
    source = ", ".join(str(p) for p in args.paths)

    # Several files are several pieces of one stationary session (e.g. split ROS 1 bags):
    # each is read on its own and their IMU streams are joined in time order; a time gap
    # between them becomes a break that no difference straddles.
    options = import_options(args)
    if args.lon_sign == "auto":
        # the Allan deviation reads the IMU only: the GPS longitude sign is not checked
        # against the IMU's turns and field (0.1 s of CPU on 2 h at 40 Hz), unless asked
        options = replace(options, lon_sign="keep")
    # the plots' renderer imports matplotlib on another core while the data are read
    layouts = [(1, 1, 7.0, 5.0, False, True)] * 4  # _draw_plots' figures, made ahead
    with (start_renderer(dpi=_DPI, layouts=layouts) if not args.no_plots
          else contextlib.nullcontext()) as rend:
        return _run(args, options, taus, sensors, source, rend)


def _run(args: argparse.Namespace, options, taus, sensors, source, renderer) -> int:
    import numpy as np

    from ..allan import analyze_stationary, join_imu
    from ..errors import InsufficientDataError
    from ..io import load
    from ..noise import datasheet_noise, navigation_budget

    recs = [load(p, options) for p in args.paths]
    for rec in recs:
        for w in rec.warnings:
            warn(w)
    with_imu = [r for r in recs if r.imu is not None and len(r.imu)]
    if not with_imu:
        recs[0].require_imu("the Allan deviation")  # raises, naming what was found
    imu, notes = join_imu([r.imu for r in with_imu], [", ".join(r.sources) for r in with_imu])
    for w in notes:
        warn(w)
    if args.start is not None or args.end is not None:
        t = imu.stamp_s - imu.stamp_s[0]
        keep = np.ones(len(imu), bool)
        if args.start is not None:
            keep &= t >= args.start
        if args.end is not None:
            keep &= t <= args.end
        if keep.sum() < 64:
            raise InsufficientDataError(
                f"{source}: only {int(keep.sum())} samples between --start and --end; "
                f"the recording is {t[-1]:.1f} s long"
            )
        imu = imu.select(keep)
    comp = {"auto": None, "yes": True, "no": False}[args.bias_compensated]
    analysis = analyze_stationary(
        imu,
        taus=taus,
        sensors=sensors,
        confidence=args.confidence,
        still_only=args.still,
        bias_compensated=comp,
        source=source,
        edf=args.edf,
    )
    for w in analysis.warnings:
        warn(w)

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    doc = analysis.to_json()
    text = [analysis.table()]
    budgets = []
    if "gyro" in analysis.curves and "accel" in analysis.curves:
        budgets = [
            navigation_budget(datasheet_noise(), speed_mps=args.speed),
            navigation_budget(analysis.imu_noise(), speed_mps=args.speed),
        ]
        doc["navigation_budget"] = {
            "datasheet": budgets[0].to_json(),
            "measured": budgets[1].to_json(),
        }
        text.extend(b.table() for b in budgets)
    if renderer is not None:
        renderer.submit(_draw_plots, analysis, budgets)
    (out / "allan.json").write_text(json.dumps(doc, indent=1, allow_nan=False))
    (out / "allan.txt").write_text("\n\n".join(text) + "\n")
    print("\n\n".join(text))

    if renderer is not None:
        for name, png in renderer.result():
            (out / name).write_bytes(png)
    print(f"wrote {out / 'allan.json'}")
    set_result(args, doc)
    return 0


def _draw_plots(analysis, budgets: list) -> list[tuple[str, bytes]]:
    """(file name, PNG bytes) of the log-log plots: one per sensor and the budget, drawn in
    processes forked from this one (:func:`imunav._parallel.fork_map`, one per CPU) on
    fixed margins (:func:`imunav.report.figures.new_figure`: matplotlib's constrained
    layout measured every tick label of the log axes at each draw, 60% of the plots' time)."""
    from .._parallel import fork_map
    from ..allan import plot_allan
    from ..noise import plot_navigation_budget
    from ..report.figures import new_figure, render_png

    def allan_fig(sensor: str):
        fig, ax = new_figure(1, 1, width_in=7.0, height_in=5.0)
        plot_allan(ax, analysis, sensor)
        return fig

    def budget_fig():
        fig, ax = new_figure(1, 1, width_in=7.0, height_in=5.0)
        plot_navigation_budget(ax, budgets)
        return fig

    jobs = [(f"allan_{s}.png", lambda s=s: allan_fig(s)) for s in analysis.curves]
    if budgets:
        jobs.append(("allan_budget.png", budget_fig))
    return fork_map(lambda job: (job[0], render_png(job[1](), dpi=_DPI)), jobs)
