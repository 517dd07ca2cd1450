"""Running the independent tasks of a round: serially, on an executor, or on a Dask cluster.

The local designs of one round of :class:`fpd_control.DistributedFPD` are independent tasks
(:func:`fpd_control.distributed.rounds.design_job`). :func:`run_tasks` maps a task function
over them:

- serially, when there is no executor;
- with ``executor.submit(fn, task)`` (a ``concurrent.futures.Executor``, a
  ``dask.distributed.Client``), collecting the futures in order;
- with ``executor.map(fn, tasks)``, whose results may themselves be futures.

Whatever goes wrong in someone else's executor (a killed worker, a broken pool, a timeout, a
cluster left without workers, results of the wrong kind) becomes an
:class:`~fpd_control.ExecutorError`, and nothing is waited on beyond ``timeout`` seconds.
"""

import concurrent.futures
import time

from ..errors import ExecutorError, FPDArgumentError, FPDError

__all__ = ["NO_WORKERS_GRACE", "check_executor", "run_tasks"]

#: A dask cluster without a single worker for this long fails the round (its tasks could
#: otherwise wait forever for workers that never come back).
NO_WORKERS_GRACE = 30.0
# longest single wait on dask futures, so that a cluster without workers is noticed
_DASK_POLL = 5.0


def check_executor(executor):
    """``executor`` if it is ``None`` or has a callable ``submit`` or ``map``.

    Raises
    ------
    FPDArgumentError
        Neither method.
    """
    if executor is not None and not (
        callable(getattr(executor, "map", None)) or callable(getattr(executor, "submit", None))
    ):
        raise FPDArgumentError(
            "executor must have a submit(fn, *args) or map(fn, "
            f"iterable) method, got {type(executor).__name__}"
        )
    return executor


def run_tasks(executor, fn, tasks, *, timeout, what, returns):
    """``[fn(task) for task in tasks]``: serially, or with ``executor.submit``/``map``.

    Parameters
    ----------
    executor : None or object with ``submit(fn, *args)`` or ``map(fn, iterable)``
        Where the tasks run (``None``: here, one after the other).
    fn : callable
        The task function (module level, so that process pools and Dask can pickle it).
    tasks : list
        Its arguments, one per task.
    timeout : float or None
        Seconds the executor may take for all the tasks.
    what : str
        What the tasks are, for the messages (e.g. ``"round 3's local designs"``).
    returns : NamedTuple class
        What one task returns: a result that is not a tuple of its length is refused.

    Returns
    -------
    list
        The results, in the order of ``tasks``.

    Raises
    ------
    ExecutorError
        The executor failed, timed out, or returned results of the wrong number or kind.
        Errors of this package raised by a task (an ``FPDError``) pass through unchanged.
    """
    if executor is None:
        return [fn(task) for task in tasks]
    what = f"the executor ({type(executor).__name__}) running {what}"
    try:
        if callable(getattr(executor, "submit", None)):
            out = _collect([executor.submit(fn, task) for task in tasks], timeout, executor)
        else:
            out = list(executor.map(fn, tasks))
            if out and _is_future(out[0]):
                out = _collect(out, timeout, executor)
    except FPDError:
        raise
    except Exception as exc:  # noqa: BLE001 - any failure of someone else's executor
        name = type(exc).__name__
        if "Timeout" in name or isinstance(exc, TimeoutError):
            raise ExecutorError(
                f"{what} did not finish within timeout = {timeout:g} s (are its workers alive?)"
            ) from exc
        raise ExecutorError(f"{what} failed: {name}: {exc}") from exc
    size = len(returns._fields)
    if len(out) != len(tasks) or not all(isinstance(r, tuple) and len(r) == size for r in out):
        raise ExecutorError(
            f"{what} returned {len(out)} results of kinds "
            f"{sorted({type(r).__name__ for r in out})} for {len(tasks)} "
            f"tasks: it must return one ({', '.join(returns._fields)}) tuple per task"
        )
    return out


def _is_future(x):
    return not isinstance(x, tuple) and callable(getattr(x, "result", None))


def _collect(futures, timeout, executor=None):
    """Results of futures in order; the first failure, or ``timeout`` seconds, stops the wait
    (remaining futures are cancelled)."""
    deadline = None if timeout is None else time.monotonic() + timeout
    out = []
    try:
        _wait_first_exception(futures, timeout, executor)
        for f in futures:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            out.append(f.result(timeout=left))
    except BaseException:
        for f in futures:
            cancel = getattr(f, "cancel", None)
            if callable(cancel):
                try:
                    cancel()
                except Exception:  # noqa: BLE001 - best effort clean-up
                    pass
        raise
    return out


def _wait_first_exception(futures, timeout, executor=None):
    """Wait until all futures are done, one failed, or ``timeout`` passed (then raise
    ``TimeoutError``); dask and ``concurrent.futures`` futures, else one by one. A dask
    cluster left without workers for :data:`NO_WORKERS_GRACE` seconds raises
    ``RuntimeError``."""
    first = futures[0] if futures else None
    module = type(first).__module__ if first is not None else ""
    if module.startswith("distributed"):  # dask.distributed futures
        _wait_dask(futures, timeout, executor)
    elif isinstance(first, concurrent.futures.Future):
        _wait_concurrent(futures, timeout)


def _wait_concurrent(futures, timeout):
    """:func:`_wait_first_exception` for ``concurrent.futures`` futures."""
    done, pending = concurrent.futures.wait(
        futures, timeout=timeout, return_when=concurrent.futures.FIRST_EXCEPTION
    )
    for f in futures:  # a failure raises now, not after the earlier tasks
        if f in done and not f.cancelled() and f.exception() is not None:
            f.result()
    if pending:
        raise TimeoutError(f"{len(pending)} of {len(futures)} tasks not done")


def _wait_dask(futures, timeout, executor):
    """:func:`_wait_first_exception` for dask futures: waits of at most ``_DASK_POLL``
    seconds, between which a failed task raises and the cluster's workers are counted."""
    import distributed

    deadline = None if timeout is None else time.monotonic() + timeout
    pending, watch = list(futures), _WorkerWatch(executor)
    while pending:
        left = None if deadline is None else deadline - time.monotonic()
        if left is not None and left <= 0:
            raise TimeoutError(f"{len(pending)} of {len(futures)} tasks not done")
        try:
            done, not_done = distributed.wait(
                pending,
                timeout=_DASK_POLL if left is None else min(_DASK_POLL, left),
                return_when="FIRST_COMPLETED",
            )
        except TimeoutError:
            done, not_done = set(), set(pending)
        for f in done:
            if f.status != "finished":
                f.result()  # raises the task's error
        pending = list(not_done)
        if pending:
            watch.check(len(pending))


class _WorkerWatch:
    """Raises ``RuntimeError`` once a dask cluster has had no workers for
    :data:`NO_WORKERS_GRACE` seconds (``executor=None``: never)."""

    def __init__(self, executor):
        self.executor, self.since = executor, None

    def check(self, pending):
        if self.executor is None or _worker_count(self.executor) > 0:
            self.since = None
            return
        self.since = self.since or time.monotonic()
        if time.monotonic() - self.since > NO_WORKERS_GRACE:
            raise RuntimeError(
                f"the dask cluster has had no workers for "
                f"{NO_WORKERS_GRACE:g} s with {pending} tasks "
                "pending"
            )


def _worker_count(executor):
    try:
        return len(executor.scheduler_info().get("workers", {}))
    except Exception:  # noqa: BLE001 - no scheduler information: assume workers exist
        return 1
