"""One home for embarrassingly parallel work: a pure task mapped over items, serially or on ``dask.distributed``.

Everything that runs many independent computations (``sweep``, ``simulate --monte-carlo``, and
later region and tuning searches) goes through :func:`map_tasks`; nothing else in the package
talks to Dask.

API
---
``Backend(workers=None, scheduler=None)``
    Where the work runs: in this process (the default), on a local cluster of ``workers``
    single-threaded worker processes started for the call (``--workers N``), or on the running
    scheduler at ``scheduler`` (``--scheduler tcp://HOST:PORT``, a user's cluster).  Validated on
    construction (``SpecError`` naming ``--workers`` / ``--scheduler``).
``map_tasks(task, items, *, context=None, backend=Backend(), batch=1, max_batch=None, progress=None, desc="", on_result=None)``
    ``[task(context, item) for item in items]``, in input order, whatever the backend; on a cluster
    ``batch`` items per task, or with ``max_batch`` guided batches (:func:`guided_batches`).
``Session(backend)``
    A context manager keeping one cluster (or scheduler connection) open across several
    ``map_tasks(..., backend=session)`` calls, so that the workers and their caches are reused;
    ``Session(backend).start()`` begins opening it in a background thread (the start-up overlaps the
    caller's own preparations; the ``with`` block waits for it).
``progress_bar(total, enabled, desc, unit="chunk")``
    The package's tqdm bar (``enabled=None``: shown only when stderr is a terminal).

The task contract
-----------------
``task`` is a module-level function (shipped to the workers by reference, so it must be
importable there) and *pure*: its result depends only on ``(context, item)``; any randomness
is seeded from the item (e.g. a per-sample seed), never from the worker, the batch or the
time.  Then the results do not depend on the backend, on how items are split into batches or
on which worker ran what, and the distributed run returns exactly the serial numbers.

``context`` is data shared by every task (a set-up, a scenario): on a cluster it is one task
of its own that the others depend on, so each worker receives it once, not once per task, and
it is recomputed (not lost) if every worker holding it dies.  Expensive
derivations belong in caches of the worker process (the package's ``lru_cache``\\ d symbolic
derivations are such caches: each worker derives once, then reuses).

Failure handling
----------------
A worker that dies mid-run (killed, out of memory) loses nothing: the scheduler re-runs its
unfinished tasks on the other workers (dask's ``distributed.scheduler.allowed-failures``),
and each task's result is stored once at its index, so nothing is duplicated either.
Connecting to a scheduler and waiting for its first worker are bounded by
:data:`~formation_verify.defaults.CONNECT_TIMEOUT` / :data:`~formation_verify.defaults.WORKER_WAIT_TIMEOUT`
(``SpecError("--scheduler", ...)``, exit 2, before any task is submitted); a cluster that has
had no worker for :data:`~formation_verify.defaults.NO_WORKER_TIMEOUT` seconds mid-run raises
:class:`ParallelError` instead of hanging.  An exception raised by a task is re-raised here.
"""
from __future__ import annotations

import logging
import re
import sys
import time
import uuid
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Callable, Sequence

from tqdm import tqdm

from formation_verify.defaults import (CONNECT_TIMEOUT, GUIDED_PARTS, LOCAL_CLUSTER_DASK_CONFIG, MAX_LOCAL_WORKERS,
                                       NO_WORKER_TIMEOUT, POLL_INTERVAL, WORKER_WAIT_TIMEOUT)
from formation_verify.errors import SpecError

__all__ = ["Backend", "Session", "ParallelError", "map_tasks", "progress_bar", "guided_batches"]

_ADDRESS = re.compile(r"^(?:(?P<scheme>tcp|tls)://)?(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(?P<port>\d{1,5})$")


class ParallelError(RuntimeError):
    """The cluster cannot finish the work (e.g. it has had no worker for too long)."""


def progress_bar(total: int, enabled: bool | None, desc: str, unit: str = "chunk") -> Any:
    """A tqdm bar on stderr; ``enabled=None`` shows it only when stderr is a terminal."""
    if enabled is None:
        enabled = sys.stderr.isatty()
    return tqdm(total=total, disable=not enabled, desc=desc, unit=unit, leave=False)


