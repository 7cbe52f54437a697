"""Why a grid stops before its runs are done, the same on the process pool and on a Dask cluster:
Ctrl-C or SIGTERM (`Terminated`: the runs in flight are marked interrupted), a full disk
(`DiskFull`: every other run would hit the same wall), a lost Dask scheduler (`SchedulerLost`),
or a run that stops making progress (`STALL_TIMEOUT`: it is reported stalled and the grid goes on
without it); and how long one check of `harness check` may take (`CHECK_TIMEOUT`)."""

from __future__ import annotations


class Terminated(KeyboardInterrupt):
    """SIGTERM, handled as Ctrl-C (runs marked interrupted, workers stopped)."""


class DiskFull(OSError):
    """A run failed with ENOSPC: the driver stops the grid instead of failing run after run."""


class SchedulerLost(RuntimeError):
    """The Dask scheduler stopped answering for longer than its grace: the grid stops (its runs
    resume when the command is run again)."""


# Seconds a run may go without progress (no status update, no heartbeat: see runner._Heartbeat)
# before it is reported stalled and its worker stopped. The longest legitimate pause is one SLBO
# inner iteration or one evaluation: seconds to minutes, well under this.
STALL_TIMEOUT = 1800.0

# The time one check of `harness check` may take in its own process (`--timeout`): a check takes
# seconds to a minute under the tiny preset, so ten minutes means it hangs.
CHECK_TIMEOUT = 600.0
