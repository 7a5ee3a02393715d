"""BLAS threads for a solve: one, unless the user chose.

rfgraph's dense linear algebra is many small factorisations (the clock fit's Cholesky
per placement attempt, the posterior checks): too small for threads to help, and on a
shared or small machine OpenBLAS's spinning threads compete with GTSAM and with each other.
:func:`blas_threads` pins the BLAS pools for the span of a solve and restores them after,
so a caller's own numpy work is untouched. A user who set a thread count in the
environment keeps it.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

from threadpoolctl import threadpool_limits

THREAD_ENV_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
"""Environment variables by which a user chooses BLAS threads themselves."""


def user_chose_threads() -> bool:
    """True when one of :data:`THREAD_ENV_VARS` is set (to anything non-empty)."""
    return any(os.environ.get(name) for name in THREAD_ENV_VARS)


@contextlib.contextmanager
def blas_threads(limit: int = 1) -> Iterator[None]:
    """BLAS pools limited to ``limit`` threads inside the block (unless the user chose)."""
    if user_chose_threads():
        yield
        return
    with threadpool_limits(limits=limit, user_api="blas"):
        yield
