"""A run that kills every worker it is given (Dask's ``KilledWorker``): a failed row saying
so, and nothing remembered: the next invocation computes it."""

from __future__ import annotations

import os
import sys

import pytest
from cohort_runs import write_good

from imunav.batch import BATCH_JSON, Manifest, RunSpec, run

pytestmark = pytest.mark.slow

distributed = pytest.importorskip("distributed")
import cloudpickle  # noqa: E402  (a dependency of distributed)
import dask  # noqa: E402
from distributed.diagnostics.plugin import WorkerPlugin  # noqa: E402

# the workers cannot import this test module: ship the plugin by value
cloudpickle.register_pickle_by_value(sys.modules[__name__])


class DieOnStart(WorkerPlugin):
    """Ends the worker process the moment it starts a task whose key has ``prefix``."""

    name = "imunav-test-die-on-start"

    def __init__(self, prefix: str):
        self.prefix = prefix

    def transition(self, key, start, finish, **kwargs):
        if finish == "executing" and str(key).startswith(self.prefix):
            os._exit(3)


def test_killed_worker_is_a_row_and_is_retried_next_time(tmp_path):
    c, d = write_good(tmp_path / "data", "good", 5, "mcap", 0.0, 1.0)
    # alone: a task merely queued on a worker that dies counts a failure too, and with
    # allowed-failures 0 it would fail with it (the other runs surviving a killed worker
    # is test_batch_run's)
    m = Manifest((RunSpec("doomed", tuple(c), tuple(d)),))
    out = tmp_path / "out"
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        cluster = distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                           host="127.0.0.1", dashboard_address=":0")
        with cluster, distributed.Client(cluster) as client:
            client.register_plugin(DieOnStart("imunav-run-doomed-"))
            rows = {r["name"]: r for r in run(m, out, client=client).to_pylist()}
            doomed = rows["doomed"]
            assert doomed["status"] == "failed" and "KilledWorker" in doomed["error"]
            assert "computed again by the next invocation" in doomed["error"]
            assert not (out / "runs" / "doomed" / BATCH_JSON).exists()
            client.unregister_worker_plugin(DieOnStart.name)
            client.wait_for_workers(1, timeout=60)
            rows = {r["name"]: r for r in run(m, out, client=client).to_pylist()}
    assert rows["doomed"]["status"] == "ok" and not rows["doomed"]["reused"]
