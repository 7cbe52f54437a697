"""A run's evaluations and diagnostics as TensorBoard scalars, beside its CSVs (which stay the record).

`harness run --tensorboard` writes an event file into each run directory as the run learns, every
point flushed at once, so `tensorboard --logdir RESULTS` shows every run of a grid live, named by
its directory (task/algo[@variant]/seed<N>). The x axis is real environment samples, as in the
CSVs. Tags: `eval/return_mean`, `eval/return_std`, `eval/det_return_mean`, `eval/det_return_std`
(sampled actions and the mean action), and `diagnostics/<column>` for each numeric column of
diagnostics.csv. The records are the `tensorboard` package's (its event protos and record framing),
an optional extra: `pip install -e '.[tensorboard]'`; the file is the harness's, opened as every
file of a run is (`results.open_nofollow`).
"""

from __future__ import annotations

import itertools
import math
import numbers
import os
import socket
import time
from pathlib import Path
from typing import Any, Iterable

import numpy as np

INSTALL = "pip install -e '.[tensorboard]'"


def missing() -> str | None:
    """Why TensorBoard scalars cannot be written here (the package is not installed), or None."""
    try:
        import tensorboard  # noqa: F401
    except ImportError:
        return f"--tensorboard needs the optional tensorboard extra: {INSTALL}"
    return None


class ScalarLog:
    """One run's TensorBoard event file, opened by the harness's own file helper: never through a
    link planted at its name, never into a file with other hard links. `purge_step`: a resumed
    run's first step; events a previous attempt wrote at or after it are hidden (that attempt's
    progress past its checkpoint is redone), as TensorBoard's own writer marks them."""

    def __init__(self, run_dir: Path, purge_step: int = 0) -> None:
        problem = missing()
        if problem:  # the run fails saying what to install, not with an import error
            raise ImportError(problem)
        from tensorboard.compat.proto.event_pb2 import Event, SessionLog
        from tensorboard.summary.writer.record_writer import RecordWriter

        from harness.record import results

        name = f"events.out.tfevents.{time.time():.0f}.{socket.gethostname()}.{os.getpid()}.{next(_COUNTER)}"
        self.file = results.open_nofollow(Path(run_dir) / name, "ab")
        self.records = RecordWriter(self.file)
        self._write(Event(wall_time=time.time(), step=purge_step, file_version="brain.Event:2"))
        if purge_step:
            self._write(Event(wall_time=time.time(), step=purge_step, session_log=SessionLog(status=SessionLog.START)))
        self.flush()

    def _write(self, event) -> None:
        self.records.write(event.SerializeToString())

    def _scalar(self, tag: str, value: float, step: int) -> None:
        from tensorboard.compat.proto.event_pb2 import Event
        from tensorboard.compat.proto.summary_pb2 import Summary

        self._write(Event(wall_time=time.time(), step=step, summary=Summary(value=[Summary.Value(tag=tag, simple_value=value)])))

    def flush(self) -> None:
        self.file.flush()

    def evaluation(self, steps: int, stochastic: np.ndarray, deterministic: np.ndarray) -> None:
        """One evaluation: the returns of its episodes with sampled actions and with the mean action."""
        for name, returns in (("return", stochastic), ("det_return", deterministic)):
            self._scalar(f"eval/{name}_mean", float(np.mean(returns)), steps)
            self._scalar(f"eval/{name}_std", float(np.std(returns)), steps)
        self.flush()

    def diagnostics(self, rows: Iterable[dict[str, Any]]) -> None:
        """Diagnostics rows as the algorithm logged them (each with its `samples`)."""
        for row in rows:
            steps = int(row.get("samples", 0))
            for key, value in row.items():
                if key == "samples" or isinstance(value, bool) or not isinstance(value, numbers.Real):
                    continue
                if math.isfinite(value):  # an empty-window NaN (no episode ended) is no point
                    self._scalar(f"diagnostics/{key}", float(value), steps)
        self.flush()

    def close(self) -> None:
        self.file.close()


_COUNTER = itertools.count()
