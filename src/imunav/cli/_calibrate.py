"""``imunav calibrate CIRCLES... -o calibration.json``: hard/soft iron from a circles run."""

from __future__ import annotations

import argparse

from ._common import add_common_args, import_options, set_result, warn

__all__ = ["register", "run", "check_units"]


def register(sub) -> None:
    p = sub.add_parser(
        "calibrate",
        help="fit the magnetometer's hard and soft iron on a 'going in circles' recording",
        description="Fit hard and soft iron to the magnetometer of a circles run and write "
        "calibration.json (gauss). Fails, rather than writing a bad calibration, when the "
        "circles cover less than --min-coverage degrees of heading.",
    )
    p.add_argument("paths", nargs="+", metavar="CIRCLES", help="recording(s) of the circles run")
    p.add_argument("-o", "--output", default="calibration.json",
                   help="calibration file to write (default: calibration.json)")
    p.add_argument("--model", choices=["auto", "2d", "3d"], default="auto",
                   help="2-D ellipse, 3-D ellipsoid, or auto (3-D only with enough tilt)")
    p.add_argument("--min-coverage", type=float, default=300.0, metavar="DEG",
                   help="heading coverage required, degrees (default 300)")
    p.add_argument("--tilt-compensate", action="store_true",
                   help="level the raw field with roll/pitch before a 2-D fit (only when the "
                   "z axis has little hard iron; `imunav heading --tilt-compensate` is the "
                   "usual way)")
    add_common_args(p, imports=True)
    p.set_defaults(func=run)


def check_units(rec, imu, source: str) -> None:
    """Raise when the magnetometer field is out of range for the units it was read in
    (says which ``--mag-units`` to pass, as ``imunav analyze`` does)."""
    from ..calibration import check_field_units

    imu_streams = [st for st in rec.streams if st.kind == "imu"]
    units = "/".join(sorted({st.mag_units for st in imu_streams if st.mag_units}))
    flagged = sum(v for st in imu_streams for k, v in st.skipped.items() if k.startswith("mag"))
    check_field_units(imu, units=units, flagged=flagged, source=source)


def run(args: argparse.Namespace) -> int:
    from ..calibration import fit_calibration
    from ..io import load
    from ..units import GAUSS_PER_TESLA

    rec = load(args.paths, import_options(args))
    for w in rec.warnings:
        warn(w)
    imu = rec.require_imu("magnetometer calibration")
    src = ", ".join(str(p) for p in args.paths)
    check_units(rec, imu, src)
    cal = fit_calibration(imu, model=args.model, min_coverage_deg=args.min_coverage,
                          tilt_compensate=args.tilt_compensate, source=src)
    cal.save(args.output)
    q = cal.quality
    g = GAUSS_PER_TESLA
    hard = ", ".join(f"{v * g:+.4f}" for v in cal.hard_iron_t)
    print(f"{args.output}: model {cal.model}, hard iron [{hard}] G, axis ratio "
          f"{q.axis_ratio:.3f}, radius {q.radius_t * g:.4f} G +/- {100 * q.radius_rel_std:.1f}%, "
          f"coverage {q.coverage_deg:.0f} deg, {q.n_used} samples used, "
          f"{q.n_outliers} outliers rejected")
    for note in cal.notes:
        print(f"  {note}")
    set_result(args, {"file": str(args.output), "calibration": cal.to_json()})
    return 0