@dataclass(frozen=True)
class Backend:
    """Where :func:`map_tasks` runs: serially (default), ``workers`` local processes, or a running ``scheduler``.

    Parameters
    ----------
    workers : int, optional
        Start a local cluster of this many single-threaded worker processes for the call
        (1 .. :data:`~formation_verify.defaults.MAX_LOCAL_WORKERS`).
    scheduler : str, optional
        Address ``tcp://HOST:PORT`` (or ``HOST:PORT``, or ``tls://HOST:PORT``) of a running
        ``dask scheduler`` with workers that can import this package.

    Raises
    ------
    SpecError
        ``--workers`` not an integer in range, ``--scheduler`` not an address, or both given.
    """

    workers: int | None = None
    scheduler: str | None = None

    def __post_init__(self) -> None:
        if self.workers is not None:
            w = self.workers
            if isinstance(w, bool) or not isinstance(w, int) or not 1 <= w <= MAX_LOCAL_WORKERS:
                raise SpecError("--workers", f"expected an integer in 1..{MAX_LOCAL_WORKERS}, got {w!r}")
        if self.scheduler is not None:
            if not isinstance(self.scheduler, str) or not _ADDRESS.match(self.scheduler.strip()):
                raise SpecError("--scheduler", f"expected an address tcp://HOST:PORT, got {self.scheduler!r}")
            port = int(_ADDRESS.match(self.scheduler.strip()).group("port"))
            if not 1 <= port <= 65535:
                raise SpecError("--scheduler", f"port {port} of {self.scheduler!r} is not in 1..65535")
            object.__setattr__(self, "scheduler", self.scheduler.strip())
        if self.workers is not None and self.scheduler is not None:
            raise SpecError("--workers", "give either --workers (a local cluster) or --scheduler (a running one), "
                                         "not both")

    @property
    def serial(self) -> bool:
        """Whether the work runs in this process."""
        return self.workers is None and self.scheduler is None

    def describe(self) -> str:
        """``"serial"``, ``"2 local workers"`` or ``"scheduler tcp://..."``."""
        if self.workers is not None:
            return f"{self.workers} local worker{'s' if self.workers > 1 else ''}"
        return f"scheduler {self.scheduler}" if self.scheduler is not None else "serial"


def _identity(x: Any) -> Any:
    return x


def _run_batch(task: Callable[[Any, Any], Any], context: Any, items: Sequence[Any]) -> list:
    """One cluster task: ``task`` over a batch of items (module-level, so workers import it by name)."""
    return [task(context, item) for item in items]


def _batches(items: Sequence[Any], size: int) -> list[tuple[int, Sequence[Any]]]:
    return [(k, items[k:k + size]) for k in range(0, len(items), size)]


