"""``imunav analyze --circles CIRCLES... --driving DRIVING... -o OUT``: the whole lab
analysis with a self-contained report."""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from dataclasses import replace

from ..io.options import allowed_values
from ._common import add_common_args, import_options, set_result
from ._heading import add_tilt_arg, tilt_setting
from ._options import BadOption, check_options, number_in

__all__ = ["register", "run", "execute", "add_analysis_args", "settings_from_args", "number_in",
           "check_options", "BadOption"]


def add_analysis_args(p: argparse.ArgumentParser) -> None:
    """Options shared by ``analyze`` and ``demo``."""
    p.add_argument("-o", "--out", required=True, metavar="OUT",
                   help="output folder (report.html, metrics.json, CSVs, figures/)")
    g = p.add_argument_group("analysis")
    g.add_argument("--declination", default=None, metavar="DEG",
                   type=number_in(-180.0, 180.0, flag="--declination", what="the declination", unit="deg"),
                   help="magnetic declination, degrees east (default: WMM at the first fix)")
    g.add_argument("--min-speed", default=3.0, metavar="MPS",
                   type=number_in(0.0, 100.0, flag="--min-speed", what="the minimum speed", unit="m/s"),
                   help="score heading against GPS course only above this speed (default 3)")
    g.add_argument("--model", choices=["auto", "2d", "3d"], default="auto",
                   help="magnetometer calibration model (default auto)")
    g.add_argument("--min-coverage", default=300.0, metavar="DEG",
                   type=number_in(0.0, 360.0, lo_open=True, flag="--min-coverage",
                                  what="the heading coverage",
                                  unit="deg"),
                   help="heading coverage the circles must reach (default 300 deg)")
    g.add_argument("--cutoff", default=None, metavar="HZ",
                   type=number_in(0.0, 10.0, lo_open=True, auto=True, flag="--cutoff",
                                  what="the complementary-filter cut-off", unit="Hz"),
                   help="complementary-filter cut-off in Hz, or 'auto' to choose it on the "
                        "first half of the GPS course (default: the heading module's)")
    g.add_argument("--gps-lag", default="auto", metavar="S|auto",
                   type=number_in(-5.0, 5.0, auto=True, flag="--gps-lag", what="the GPS latency", unit="s"),
                   help="seconds the GPS stamps are late (default auto: estimated once and "
                        "used for the heading scores, the velocity and the dead reckoning)")
    g.add_argument("--velocity-method", choices=["auto", "lab", "interp", "gps_ls"],
                   default="auto",
                   help="forward-velocity bias removal (default auto: with --pitch auto, "
                        "the method and pitch with the lowest RMS on held-out GPS fixes among "
                        "the plausible ones)")
    g.add_argument("--pitch", choices=["auto", "none", "ypr", "acc", "gps"], default="auto",
                   help="pitch for the velocity's gravity leak (default auto: see "
                        "--velocity-method)")
    add_tilt_arg(g)
    g.add_argument("--dr-heading", choices=["auto", "acf", "cf", "gyro", "mag"],
                   default="auto",
                   help="heading of the dead reckoning (default auto: of acf, cf and mag the "
                        "one closest to the GPS course; acf without GPS)")
    g.add_argument("--allan", default=None, metavar="ALLAN_JSON",
                   help="JSON from `imunav allan` (a stationary recording of this unit): "
                        "its measured noise budget is shown next to the datasheet's")
    g.add_argument("--no-ahrs", action="store_true", help="do not run Madgwick/Mahony")
    g.add_argument("--no-swap-check", action="store_true",
                   help="analyse even when the circles run turns less than the driving run")
    g.add_argument("--no-figures", action="store_true",
                   help="do not write figures/*.png (the report still embeds them)")
    g.add_argument("--no-report", action="store_true",
                   help="metrics.json, calibration.json and CSVs only (no report, no figures)")
    o = p.add_argument_group("output")
    o.add_argument("--progress", action="store_true",
                   help="show progress even when stderr is not a terminal")


def settings_from_args(args: argparse.Namespace):
    from ..analyze import AnalyzeSettings

    check_options(args)
    s = AnalyzeSettings(declination_deg=args.declination, min_speed_mps=args.min_speed,
                        calibration_model=args.model, min_coverage_deg=args.min_coverage,
                        run_ahrs=not args.no_ahrs, swap_check=not args.no_swap_check,
                        gps_latency_s=None if args.gps_lag == "auto" else float(args.gps_lag),
                        deadreckon_heading=args.dr_heading)
    from ..heading import HeadingSettings

    hs = HeadingSettings(tilt_compensate=tilt_setting(args.tilt_compensate))
    if args.cutoff is not None:
        hs = replace(hs, cutoff_hz=args.cutoff)
    s = replace(s, heading=hs)
    if args.velocity_method != "auto" or args.pitch != "auto":
        from ..velocity import VelocitySettings

        s = replace(s, velocity=VelocitySettings(method=args.velocity_method,
                                                 pitch_source=args.pitch))
    if args.allan is not None:
        s = replace(s, allan=load_allan_noise(args.allan), allan_source=str(args.allan))
    return s


