"""Running a batch on Dask: one task per run, each writing its own ``OUT/runs/NAME/``.

Each task (:func:`run_one`) hashes the run's input files and settings; when
``OUT/runs/NAME/batch.json`` holds the same key the earlier result is returned as it was
(``reused``), otherwise the folder is rebuilt by ``imunav analyze`` of that run
(:func:`imunav.batch._adapter.analyze_run`). A run that fails is an outcome with its
one-line error, never an exception: the batch goes on. A worker that dies mid-task is
the scheduler's business: it reschedules the task on another worker (Dask's
``distributed.scheduler.allowed-failures``, 3 by default); the half-written folder of
the dead attempt has no ``batch.json`` and is rebuilt. Only when a task kills every
worker it meets (``KilledWorker``) does the run become a failed row, and it is not
remembered, so the next invocation tries it again.

:func:`run` submits the tasks to a local cluster of ``workers`` processes (one thread
each: the analysis is CPU-bound Python and numba), to the cluster at ``scheduler``, or
to a :class:`distributed.Client` passed in, collects the outcomes as they complete
(progress with counts and ETA), and writes ``summary.csv``, ``summary.parquet`` and
``cohort.html``.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import shutil
import time
import traceback
import uuid
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

from .._version import __version__
from ..errors import ImunavError
from .manifest import Manifest, RunSpec, read_manifest

__all__ = [
    "RunOutcome",
    "BatchProgress",
    "input_key",
    "run_one",
    "run",
    "BATCH_JSON",
]

BATCH_JSON = "batch.json"
"""The file in ``OUT/runs/NAME/`` that records the run's input key and outcome; written
last, so a run without it was never finished."""

Status = Literal["ok", "doubtful", "failed"]


@dataclass(frozen=True)
class RunOutcome:
    """What one run of a batch gave."""

    name: str
    status: Status
    """``ok``; ``doubtful`` (analysed, but its own checks flag it: see ``reasons``);
    ``failed`` (no analysis: see ``error``)."""
    error: str = ""
    """One line: why the run failed ('' otherwise)."""
    reasons: tuple[str, ...] = ()
    """Why it is doubtful (or failed), one sentence each."""
    metrics: dict[str, Any] = field(default_factory=dict)
    """The run's ``metrics.json`` ({} when it failed)."""
    input_key: str = ""
    """SHA-256 of the input files' contents and the settings (see :func:`input_key`)."""
    reused: bool = False
    """True when the result was taken from an earlier invocation (nothing recomputed)."""
    seconds: float = 0.0
    """Wall time of the analysis (of the original computation when reused), s."""
    cpu_seconds: float = 0.0
    """CPU time of the worker process meanwhile (all its threads: the analysis and the
    worker's own event loop), s; on a busy machine a steadier cost than ``seconds``."""
    out_dir: str = ""
    """``OUT/runs/NAME``."""
    report: str = ""
    """Path of its ``report.html`` ('' when none was written)."""
    remember: bool = True
    """False for outcomes that say nothing about the inputs (the worker was lost): they
    are not stored, so the next invocation computes the run."""


@dataclass(frozen=True)
class BatchProgress:
    """Where a batch stands, after each finished run."""

    done: int
    total: int
    ok: int
    doubtful: int
    failed: int
    reused: int
    elapsed_s: float
    """Since the tasks were submitted, s."""
    eta_s: float
    """Estimated time to the last run, s (NaN before the first computed run)."""
    last: str
    """Name of the run that just finished."""


# --------------------------------------------------------------------------- one run


def _hash_path(h: Any, p: Path) -> None:
    """Feed a file's (or a bag folder's files') names and contents into ``h``."""
    if p.is_dir():
        files = sorted(q for q in p.rglob("*") if q.is_file())
        h.update(f"dir:{len(files)}\n".encode())
        for q in files:
            h.update(f"{q.relative_to(p).as_posix()}\n".encode())
            _hash_path(h, q)
        return
    if not p.exists():
        h.update(f"missing:{p.name}\n".encode())
        return
    try:
        with p.open("rb") as f:
            h.update(hashlib.file_digest(f, "sha256").digest())
    except OSError as err:
        h.update(f"unreadable:{p.name}:{err.errno}\n".encode())


def input_key(spec: RunSpec, options: Sequence[str] = (), *, fuse: bool = False) -> str:
    """SHA-256 (hex) of what decides a run's result: the imunav version, the options
    (batch-wide, then the run's), ``fuse`` and the contents of every input file, in order. Paths
    do not enter it: moving the data elsewhere does not redo the run."""
    h = hashlib.sha256()
    head = {"imunav": __version__, "options": [*options, *spec.options],
            "n": [len(spec.circles), len(spec.driving)], **({"fuse": True} if fuse else {})}
    h.update(json.dumps(head, sort_keys=True).encode())
    for role, paths in (("circles", spec.circles), ("driving", spec.driving)):
        for p in paths:
            h.update(f"\n{role}\n".encode())
            _hash_path(h, Path(p))
    return h.hexdigest()


