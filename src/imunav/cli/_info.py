"""``imunav info PATH... [--json]``: what is in a recording and what was inferred."""

from __future__ import annotations

import argparse

from ._common import add_common_args, import_options, set_result

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "info",
        help="streams, message types, counts, rates, gaps, units and clocks of recordings",
        description="Summarise recordings: every stream found, and every inference made.",
    )
    p.add_argument("paths", nargs="+", metavar="PATH",
                   help="bag (.bag, ROS 2 folder, .db3, .mcap), CSV or text log")
    add_common_args(p, imports=True)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..io import info_json, info_text, load

    rec = load(args.paths, import_options(args))
    print(info_text(rec))
    set_result(args, info_json(rec))
    return 0