def guided_batches(n: int, threads: int, smallest: int, largest: int) -> list[int]:
    """Batch sizes for ``n`` items on ``threads`` worker threads: guided self-scheduling, each batch
    ``ceil(remaining / (GUIDED_PARTS threads))`` items, clamped to ``[smallest, largest]`` (and to what remains).

    Large batches while much remains (few tasks: dask's cost per task, a few ms of the client's and the
    worker's CPU, is paid rarely), shrinking towards the end so that the workers finish together (the last
    batches are small).  The sizes sum to ``n``; the results never depend on them (pure tasks)."""
    sizes, left = [], n
    smallest, largest = max(1, smallest), max(1, smallest, largest)
    while left > 0:
        size = min(left, max(smallest, min(largest, -(-left // (GUIDED_PARTS * max(1, threads))))))
        sizes.append(size)
        left -= size
    return sizes


def map_tasks(task: Callable[[Any, Any], Any], items: Sequence[Any], *, context: Any = None,
              backend: Backend | None = None, batch: int = 1, max_batch: int | None = None,
              progress: bool | None = None, desc: str = "",
              on_result: Callable[[int, Any], None] | None = None) -> list:
    """``[task(context, item) for item in items]`` on ``backend``, in input order (see the module docstring).

    Parameters
    ----------
    task : callable
        Module-level, pure function ``task(context, item)``.
    items : sequence
    context : any
        Shared read-only data (sent to each worker once).
    backend : Backend or Session, optional
        Default: serial, in this process.  A :class:`Backend` that is not serial opens a
        :class:`Session` for this call only.
    batch : int
        Items per cluster task (amortizes the per-task overhead of short tasks); does not change
        the results.
    max_batch : int, optional
        Guided batches on a cluster: from ``max_batch`` items per task down to ``batch`` as the
        remaining work shrinks (:func:`guided_batches`, for the cluster's thread count when the tasks
        are submitted); does not change the results.
    progress : bool, optional
        Progress bar over items (None: only when stderr is a terminal).
    desc : str
        The bar's label.
    on_result : callable, optional
        ``on_result(index, result)`` in this process as each item's result arrives (completion
        order on a cluster), e.g. for monitoring.

    Returns
    -------
    list
        One result per item, in the order of ``items``.
    """
    backend = backend or Backend()
    for name, value in (("batch", batch), ("max_batch", 1 if max_batch is None else max_batch)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise SpecError(name, f"expected a positive integer, got {value!r}")
    if not isinstance(backend, (Backend, Session)):
        raise SpecError("backend", f"expected a Backend or an open Session, got {type(backend).__name__}")
    if isinstance(backend, Backend) and not backend.serial:
        with Session(backend) as session:
            return map_tasks(task, items, context=context, backend=session, batch=batch, max_batch=max_batch,
                             progress=progress,
                             desc=desc, on_result=on_result)
    items = list(items)
    with progress_bar(len(items), progress, desc, unit="task") as bar:
        if isinstance(backend, Session) and not backend.backend.serial:
            if backend.client is None:
                raise ParallelError(f"the session on {backend.backend.describe()} is not open (use it in a with block)")
            return _map_on(backend.client, task, items, context, batch, max_batch, bar, on_result)
        out = []
        for k, item in enumerate(items):
            out.append(task(context, item))
            bar.update(1)
            if on_result is not None:
                on_result(k, out[-1])
        return out


class Session:
    """An open backend for several :func:`map_tasks` calls on the same workers (their caches stay warm).

    ``with Session(Backend(workers=2)) as s: a = map_tasks(f, xs, backend=s); b = map_tasks(g, a, backend=s)``
    starts the local cluster (or connects to the scheduler) once and closes it on exit, also on
    failure.  A serial backend's session runs in this process.  Connecting is bounded as
    described in the module docstring (``SpecError("--scheduler", ...)``).
    """

    def __init__(self, backend: Backend | None = None):
        self.backend = backend or Backend()
        self.cluster = None
        self.client = None
        self._opening: Any = None

    def start(self) -> Session:
        """Begin opening in a background thread and return at once: the cluster starts (or the connection is
        made) while the caller works; the ``with`` block waits for it (and raises what opening raised).  A
        caller that fails before its ``with`` block calls :meth:`close`, which waits for the opening first."""
        if not self.backend.serial and self._opening is None and self.client is None:
            pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="formation-verify-session")
            self._opening = pool.submit(self._open)
            pool.shutdown(wait=False)
        return self

    def __enter__(self) -> Session:
        if self._opening is not None:
            opening, self._opening = self._opening, None
            try:
                opening.result()
            except BaseException:
                self.close()
                raise
            return self
        return self._open()

    def _open(self) -> Session:
        if self.backend.serial:
            return self
        import dask  # imported here: the CLI and serial runs never load dask
        import distributed

        if self.backend.workers is not None:
            # no dashboard; the scheduler's HTTP endpoint on a free port (not 8787, which may be taken); the
            # settings are read when the servers are made (the nannies pass them on to their workers)
            with dask.config.set(LOCAL_CLUSTER_DASK_CONFIG):
                self.cluster = distributed.LocalCluster(n_workers=self.backend.workers, threads_per_worker=1,
                                                        processes=True, host="127.0.0.1", dashboard_address=None,
                                                        scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                                                        silence_logs=logging.CRITICAL)
                self.client = distributed.Client(self.cluster, timeout=CONNECT_TIMEOUT, set_as_default=False)
            return self
        address = self.backend.scheduler
        try:
            self.client = distributed.Client(address, timeout=CONNECT_TIMEOUT, set_as_default=False)
        except (OSError, TimeoutError) as err:
            raise SpecError("--scheduler", f"cannot connect to {address} within {CONNECT_TIMEOUT:g} s "
                                           f"({type(err).__name__})") from None
        try:
            self.client.wait_for_workers(1, timeout=WORKER_WAIT_TIMEOUT)
        except (OSError, TimeoutError):
            self.close()
            raise SpecError("--scheduler", f"the scheduler at {address} has no worker (waited "
                                           f"{WORKER_WAIT_TIMEOUT:g} s)") from None
        return self

    def close(self) -> None:
        if self._opening is not None:  # started, never entered: wait for it, whatever it raised
            opening, self._opening = self._opening, None
            try:
                opening.result()
            except BaseException:  # noqa: BLE001 - the caller's own error is the one to report
                pass
        for thing in (self.client, self.cluster):
            if thing is not None:
                try:
                    thing.close()
                except Exception:  # noqa: BLE001 - closing a half-dead cluster must not mask the real error
                    pass
        self.client = self.cluster = None

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _map_on(client: Any, task: Callable, items: list, context: Any, batch: int, max_batch: int | None, bar: Any,
            on_result: Callable[[int, Any], None] | None) -> list:
    import distributed

    run = uuid.uuid4().hex[:12]
    # the context as a task, not scattered data: a task is recomputed if every worker holding its result
    # dies, scattered data would be lost with them (and its dependents cancelled).  Its key is of a task
    # group of its own ("formation-verify-context"; dask groups keys by their prefix): in the batches' group
    # it made that group depend on a large group (itself), so the scheduler did not treat the batches as
    # root tasks (queued, handed to whichever worker is free) but placed every batch on the worker holding
    # the context - measured: all 40 subsystem solves of a sweep on one of two workers, the other idle, until
    # work stealing moved the longer grid-point batches
    ctx = client.submit(_identity, context, key=f"formation-verify-context-{run}", pure=False)
    if max_batch is None:
        chunks = _batches(items, batch)
    else:
        chunks, k = [], 0
        for size in guided_batches(len(items), sum(client.nthreads().values()), batch, max_batch):
            chunks.append((k, items[k:k + size]))
            k += size
    futures = [client.submit(_run_batch, task, ctx, chunk, key=f"formation-verify-{run}-{start}", pure=False,
                             retries=0) for start, chunk in chunks]
    start_of = {f.key: start for f, (start, _) in zip(futures, chunks)}
    out: list = [None] * len(items)
    filled = [False] * len(items)
    # as_completed is fed by callbacks on the client's event loop: waiting costs nothing per pending future
    # (distributed.wait(pending, FIRST_COMPLETED) in a loop re-registered every pending future on each call:
    # quadratic in the number of tasks, measured 8.7 s of the client's CPU for a 40 x 40 sweep in 400 tasks,
    # taken from the two workers on a 2-core machine)
    completed = distributed.as_completed(futures, loop=client.loop)
    pending = set(futures)
    no_worker_since: float | None = None
    try:
        while pending:
            with completed.thread_condition:  # checked under the lock the notifier takes: no lost wake-up
                if not completed.has_ready():
                    completed.thread_condition.wait(timeout=POLL_INTERVAL)
            done = completed.next_batch(block=False)
            if not done:
                if client.scheduler_info().get("workers"):
                    no_worker_since = None
                else:
                    no_worker_since = no_worker_since or time.monotonic()
                    if time.monotonic() - no_worker_since > NO_WORKER_TIMEOUT:
                        raise ParallelError(f"the cluster has had no worker for {NO_WORKER_TIMEOUT:g} s; "
                                            f"{sum(filled)} of {len(items)} tasks done") from None
                continue
            for fut in done:
                pending.discard(fut)
                if fut.status == "cancelled":
                    raise ParallelError(f"the cluster cancelled a task ({fut.key}); {sum(filled)} of {len(items)} "
                                        "tasks done")
                results = fut.result()  # re-raises a task's exception
                k0 = start_of[fut.key]
                for j, res in enumerate(results):
                    if filled[k0 + j]:  # pragma: no cover - a future resolves once; guard the invariant
                        raise ParallelError(f"task {k0 + j} delivered twice")
                    out[k0 + j], filled[k0 + j] = res, True
                    bar.update(1)
                    if on_result is not None:
                        on_result(k0 + j, res)
    except BaseException:
        client.cancel(list(pending))
        raise
    if not all(filled):  # pragma: no cover - every future resolved; guard the invariant
        raise ParallelError(f"{filled.count(False)} of {len(items)} results missing")
    return out

