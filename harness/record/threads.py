"""The threads of a process that runs runs: the one place the harness sets them.

Importing the package sets nothing; a process that runs runs calls `configure_process`: a worker
of the pool or of Dask for its run's `threads`, and the `harness` command itself (its serial runs,
evaluations and checks), which also hands the setting to the workers it spawns through their
environment. Two workers with two threads each on two cores make latency-bound small-batch work
several times slower, so one thread is the default.
"""

from __future__ import annotations

import contextlib
import os

# The variables that size the BLAS and OpenMP pools of numpy's, scipy's and torch's libraries when
# those load; a library already loaded is resized through threadpoolctl instead.
VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def thread_variables(threads: int) -> dict[str, str]:
    """The variables for a process that is to start with `threads` BLAS and OpenMP threads."""
    return {var: str(threads) for var in VARIABLES}


def command_threads() -> int:
    """The threads of the `harness` command's own process: the user's OMP_NUM_THREADS where it is a
    positive number, else 1."""
    value = os.environ.get("OMP_NUM_THREADS", "").strip()
    return int(value) if value.isdigit() and int(value) > 0 else 1


def configure_process(threads: int) -> None:
    """This process: `threads` torch threads, one inter-op thread, `threads` threads in every BLAS
    loaded now, and the variables that give libraries loaded later, and child processes, the same."""
    import threadpoolctl
    import torch

    os.environ.update(thread_variables(threads))
    torch.set_num_threads(threads)
    with contextlib.suppress(RuntimeError):  # only settable once per process, before inter-op work
        torch.set_num_interop_threads(1)
    threadpoolctl.threadpool_limits(threads, user_api="blas")
