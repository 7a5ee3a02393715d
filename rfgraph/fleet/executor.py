"""Where fleet tasks run: local worker processes or a Dask cluster, behind one interface.

Both are :class:`concurrent.futures.Executor`\\ s, so the code that submits tasks and
collects their rows is the same for either (:func:`open_executor`):

- local (the default, no setup): a :class:`~concurrent.futures.ProcessPoolExecutor` with
  the ``spawn`` start method. A fork after GTSAM (or an OpenMP/BLAS runtime) has started
  threads is not safe, and spawned workers start clean.
- ``scheduler="tcp://HOST:PORT"``: the executor of a :class:`distributed.Client` connected to
  a running Dask scheduler (``dask scheduler`` and ``dask worker`` processes). Dask is an
  optional dependency (``pip install 'rfgraph[dask]'``), imported only here and only then.

Every worker pins the BLAS/OpenMP thread pools to one thread (:data:`THREAD_VARIABLES`): a
worker per core is the parallelism, and a pool of threads per worker on top of it would only
compete for the same cores. Local workers get the variables in their environment before
Python starts; Dask's nanny sets the same ones for its workers by default
(``distributed.nanny.pre-spawn-environ``), and each task sets them again where a library has
not been loaded yet (:func:`pin_threads`).

This module imports nothing heavy (no NumPy, no GTSAM, no Dask): it is what spawned workers
import first.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from contextlib import contextmanager
from types import ModuleType
from typing import Any, TypeVar

from rfgraph.errors import FleetError, first_line

THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
"""Environment variables that size the thread pools of OpenMP, OpenBLAS and MKL."""

SCHEDULER_VARIABLE = "DASK_SCHEDULER_ADDRESS"
"""The environment variable Dask itself reads for the scheduler's address."""

CONNECT_TIMEOUT_S = 5.0
"""How long to try to reach a Dask scheduler before giving up, seconds."""

T = TypeVar("T")


def default_workers() -> int:
    """The number of cores this process may use (at least 1)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def scheduler_from_env() -> str | None:
    """The Dask scheduler address in ``DASK_SCHEDULER_ADDRESS``, or None when unset or empty.

    Read by the command line and the benchmarks (the library never reads the environment).
    """
    return os.environ.get(SCHEDULER_VARIABLE) or None


def pin_threads() -> None:
    """Set every :data:`THREAD_VARIABLES` to 1 unless the user set it: effective for any
    library loaded after the call (the first thing a worker does)."""
    for name in THREAD_VARIABLES:
        os.environ.setdefault(name, "1")


@contextmanager
def open_executor(
    workers: int | None = None,
    scheduler: str | None = None,
    *,
    connect_timeout_s: float = CONNECT_TIMEOUT_S,
) -> Iterator[Executor]:
    """An executor for fleet tasks, shut down on exit (pending tasks are cancelled if the
    block is left by an exception).

    Args:
        workers: local worker processes (None: one per core). Ignored with ``scheduler``.
        scheduler: address of a running Dask scheduler (``tcp://HOST:PORT``); None runs
            locally.
        connect_timeout_s: how long to try to reach the scheduler, seconds.

    Raises:
        FleetError: ``workers`` below 1; the scheduler cannot be reached in time or its
            address is malformed; Dask is not installed.
    """
    if scheduler:
        with _dask_executor(scheduler, connect_timeout_s) as executor:
            yield executor
        return
    with _local_executor(default_workers() if workers is None else workers) as executor:
        yield executor


def describe(workers: int | None = None, scheduler: str | None = None) -> str:
    """One line saying where :func:`open_executor` with these arguments runs its tasks."""
    if scheduler:
        return f"dask scheduler {scheduler}"
    n = default_workers() if workers is None else workers
    return f"local, {n} worker process{'es' if n != 1 else ''}"


@contextmanager
def _pinned_environ() -> Iterator[None]:
    """:func:`pin_threads` in this process's environment, undone on exit: the processes
    started meanwhile inherit it (this process's own libraries are loaded already)."""
    saved = {name: os.environ.get(name) for name in THREAD_VARIABLES}
    pin_threads()
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


@contextmanager
def _local_executor(workers: int) -> Iterator[Executor]:
    if workers < 1:
        raise FleetError(f"workers must be at least 1, not {workers}")
    # A spawned worker imports the parent's main module before any initializer runs (a
    # benchmark script imports NumPy at its top), so the variables must be in its environment
    # from the start; the pool starts workers as tasks arrive, so they stay set while it runs.
    with _pinned_environ():
        ctx = multiprocessing.get_context("spawn")
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=pin_threads)
        try:
            yield pool
        except BaseException:
            pool.shutdown(wait=True, cancel_futures=True)
            raise
        pool.shutdown(wait=True)


@contextmanager
def _dask_executor(address: str, timeout_s: float) -> Iterator[Executor]:
    try:
        from distributed import Client
        from distributed.comm import get_address_host_port
    except ImportError:
        raise FleetError(
            f"--scheduler {address} needs Dask: pip install 'rfgraph[dask]' (dask.distributed)"
        ) from None
    try:  # first: a Client that fails on a malformed address lingers and stalls at exit
        get_address_host_port(address)
    except ValueError as exc:
        raise FleetError(f"bad Dask scheduler address {address!r}: {first_line(exc)}") from None
    try:
        client = Client(address, timeout=timeout_s, set_as_default=False)
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        raise FleetError(
            f"cannot reach the Dask scheduler at {address}: {first_line(exc)}"
        ) from None
    try:
        executor = client.get_executor(pure=False)  # two equal tasks are two runs
        try:
            yield executor
        except BaseException:
            executor.shutdown(wait=False)
            raise
        executor.shutdown(wait=True)
    finally:
        client.close()


def submit_by_value(
    executor: Executor, fn: Callable[..., T], *args: Any, modules: Sequence[ModuleType] = ()
) -> Future[T]:
    """Submit ``fn(*args)`` with ``fn`` and the functions of ``modules`` pickled by value.

    For code that is not installed where the executor runs it: a benchmark script's functions
    on a Dask cluster, whose workers have rfgraph but not the script. Needs cloudpickle (a
    dependency of Dask).
    """
    import cloudpickle

    for module in modules:
        cloudpickle.register_pickle_by_value(module)
    return executor.submit(call_by_value, cloudpickle.dumps((fn, args)))


def call_by_value(payload: bytes) -> Any:
    """Run what :func:`submit_by_value` sent."""
    import pickle

    fn, args = pickle.loads(payload)
    return fn(*args)
