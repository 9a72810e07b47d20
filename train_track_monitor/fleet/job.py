"""The ``fleet`` job: every bag an estimate task on Dask, the runs into the store, then the fusion.

Dask (``dask.distributed``) does the scheduling: an embedded ``LocalCluster``
(processes, one thread each: the estimator is numpy-bound and holds the GIL
between BLAS calls) or, with ``scheduler``, the cluster at that address. A
worker that dies has its task re-run by the scheduler elsewhere; tasks write
through ``store.commit_run`` (temp dir + rename), so no half-written
partition can appear.

Order of work for a line without a reference: the first pending bag (in the
order given) is estimated alone and becomes the line's chainage reference
(offset 0, scale 1); if it fails, the next one is tried. Then all other bags
go out at once with the reference broadcast to the workers. A run whose id
(its bag's content hash) is in the store already is skipped unless
``overwrite``: a resumed job redoes only what it had not finished.
"""
from __future__ import annotations

import contextlib
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from . import store as st
from .align import Reference
from .fuse import fuse_line
from .run import process_bag, run_id_of


@dataclass
class JobResult:
    ok: list[dict] = field(default_factory=list)
    failed: list[dict] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    reference: str | None = None
    fused_points: int = 0
    workers: int = 0


@contextlib.contextmanager
def dask_client(scheduler: str | None = None, workers: int = 2):
    """A ``distributed.Client``: to ``scheduler`` if given, else to an embedded LocalCluster of
    ``workers`` processes with one thread each. Worker processes are spawned: a script that calls
    this needs the ``if __name__ == "__main__":`` guard (the console script has it)."""
    # quiet workers: spawned processes read their log level from the environment when they import
    # distributed (a worker's last heartbeat after the scheduler closed is logged as an error)
    os.environ.setdefault("DASK_LOGGING__DISTRIBUTED", "critical")
    from distributed import Client, LocalCluster
    for name in ("distributed", "distributed.nanny", "distributed.scheduler", "distributed.worker"):
        logging.getLogger(name).setLevel(logging.ERROR)
    if scheduler:
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise st.StoreError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from exc
        try:
            yield client
        finally:
            client.close()
        return
    # port 0 everywhere: the scheduler's HTTP server would otherwise take (or warn about) 8787
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                      scheduler_port=0, silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
        yield client


def load_reference(store: Path, line: str) -> Reference | None:
    p = st.partition(store, "reference", line) / st.PART
    if not p.is_file():
        return None
    t = pq.read_table(p)
    run_id = t.schema.metadata.get(b"run_id", b"").decode() if t.schema.metadata else ""
    x = t.column("chainage_m").to_numpy()
    return Reference.from_profile(run_id, x, t.column("left_m").to_numpy(), t.column("right_m").to_numpy(),
                                  float(np.round(np.median(np.diff(x)), 9)))


def make_reference(store: Path, line: str, run_id: str) -> Reference:
    """The line's reference is a copy of the reference run's profile (its chainage is the datum)."""
    t = pq.read_table(st.partition(store, "profile", line, run_id) / st.PART)
    t = t.replace_schema_metadata({"run_id": run_id})
    st.write_table_atomic(t, st.partition(store, "reference", line) / st.PART)
    return load_reference(store, line)


def run_fleet(bags: list[str], store: str | Path, line: str, scheduler: str | None = None, workers: int = 2,
              overwrite: bool = False, params: str | None = None, progress=None, client=None) -> JobResult:
    """The whole ``fleet`` command; ``progress(done, total)`` is called as runs finish."""
    st.check_line(line)
    missing = [b for b in bags if not Path(b).exists()]
    if missing:
        more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
        raise st.StoreError(f"no such bag: {missing[0]}{more}")
    store = st.open_store(store, create=True)
    st.clean(store)
    done = st.committed_runs(store)
    out = JobResult()
    pending: list[tuple[str, str]] = []
    seen: set[str] = set()
    for b in bags:
        rid = run_id_of(b)
        if rid in seen:
            continue
        seen.add(rid)
        if rid in done and not overwrite:
            out.skipped.append(rid)
        else:
            pending.append((str(b), rid))
    if overwrite:
        for _, rid in pending:
            old = done.get(rid)
            if old is not None:
                st.remove_run(store, old["line"], rid)
    total = len(pending)
    ref = None if overwrite and any(done.get(r, {}).get("is_reference") for _, r in pending) else \
        load_reference(store, line)
    if ref is None and overwrite:
        _drop_reference(store, line)
    if not pending:                                       # all done already: no cluster needed
        out.reference = ref.run_id if ref is not None else None
        st.write_runs(store)
        fused = st.partition(store, "fused", line) / st.PART
        out.fused_points = pq.read_metadata(fused).num_rows if fused.is_file() else 0
        return out
    with (contextlib.nullcontext(client) if client is not None else dask_client(scheduler, workers)) as cl:
        out.workers = len(cl.scheduler_info().get("workers", {}))
        finished = 0
        while ref is None and pending:                    # the line's first run becomes its reference
            bag, rid = pending.pop(0)
            row = cl.submit(process_bag, bag, rid, line, str(store), None, params, pure=False).result()
            finished += 1
            _count(out, row)
            if progress is not None:
                progress(finished, total)
            if row["status"] == "ok":
                ref = make_reference(store, line, rid)
                out.reference = rid
        if pending:
            from distributed import as_completed
            ref_f = cl.scatter(ref, broadcast=True)
            futs = [cl.submit(process_bag, bag, rid, line, str(store), ref_f, params, pure=False,
                              key=f"run-{rid}") for bag, rid in pending]
            for f in as_completed(futs):
                finished += 1
                _count(out, f.result())
                if progress is not None:
                    progress(finished, total)
    st.write_runs(store)
    if ref is not None:
        out.reference = out.reference or ref.run_id
        out.fused_points = fuse_line(store, line).num_rows
    st.clean(store)
    return out


def _count(out: JobResult, row: dict) -> None:
    (out.ok if row["status"] == "ok" else out.failed).append(row)


def _drop_reference(store: Path, line: str) -> None:
    p = st.partition(store, "reference", line)
    if p.exists():
        import shutil
        shutil.rmtree(p)
