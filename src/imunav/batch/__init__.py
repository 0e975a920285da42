"""``imunav batch``: many recordings at once, on one machine or a Dask cluster.

* :mod:`~imunav.batch.manifest`: the runs of a batch (CSV or TOML), :func:`read_manifest`;
* :mod:`~imunav.batch.discover`: a manifest from a folder tree, :func:`discover`;
* :mod:`~imunav.batch.execute`: one Dask task per run (``imunav analyze`` of that run into
  ``OUT/runs/NAME/``, skipped when its inputs and settings are unchanged), :func:`run`;
* :mod:`~imunav.batch.summary`: the summary table (``summary.csv``, ``summary.parquet``);
* :mod:`~imunav.batch.cohort`: ``cohort.html``.

Example::

    from imunav.batch import run
    table = run("manifest.csv", "out", workers=2)   # a pyarrow.Table, one row per run
"""

from __future__ import annotations

from .cohort import build_cohort_html
from .discover import Discovery, discover
from .execute import BATCH_JSON, BatchProgress, RunOutcome, input_key, run, run_one
from .manifest import (
    Manifest,
    ManifestError,
    RunSpec,
    manifest_csv_text,
    parse_manifest_csv,
    parse_manifest_toml,
    read_manifest,
)
from .summary import BatchFiles, assess, failure_reason, key_numbers, summary_table

__all__ = [
    "run",
    "run_one",
    "RunSpec",
    "Manifest",
    "ManifestError",
    "RunOutcome",
    "BatchProgress",
    "BatchFiles",
    "Discovery",
    "BATCH_JSON",
    "read_manifest",
    "parse_manifest_csv",
    "parse_manifest_toml",
    "manifest_csv_text",
    "discover",
    "input_key",
    "assess",
    "key_numbers",
    "failure_reason",
    "summary_table",
    "build_cohort_html",
]
