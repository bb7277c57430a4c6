"""Where the points run: local worker processes (standard library) or a Dask cluster.

Each executor takes ``(index, scene)`` tasks and yields the points' records as they finish,
in any order (the table is sorted by grid index afterwards).  Workers are warm: one process
per core lives for the whole sweep, pays the imports and the compiled kernels' load once
(``point.warm_up``) and runs point after point.  Where the caller has no other thread, the
workers are forked from it after it warmed up, so they start with everything loaded; otherwise
(a GUI, a Dask client in the same process) they are spawned and warm up themselves.
"""
from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import signal
import threading
import uuid
import warnings
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool

from .columns import RECORD_COLUMNS
from .point import run_point, warm_up

EXECUTOR_NAMES = ("processes", "dask")
#: one point per core: the numerical libraries' own thread pools would only compete with it
#: (Dask's nanny sets the same for its workers)
SINGLE_THREADED = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


#: how long to wait for a Dask scheduler to answer before the sweep gives up (s)
SCHEDULER_TIMEOUT_SECONDS = 5


class SchedulerUnreachable(OSError):
    """The Dask scheduler did not answer (or the address is not one Dask can use)."""


class SweepAborted(RuntimeError):
    """The executor itself failed (a worker process died); finished points are kept."""


def default_workers() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def _error_record(index: int, message: str) -> dict:
    record = dict.fromkeys(RECORD_COLUMNS)
    record.update(index=index, status="error", error=message)
    return record


@contextlib.contextmanager
def _environment(values: dict):
    saved = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def _init_worker(integrators):
    # Ctrl-C goes to the whole process group: the parent stops the sweep and ends the workers
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # a forked worker inherits the CLI's stop handler (cli/stop.py); the parent's terminate()
    # must simply end it
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    for name in integrators:
        warm_up(name)


def run_processes(tasks, workers: int | None = None):
    """Yield records from ``workers`` worker processes (default: every usable core).

    The single-thread environment is set for the generator's life, since spawned workers
    may start at any submit; forked ones (all started at the first) inherit the parent's pools.
    """
    tasks = list(tasks)
    if not tasks:
        return
    workers = max(1, min(workers or default_workers(), len(tasks)))
    integrators = sorted({scene.solver.integrator for _i, scene in tasks})
    method = start_method()
    if method == "fork":  # warm once here: every forked worker inherits the loaded kernels
        for name in integrators:
            warm_up(name)
    context = multiprocessing.get_context(method)
    with _environment(SINGLE_THREADED):
        pool = ProcessPoolExecutor(workers, mp_context=context, initializer=_init_worker,
                                   initargs=(integrators,))
        # at most two points per worker queued, so a Ctrl-C leaves little to cancel
        pending = {}
        queue = iter(tasks)

        def top_up():
            for task in queue:
                pending[pool.submit(run_point, task)] = task[0]
                if len(pending) >= 2 * workers:
                    break
        try:
            with warnings.catch_warnings():
                # Python 3.12+ warns of a fork from any process with OS threads, and the BLAS
                # pool's idle threads count; Python threads that could hold a lock do not exist
                # here (start_method), and OpenBLAS rebuilds its pool in a forked child
                warnings.filterwarnings("ignore", r".*fork\(\) may lead to deadlocks",
                                        DeprecationWarning)
                top_up()  # with fork, every worker starts here, at the first submit
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    index = pending.pop(future)
                    try:
                        yield future.result()
                    except BrokenProcessPool as exc:
                        raise SweepAborted(f"a worker process died while running point {index} "
                                           f"({exc})") from None
                top_up()
        finally:
            _stop(pool)


def start_method() -> str:
    """fork where it is safe (no other Python thread to copy half-way), else spawn.

    Forked workers start at once with the parent's imports and compiled kernels (spawned ones
    took 1.5-4 s each to import and load them on this shared host); a thread, such as a GUI's
    or a Dask client's, may hold a lock that a forked child would never see released.
    """
    if "fork" in multiprocessing.get_all_start_methods() and threading.active_count() == 1:
        return "fork"
    return "spawn"


def _stop(pool: ProcessPoolExecutor) -> None:
    """End the workers now, running points and all (a sweep that stops keeps only finished points)."""
    processes = list(getattr(pool, "_processes", {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    terminate = getattr(pool, "terminate_workers", None)  # Python 3.14+
    if terminate is not None:
        terminate()
        return
    for process in processes:
        if process.is_alive():
            process.terminate()
    for process in processes:
        process.join(5)
    # let the pool's manager thread see its workers gone and close its wake-up pipe now: at
    # interpreter exit it would otherwise race the exit hook that writes to that pipe
    manager = getattr(pool, "_executor_manager_thread", None)
    if manager is not None:
        manager.join(5)


@contextlib.contextmanager
def _sigint_ignored():
    """Ignore Ctrl-C while worker processes start: a process started from an ignoring one keeps
    ignoring it (Python installs its KeyboardInterrupt handler only over the default)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def dask_available() -> bool:
    try:
        import distributed  # noqa: F401
    except ImportError:
        return False
    return True


def run_dask(tasks, scheduler: str | None = None, workers: int | None = None):
    """Yield records from a Dask cluster at ``scheduler`` (or a LocalCluster of ``workers`` processes)."""
    from distributed import Client, LocalCluster, as_completed

    tasks = list(tasks)
    if not tasks:
        return
    cluster = None
    if scheduler:
        # a scheduler that is there answers in well under a second; one that is not must not
        # keep the user waiting
        try:
            client = Client(scheduler, timeout=f"{SCHEDULER_TIMEOUT_SECONDS}s")
        except Exception as exc:  # noqa: BLE001 - a timeout, a refusal, or a peer that is not Dask
            raise SchedulerUnreachable(f"{type(exc).__name__}: {' '.join(str(exc).split())}") from None
    else:
        workers = max(1, min(workers or default_workers(), len(tasks)))
        with _sigint_ignored():  # inherited by the workers: Ctrl-C stops the sweep, not them
            # silence_logs: a stopped sweep's cancelled points are not warnings
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address=None, silence_logs=logging.ERROR)
        client = Client(cluster)
    futures = {}
    token = uuid.uuid4().hex[:8]  # two sweeps may share one scheduler
    try:
        # pure=False: every point runs even if two scenes are equal; the key names the point
        for task in tasks:
            future = client.submit(run_point, task, pure=False, key=f"softbody-sweep-{token}-{task[0]}")
            futures[future] = task[0]
        for future in as_completed(futures):
            index = futures[future]
            try:
                yield future.result()
            except Exception as exc:  # noqa: BLE001 - a worker that died on this point (KilledWorker)
                yield _error_record(index, f"{type(exc).__name__}: {' '.join(str(exc).split())}")
    finally:
        with contextlib.suppress(Exception):
            client.cancel(list(futures))
        client.close()
        if cluster is not None:
            cluster.close()