def _one_line(err: BaseException) -> str:
    if isinstance(err, ImunavError):
        text = str(err)
    elif isinstance(err, OSError) and err.strerror:
        text = f"{err.filename}: {err.strerror}" if err.filename else err.strerror
    else:
        where = traceback.extract_tb(err.__traceback__)
        at = f" (at {Path(where[-1].filename).name}:{where[-1].lineno}; please report it)" \
            if where else ""
        text = f"internal error {type(err).__name__}: {err}{at}"
    return " ".join(text.split()) or type(err).__name__


def _outcome_from_json(d: dict[str, Any], metrics: dict[str, Any]) -> RunOutcome:
    keep = {k: v for k, v in d.items() if k in RunOutcome.__dataclass_fields__}
    keep["reasons"] = tuple(keep.get("reasons", ()))
    return RunOutcome(**{**keep, "metrics": metrics})


def _reuse(run_dir: Path, key: str) -> RunOutcome | None:
    try:
        d = json.loads((run_dir / BATCH_JSON).read_text(encoding="utf-8"))
        if d.get("input_key") != key:
            return None
        metrics = {}
        mj = run_dir / "metrics.json"  # also of a run its quality checks failed
        if d.get("status") != "failed" or mj.is_file():
            metrics = json.loads(mj.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return _outcome_from_json(d, metrics)


def run_one(spec: RunSpec, run_dir: str | Path, options: Sequence[str] = (), *,
            force: bool = False, fuse: bool = False) -> RunOutcome:
    """One batch task: ``imunav analyze`` of ``spec`` into ``run_dir`` (or the stored
    outcome when its inputs and settings are unchanged); never raises for a bad run.
    ``fuse``: also ``imunav fuse`` of the driving run into ``run_dir/fusion/``; its numbers
    are the outcome's ``metrics["fusion"]``."""
    from ._adapter import analyze_run, fuse_run, fusion_metrics
    from .summary import assess

    out = Path(run_dir)
    key = input_key(spec, options, fuse=fuse)
    if not force:
        old = _reuse(out, key)
        if old is not None:  # paths as they are now (OUT may have been moved)
            report = out / "report.html"
            fused = fusion_metrics(out / "fusion") if fuse else {}
            metrics = {**old.metrics, "fusion": fused} if fused else old.metrics
            return RunOutcome(**{**asdict(old), "reasons": old.reasons, "reused": True,
                                 "metrics": metrics,
                                 "out_dir": str(out),
                                 "report": str(report) if report.is_file() else ""})
    if out.exists():  # OUT/runs/NAME belongs to the batch: nothing of an older run lingers
        shutil.rmtree(out)
    out.mkdir(parents=True)
    t0, c0 = time.perf_counter(), time.process_time()
    # the run's warnings go into its row, not into a worker's log nobody reads
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            metrics = analyze_run(spec.circles, spec.driving, out, [*options, *spec.options])
        except Exception as err:  # noqa: BLE001 - every failure is this run's row
            metrics, failure = None, err
        else:
            failure = None
        fuse_error = ""
        if fuse and failure is None and metrics is not None:
            try:
                metrics = {**metrics, "fusion": fuse_run(spec.driving, out / "fusion",
                                                         [*options, *spec.options])}
            except Exception as err:  # noqa: BLE001 - the analysis stands; say why
                fuse_error = f"fusion failed: {_one_line(err)}"
    seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    if failure is not None or metrics is None:
        line = _one_line(failure) if failure is not None else "no metrics"
        outcome = RunOutcome(name=spec.name, status="failed", error=line, reasons=(line,),
                             input_key=key, seconds=seconds, cpu_seconds=cpu,
                             out_dir=str(out))
    else:
        status, reasons = assess(metrics)
        said = " ".join(map(str, metrics.get("warnings") or ()))
        extra = [" ".join(str(w.message).split()) for w in caught  # imunav's own, not
                 if f"{os.sep}imunav{os.sep}" in str(w.filename)]     # libraries' notices
        extra = [f"warning: {w}" for w in dict.fromkeys(extra) if w and w not in said]
        fq = metrics.get("fusion") or {}
        if fq.get("quality") == "doubtful":
            extra.append(f"fusion: {fq.get('quality_reason') or 'doubtful'}")
        if fuse_error:
            extra.append(fuse_error)
        if extra and status == "ok":
            status = "doubtful"
        reasons = (*reasons, *extra)
        report = out / "report.html"
        outcome = RunOutcome(name=spec.name, status=status, reasons=reasons,
                             error="; ".join(reasons) if status == "failed" else "",
                             metrics=metrics, input_key=key, seconds=seconds,
                             cpu_seconds=cpu, out_dir=str(out),
                             report=str(report) if report.is_file() else "")
    record = {k: v for k, v in asdict(outcome).items() if k not in ("metrics", "reused")}
    tmp = out / (BATCH_JSON + ".tmp")
    tmp.write_text(json.dumps(record, indent=1) + "\n", encoding="utf-8")
    tmp.replace(out / BATCH_JSON)
    return outcome


# --------------------------------------------------------------------------- the batch


@contextlib.contextmanager
def _connect(client: Any, scheduler: str | None, workers: int) -> Iterator[Any]:
    try:
        import distributed
    except ImportError as err:
        raise ImunavError("imunav batch needs Dask's distributed; install it with "
                          "pip install 'imunav[batch]'") from err
    if client is not None:
        yield client
        return
    if scheduler:
        try:
            c = distributed.Client(scheduler, timeout="10s")
        except (OSError, TimeoutError) as err:
            raise ImunavError(f"--scheduler {scheduler}: cannot connect ({err}); start "
                              "`dask scheduler` there (and `dask worker ADDRESS`) or check "
                              "the address") from err
        with c:
            yield c
        return
    if workers < 1:
        raise ImunavError(f"--workers {workers}: give at least 1 worker process")
    # dashboard ':0': the scheduler's HTTP server (health, metrics) takes a free port; with
    # None it still takes 8787 and warns when another cluster on the machine has it
    cluster = distributed.LocalCluster(n_workers=workers, threads_per_worker=1,
                                       processes=True, host="127.0.0.1",
                                       dashboard_address=":0", silence_logs=logging.ERROR)
    with cluster, distributed.Client(cluster) as c:
        yield c


def _lost(spec: RunSpec, run_dir: Path, err: BaseException) -> RunOutcome:
    msg = " ".join(str(err).split())
    return RunOutcome(name=spec.name, status="failed", remember=False, out_dir=str(run_dir),
                      error=f"the worker running it was lost ({type(err).__name__}: {msg}); "
                            "it is computed again by the next invocation",
                      reasons=(f"worker lost ({type(err).__name__})",))


def run(manifest: Manifest | str | Path, out_dir: str | Path, *,
        options: Sequence[str] = (), workers: int = 2, scheduler: str | None = None,
        client: Any = None, progress: Callable[[BatchProgress], None] | None = None,
        force: bool = False, fuse: bool = False) -> Any:
    """Analyse every run of ``manifest`` on Dask into ``out_dir``; returns the summary as
    a :class:`pyarrow.Table` (one row per run, manifest order, see
    :func:`imunav.batch.summary.summary_table`) after writing ``summary.csv``,
    ``summary.parquet`` and ``cohort.html`` into ``out_dir``.

    ``options``: ``imunav analyze`` argument tokens for every run (a run's own options
    come after them and win). ``client``: a :class:`distributed.Client` to use (it is
    left open); otherwise ``scheduler`` (``tcp://HOST:PORT``, the workers must see the
    input paths and ``out_dir``) or a local cluster of ``workers`` processes.
    ``force``: recompute runs whose stored results are still valid. ``fuse``: also run
    ``imunav fuse`` (the GPS/INS filter) on every drive; its numbers become ``fusion.*``
    columns.
    """
    from ._adapter import analyze_args
    from .summary import summary_table, write_outputs

    m = manifest if isinstance(manifest, Manifest) else read_manifest(manifest)
    out = Path(out_dir).resolve()
    opts = tuple(options)
    analyze_args(["circles"], ["driving"], out, opts)  # a bad batch option fails here, once
    runs_dir = out / "runs"
    runs_dir.mkdir(parents=True, exist_ok=True)
    outcomes: dict[str, RunOutcome] = {}
    with _connect(client, scheduler, workers) as c:
        from distributed import as_completed

        tag = uuid.uuid4().hex[:8]
        futures = {
            c.submit(run_one, spec, str(runs_dir / spec.name), opts, force=force, fuse=fuse,
                     key=f"imunav-run-{spec.name}-{tag}", pure=False): spec
            for spec in m.runs
        }
        t0 = time.perf_counter()
        computed_s = 0.0
        n_computed = 0
        for fut in as_completed(futures):
            spec = futures[fut]
            try:
                o = fut.result()
            except Exception as err:  # noqa: BLE001 - KilledWorker, a lost connection...
                o = _lost(spec, runs_dir / spec.name, err)
            finally:
                fut.release()
            outcomes[spec.name] = o
            if not o.reused:
                n_computed += 1
                computed_s = time.perf_counter() - t0
            if progress is not None:
                progress(_progress(outcomes, len(m.runs), t0, computed_s, n_computed, o.name))
    rows = [outcomes[s.name] for s in m.runs]
    table = summary_table(rows, out)
    write_outputs(table, out)
    return table


def _progress(outcomes: dict[str, RunOutcome], total: int, t0: float, computed_s: float,
              n_computed: int, last: str) -> BatchProgress:
    vals = list(outcomes.values())
    done = len(vals)
    left = total - done
    rate = computed_s / n_computed if n_computed else float("nan")
    eta = 0.0 if left == 0 else rate * left
    return BatchProgress(done=done, total=total,
                         ok=sum(o.status == "ok" for o in vals),
                         doubtful=sum(o.status == "doubtful" for o in vals),
                         failed=sum(o.status == "failed" for o in vals),
                         reused=sum(o.reused for o in vals),
                         elapsed_s=time.perf_counter() - t0, eta_s=eta, last=last)
