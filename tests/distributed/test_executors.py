"""DistributedFPD on executors: thread pools, process pools, a real dask LocalCluster, and what
happens when its workers are killed (audit finding C3)."""

import concurrent.futures
import logging
import os
import signal
import threading
import time
import warnings
from typing import NamedTuple

import numpy as np
import pytest

import fpd_control as fpd
from fpd_control.distributed import executors

distributed = pytest.importorskip("dask.distributed")


def ring_design(n=60, a=3.9):
    A = fpd.cml_jacobian(n, a, 0.33, sparse=True)
    return fpd.DistributedFPD.from_partition(A, 1e-3, np.arange(n) // 2, Gamma=0.1)


def assert_same_fit(d1, d2):
    assert d1.n_iter_ == d2.n_iter_
    np.testing.assert_array_equal(d1.history_["residual"], d2.history_["residual"])
    np.testing.assert_array_equal(d1._K_flat, d2._K_flat)
    np.testing.assert_array_equal(d1._G_flat, d2._G_flat)


def start_cluster():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cluster = distributed.LocalCluster(
            n_workers=2,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=logging.CRITICAL,
        )
    return cluster, distributed.Client(cluster)


@pytest.fixture(scope="module")
def client():
    # real worker processes: jobs and results cross process boundaries (pickled), as on a
    # multi-machine cluster
    cluster, client = start_cluster()
    yield client
    client.close()
    cluster.close()


class Counting:
    """An executor that counts the tasks it is given and runs them on a thread pool."""

    def __init__(self, pool):
        self.pool, self.calls = pool, 0

    def submit(self, fn, *args):
        self.calls += 1
        return self.pool.submit(fn, *args)


class MapOnly:
    def __init__(self, results=None):
        self.results = results

    def map(self, fn, jobs):
        return self.results if self.results is not None else [fn(j) for j in jobs]


class Failing:
    def submit(self, fn, *args):
        raise RuntimeError("the pool is broken")


@pytest.mark.slow
@pytest.mark.parametrize("solver", ["dare", "batched"])
def test_dask_executor_equals_serial(client, solver):
    serial = ring_design().fit(solver=solver)
    par = ring_design().fit(solver=solver, executor=client)
    assert_same_fit(serial, par)


@pytest.mark.slow
def test_dask_executor_reports_local_failures_as_project_errors(client):
    with pytest.raises(fpd.NotStabilizableError, match="subsystem 0 in round 1"):
        ring_design(30).fit(init="open-loop", executor=client, fallback=None)


def test_every_task_goes_to_the_executor_and_results_equal_serial():
    """An executor that is given the work must really run it (the counted submissions are the
    tasks of every round), and give the serial result exactly."""
    serial = ring_design().fit(solver="dare")
    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        ex = Counting(pool)
        par = ring_design().fit(solver="dare", executor=ex)
        assert ex.calls == par.n_iter_ * 2  # 30 subsystems in tasks of 16
        assert_same_fit(serial, par)
        assert_same_fit(serial, ring_design().fit(solver="dare", executor=MapOnly()))
        assert_same_fit(serial, ring_design().fit(solver="dare", executor=pool))
    with concurrent.futures.ProcessPoolExecutor(2) as pool:
        assert_same_fit(ring_design().fit(), ring_design().fit(executor=pool))


@pytest.mark.parametrize(
    ("executor", "match"),
    [
        (MapOnly(results=[]), r"returned 0 results of kinds \[\] for \d+ tasks"),
        (MapOnly(results=["x", "y", "z", "w", "v", "u"]), "returned"),
        (Failing(), "failed: RuntimeError: the pool is broken"),
    ],
)
def test_misbehaving_executors_raise_project_errors(executor, match):
    """U5: a map returning [] gave a raw ValueError from zip()."""
    with pytest.raises(fpd.ExecutorError, match=match):
        ring_design(12).fit(executor=executor, solver="dare")


def test_a_slow_executor_times_out():
    class Slow:
        def __init__(self, pool):
            self.pool = pool

        def submit(self, fn, *args):
            return self.pool.submit(lambda: (time.sleep(3), fn(*args))[1])

    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        start = time.perf_counter()
        with pytest.raises(fpd.ExecutorError, match=r"did not finish within timeout = 0.5 s"):
            ring_design(12).fit(executor=Slow(pool), timeout=0.5)
        assert time.perf_counter() - start < 3


def _worker_pids():
    import psutil

    # a worker's command line, or the title dask gives it when setproctitle is installed;
    # a child may exit between the listing and the reading of its command line
    pids = []
    for c in psutil.Process().children(recursive=True):
        try:
            cmdline = c.cmdline()
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            continue
        if any(
            "spawn_main" in part or "forkserver" in part or part.startswith("dask worker")
            for part in cmdline
        ):
            pids.append(c.pid)
    return pids


def _fit_while_killing(kills, timeout, every=0.5, at_once=1):
    """Fit a ring whose rounds take a few seconds on a fresh 2-worker cluster, killing
    ``at_once`` worker processes (SIGKILL) every ``every`` seconds after the first second,
    ``kills`` times in all; the fit or its error, the time it took and the killed pids."""
    cluster, client = start_cluster()
    try:
        design = ring_design(2000)
        killed, done = [], threading.Event()

        def killer():
            time.sleep(1.0)
            while len(killed) < kills and not done.is_set():
                for pid in _worker_pids()[:at_once]:
                    try:
                        os.kill(pid, signal.SIGKILL)
                        killed.append(pid)
                    except ProcessLookupError:
                        pass
                time.sleep(every)

        thread = threading.Thread(target=killer, daemon=True)
        thread.start()
        start = time.perf_counter()
        try:
            result = design.fit(solver="dare", executor=client, timeout=timeout)
        except fpd.FPDError as exc:
            result = exc
        elapsed = time.perf_counter() - start
        done.set()
        thread.join(5)
        return result, elapsed, killed
    finally:
        client.close()
        cluster.close()


@pytest.mark.slow
def test_one_killed_worker_is_survived_with_identical_gains():
    """C3: one killed worker is retried by dask: the same design as the serial fit (or, if the
    retry could not finish in time, a project error within the timeout)."""
    result, elapsed, killed = _fit_while_killing(kills=1, timeout=60)
    assert len(killed) == 1
    if isinstance(result, fpd.FPDError):
        assert isinstance(result, fpd.ExecutorError) and elapsed < 70
    else:
        assert_same_fit(ring_design(2000).fit(solver="dare"), result)


@pytest.mark.slow
def test_repeatedly_killed_workers_raise_a_project_error_within_the_timeout():
    """C3: repeated kills left the cluster without workers and fit() waited forever in
    gather (or a raw KilledWorker reached the caller); now a task that dies on every worker
    it is given raises an ExecutorError at once, and nothing waits beyond the timeout."""
    result, elapsed, killed = _fit_while_killing(kills=200, timeout=15, every=0.3, at_once=2)
    assert len(killed) >= 4
    assert elapsed < 15 + 10
    if isinstance(result, fpd.FPDError):
        assert isinstance(result, fpd.ExecutorError), result
        assert (
            "KilledWorker" in str(result)
            or "within timeout" in str(result)
            or "no workers" in str(result)
        )
    else:  # every task outlived its workers' deaths: the same design
        assert_same_fit(ring_design(2000).fit(solver="dare"), result)


class _Clock:
    """A ``time`` module whose ``monotonic()`` is set by the test."""

    def __init__(self, now=100.0):
        self.now = now

    def monotonic(self):
        return self.now


class _Cluster:
    """A client whose scheduler reports ``workers`` workers (``None``: cannot say)."""

    def __init__(self, workers):
        self.workers = workers

    def scheduler_info(self):
        if self.workers is None:
            raise OSError("scheduler gone")
        return {"workers": {f"w{k}": {} for k in range(self.workers)}}


def test_a_cluster_without_workers_fails_after_the_grace_period_and_not_before(monkeypatch):
    """The watch of a dask wait: a cluster without workers fails the round once it has had
    none for more than NO_WORKERS_GRACE seconds (not at exactly that long, not at first
    sight); a worker coming back restarts the count; one worker, a client that cannot say
    (counted as having workers) and no client never fail."""
    clock = _Clock()
    monkeypatch.setattr(executors, "time", clock)
    grace = executors.NO_WORKERS_GRACE
    cluster = _Cluster(0)
    watch = executors._WorkerWatch(cluster)
    watch.check(3)  # the first sight of no workers starts the count
    clock.now += grace
    watch.check(3)  # exactly the grace: not yet
    cluster.workers = 1  # a worker is back: the count restarts
    watch.check(3)
    cluster.workers = 0
    clock.now += 1.0
    watch.check(3)
    clock.now += grace
    watch.check(3)
    clock.now += 0.5
    with pytest.raises(
        RuntimeError,
        match=rf"^the dask cluster has had no workers for {grace:g} s with 3 tasks pending$",
    ):
        watch.check(3)
    for never in (
        executors._WorkerWatch(_Cluster(1)),
        executors._WorkerWatch(_Cluster(None)),
        executors._WorkerWatch(None),
    ):
        never.check(2)
        clock.now += 10 * grace
        never.check(2)


class PairResult(NamedTuple):
    first: int
    second: int


def test_no_tasks_on_an_executor_give_no_results():
    """A round without tasks returns no results on any executor (nothing to wait for)."""
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        for ex in (pool, MapOnly()):
            assert (
                executors.run_tasks(ex, abs, [], timeout=1.0, what="nothing", returns=PairResult)
                == []
            )


def _sleep_then_pair(x):
    time.sleep(60)
    return (x, x)


@pytest.mark.slow
def test_a_real_cluster_left_without_workers_fails_the_round_with_the_reason(monkeypatch):
    """A real LocalCluster scaled to zero workers while its tasks run: the round fails with
    an ExecutorError that says the cluster has had no workers (the grace shortened to 1 s),
    well before the round's timeout."""
    monkeypatch.setattr(executors, "NO_WORKERS_GRACE", 1.0)
    monkeypatch.setattr(executors, "_DASK_POLL", 0.2)
    cluster, client = start_cluster()
    try:
        result = {}

        def run():
            try:
                executors.run_tasks(
                    client,
                    _sleep_then_pair,
                    [1, 2],
                    timeout=50.0,
                    what="two tasks",
                    returns=PairResult,
                )
            except fpd.FPDError as exc:
                result["error"] = exc

        thread = threading.Thread(target=run)
        start = time.perf_counter()
        thread.start()
        time.sleep(1.0)
        cluster.scale(0)
        thread.join(40)
        elapsed = time.perf_counter() - start
    finally:
        client.close()
        cluster.close()
    assert isinstance(result.get("error"), fpd.ExecutorError)
    assert "had no workers for 1 s with 2 tasks pending" in str(result["error"])
    assert elapsed < 40