def load_allan_noise(path: str):
    """The measured :class:`imunav.noise.ImuNoise` of an ``imunav allan`` JSON file."""
    import json
    from pathlib import Path

    from ..allan import AllanAnalysis
    from ..errors import ImunavError

    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as err:
        raise ImunavError(f"--allan {path}: cannot read it ({err.strerror})") from err
    except ValueError as err:
        raise ImunavError(f"--allan {path}: not JSON ({err}); give the file written by "
                          "`imunav allan ... --json`") from err
    try:
        return AllanAnalysis.from_json(data).imu_noise()
    except ImunavError as err:
        raise ImunavError(f"--allan {path}: {err}") from err
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        raise ImunavError(f"--allan {path}: not an `imunav allan` result "
                          f"({type(err).__name__}: {err})") from err


def register(sub) -> None:
    p = sub.add_parser(
        "analyze",
        help="the whole lab analysis of a circles run and a driving run, with a report",
        description="Calibrate on the circles run; heading, forward velocity, dead reckoning "
                    "on the driving run; compare with GPS; write report.html, metrics.json, "
                    "calibration.json, CSV time series and figures into OUT.",
    )
    p.add_argument("--circles", nargs="+", required=True, metavar="CIRCLES",
                   help="the going-in-circles run (one or more files of the same run)")
    p.add_argument("--driving", nargs="+", required=True, metavar="DRIVING",
                   help="the driving run (e.g. an IMU CSV and the GPS bag of the same drive)")
    add_analysis_args(p)
    add_common_args(p, imports=True)
    g = p.add_argument_group("per-run overrides")
    g.add_argument("--circles-mag-units", choices=allowed_values("mag_units"), default=None,
                   help="magnetometer units of the circles run only")
    g.add_argument("--driving-mag-units", choices=allowed_values("mag_units"), default=None,
                   help="magnetometer units of the driving run only")
    p.set_defaults(func=run)


def execute(args: argparse.Namespace, prog=None):
    """Import, analyse and write exactly as ``imunav analyze`` does with these parsed
    arguments; returns (:class:`~imunav.analyze.Analysis`, :class:`~imunav.analyze.OutputFiles`).
    ``imunav batch`` runs each manifest entry through this, so a batch run is this command."""
    from ..analyze import analyze, load_runs, start_outputs, write_outputs

    settings = settings_from_args(args)
    opts = import_options(args)
    copts = replace(opts, mag_units=args.circles_mag_units) if args.circles_mag_units else None
    dopts = replace(opts, mag_units=args.driving_mag_units) if args.driving_mag_units else None
    if prog is not None:
        prog.note("importing the two runs")
    from ..report.renderer import start_renderer

    # the report's renderer prepares matplotlib on another core during import and analysis
    with start_renderer() if not args.no_report else contextlib.nullcontext() as renderer:
        t_imp = time.perf_counter()
        circles, driving = load_runs(args.circles, args.driving, opts, circles_options=copts,
                                     driving_options=dopts)
        t_imp = time.perf_counter() - t_imp
        started = []  # while the fusion runs on the other core: the CSVs, the other figures

        def meanwhile(part):
            started.append(start_outputs(part, args.out, report=not args.no_report,
                                         progress=prog, renderer=renderer))

        a = replace(analyze(circles, driving, settings, progress=prog, meanwhile=meanwhile),
                    import_seconds=t_imp)
        files = write_outputs(a, args.out, figures=not args.no_figures,
                              report=not args.no_report, progress=prog, renderer=renderer,
                              started=started[0] if started else None)
    return a, files


def run(args: argparse.Namespace) -> int:
    t_start = time.perf_counter()
    from ..analyze import summary_text
    from ._progress import StageProgress

    prog = StageProgress.from_args(args)
    a, files = execute(args, prog)
    prog.done("analysis written")
    print(summary_text(a, files, wall_s=time.perf_counter() - t_start), file=sys.stdout)
    set_result(args, metrics_result(a))
    return 0


def metrics_result(analysis) -> dict:
    """``--json`` of ``analyze`` and ``demo``: the numbers of ``metrics.json``."""
    from ..report.metrics import collect_metrics

    return collect_metrics(analysis)
