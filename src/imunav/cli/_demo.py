"""``imunav demo -o OUT``: the whole analysis on simulated runs with known truth."""

from __future__ import annotations

import argparse
import contextlib
import sys
import time

from ._analyze import (
    add_analysis_args,
    check_options,
    metrics_result,
    number_in,
    settings_from_args,
)
from ._common import add_common_args, set_result

__all__ = ["register", "run"]


def register(sub) -> None:
    p = sub.add_parser(
        "demo",
        help="simulate a circles run and a driving run and analyse them (no data needed)",
        description="Simulate the lab's two runs (VN-100 and GPS puck models, known truth), "
                    "run the same analysis as `imunav analyze`, and compare every result "
                    "with the simulation truth in the report and metrics.json.",
    )
    add_analysis_args(p)
    add_common_args(p, imports=False)  # simulated runs: nothing to import
    p.add_argument("--seed", default=0, help="simulation seed (default 0)",
                   type=number_in(0, 2**32 - 1, integer=True, flag="--seed", what="the seed"))
    p.add_argument("--rate", default=40.0, metavar="HZ",
                   type=number_in(5.0, 1000.0, flag="--rate", what="the IMU rate", unit="Hz"),
                   help="IMU rate of the simulated runs (default 40)")
    p.add_argument("--duration", default=None, metavar="S",
                   type=number_in(60.0, 36000.0, flag="--duration", what="the driving run's length", unit="s"),
                   help="length of the driving run, s (default: the scenario's)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    t_start = time.perf_counter()
    check_options(args)
    from ..analyze import run_demo, summary_text
    from ..report.renderer import start_renderer
    from ._progress import StageProgress

    prog = StageProgress.from_args(args)
    prog.note("simulating the circles and driving runs")
    # the report's renderer prepares matplotlib on another core during the analysis
    with start_renderer() if not args.no_report else contextlib.nullcontext() as renderer:
        a, files = run_demo(args.out, seed=args.seed, rate_hz=args.rate,
                            driving_duration_s=args.duration,
                            settings=settings_from_args(args), figures=not args.no_figures,
                            report=not args.no_report, progress=prog, renderer=renderer)
    prog.done("demo written")
    print(summary_text(a, files, wall_s=time.perf_counter() - t_start), file=sys.stdout)
    set_result(args, metrics_result(a))
    return 0
