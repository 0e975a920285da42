"""``imunav batch MANIFEST -o OUT [--workers N | --scheduler ADDRESS] [analyze options]``
and ``imunav batch --discover DIR > manifest.csv``."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from ..errors import ImunavError
from ._analyze import add_analysis_args
from ._common import add_common_args, add_import_args, data_out, set_result
from ._options import check_options, number_in

__all__ = ["register", "run", "analyze_tokens"]

_OWN = ("out", "quiet", "progress")
"""Options of the analyze groups that are the batch's own, not passed to each run."""


def register(sub) -> None:
    p = sub.add_parser(
        "batch",
        help="analyse many runs (a manifest) on a local or Dask cluster, with a cohort report",
        description="Run `imunav analyze` on every run of MANIFEST (CSV: name,circles,driving"
                    "[,options], several files of one run separated by ';'; or TOML [[run]] "
                    "tables), each as one Dask task writing OUT/runs/NAME/; then write "
                    "OUT/summary.csv, OUT/summary.parquet and OUT/cohort.html. Runs whose "
                    "inputs and settings are unchanged since the last invocation are not "
                    "recomputed. The analysis and import options below apply to every run; "
                    "a run's own options in the manifest come after them.",
    )
    p.add_argument("manifest", nargs="?", metavar="MANIFEST",
                   help="the manifest (.csv or .toml)")
    b = p.add_argument_group("batch")
    b.add_argument("--workers", default=2, metavar="N",
                   type=number_in(1, 512, integer=True, flag="--workers",
                                  what="the number of worker processes"),
                   help="worker processes of the local cluster (default 2)")
    b.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="use the Dask cluster at tcp://HOST:PORT instead of a local one (its "
                        "workers must see the recordings and OUT at the same paths)")
    b.add_argument("--fuse", action="store_true",
                   help="also run `imunav fuse` (the GPS/INS filter and its outage test) on "
                        "every drive, into OUT/runs/NAME/fusion/; its numbers join the "
                        "summary as fusion.*")
    b.add_argument("--force", action="store_true",
                   help="recompute every run, even those whose stored results are current")
    b.add_argument("--discover", default=None, metavar="DIR",
                   help="print a manifest (CSV) of the recordings under DIR, pairing circles "
                        "and driving runs by name, and list on stderr what is not used")
    add_common_args(p, imports=False)  # the batch's own; the import options go to every run
    n_before = len(p._actions)
    add_analysis_args(p)
    add_import_args(p)
    for action in p._actions[n_before:]:  # only what the user gives is passed to the runs
        action.default = argparse.SUPPRESS
        action.required = False
        if action.dest == "out":
            action.help = "output folder (runs/NAME/, summary.csv, summary.parquet, cohort.html)"
    p.set_defaults(func=run, quiet=False, progress=False, out=None)
    p.set_defaults(_parser_actions=p._actions[n_before:])


def analyze_tokens(args: argparse.Namespace) -> list[str]:
    """The ``imunav analyze`` argument tokens of the analysis/import options given."""
    toks: list[str] = []
    for action in args._parser_actions:
        if action.dest in _OWN or not hasattr(args, action.dest):
            continue
        value = getattr(args, action.dest)
        if action.nargs == 0:
            if value:
                toks.append(action.option_strings[0])
        else:
            toks += [action.option_strings[-1], str(value)]
    return toks


def _discover(args: argparse.Namespace) -> int:
    from ..batch import discover, manifest_csv_text

    if args.out:
        raise ImunavError("--discover writes the manifest to stdout; redirect it "
                          "(imunav batch --discover DIR > manifest.csv) instead of -o")
    if args.json == "-":
        raise ImunavError("--discover writes the manifest to standard output; give --json "
                          "a file (--json discover.json)")
    found = discover(args.discover)
    out = data_out(args)  # the manifest is the data: written even with --quiet
    out.write(manifest_csv_text(found.manifest.runs))
    out.flush()
    set_result(args, {"runs": len(found.manifest),
                      "not_used": [{"path": str(p), "why": why} for p, why in found.unpaired]})
    if not args.quiet:
        print(f"imunav batch: {len(found.manifest)} runs paired; "
              f"{len(found.unpaired)} recordings not used", file=sys.stderr)
        for path, why in found.unpaired:
            print(f"  not used: {path}: {why}", file=sys.stderr)
    return 0


def _progress_printer(enabled: bool):
    def show(p) -> None:
        if not enabled:
            return
        eta = "" if not math.isfinite(p.eta_s) else f", ETA {p.eta_s:.0f} s"
        print(f"[{p.done}/{p.total}] {p.last}: {p.ok} ok, {p.doubtful} doubtful, "
              f"{p.failed} failed, {p.reused} reused ({p.elapsed_s:.0f} s{eta})",
              file=sys.stderr, flush=True)

    return show


def run(args: argparse.Namespace) -> int:
    check_options(args)
    if args.discover is not None:
        if args.manifest is not None:
            raise ImunavError("give either MANIFEST or --discover DIR, not both")
        return _discover(args)
    if args.manifest is None:
        raise ImunavError("no MANIFEST; give a manifest file (or --discover DIR to write one)")
    if not args.out:
        raise ImunavError("no output folder; give -o OUT")
    from ..batch import run as run_batch

    tty = bool(getattr(sys.stderr, "isatty", lambda: False)())
    show = _progress_printer(not args.quiet and (args.progress or tty))
    from ..batch.manifest import absolute_path_options

    options = absolute_path_options(analyze_tokens(args), Path.cwd())
    table = run_batch(args.manifest, args.out, options=options,
                      workers=int(args.workers), scheduler=args.scheduler, progress=show,
                      force=args.force, fuse=args.fuse)
    status = table.column("status").to_pylist()
    reused = sum(bool(v) for v in table.column("reused").to_pylist())
    set_result(args, {"runs": len(status), "ok": status.count("ok"),
                      "doubtful": status.count("doubtful"), "failed": status.count("failed"),
                      "reused": reused, "summary_csv": str(Path(args.out) / "summary.csv"),
                      "cohort_html": str(Path(args.out) / "cohort.html")})
    if not args.quiet:
        out = Path(args.out)
        print(f"imunav batch: {len(status)} runs: {status.count('ok')} ok, "
              f"{status.count('doubtful')} doubtful, {status.count('failed')} failed "
              f"({reused} reused unchanged)\n"
              f"summary: {out / 'summary.csv'}, {out / 'summary.parquet'}\n"
              f"cohort report: {out / 'cohort.html'}")
        names = table.column("name").to_pylist()
        errors = table.column("error").to_pylist()
        bad = [(n, e) for n, s, e in zip(names, status, errors, strict=True) if s == "failed"]
        for n, e in bad[:10]:
            print(f"  failed: {n}: {e}")
        if len(bad) > 10:
            print(f"  ... and {len(bad) - 10} more failed runs (see the cohort report)")
    return 0
