"""Progress of a grid as it runs: runs done / running / failed, samples/s and the ETA, read from
the runs' status files; the runs' notes said once, as they happen."""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any, Callable

from harness.record import results
from harness.record.identity import RunSpec


class Progress:
    """Runs done / running / failed, samples/s and ETA, read from the runs' status files.

    On a terminal (`live`, default: stderr is one) a tqdm line for the grid redrawn every second,
    a line beneath it for each run it is running (`run_line`), and the run messages printed above;
    otherwise (a log file) one line for the grid every `every` seconds (60)."""

    def __init__(
        self,
        specs: list[RunSpec],
        out: Path,
        echo: Callable[[str], None],
        every: float | None = None,
        live: bool | None = None,
        expected: float | None = None,
    ):
        """`expected`: the plan's estimate of the grid's wall seconds: the ETA until the grid's own
        speed can be measured, and the yardstick of the note that it runs far slower."""
        self.specs, self.out, self.echo = specs, out, echo
        self.expected, self.said_slow = expected, False
        self.live = sys.stderr.isatty() if live is None else live
        self.every = every if every is not None else (1.0 if self.live else 60.0)
        self.total = sum(s.budget for s in specs)
        self.start = time.monotonic()  # rates and the ETA on this process's monotonic clock
        self.last = self.start
        self.finished: dict[str, dict[str, Any]] = {}
        self.said: dict[str, int] = {}  # notes said per run, as they happened
        # samples of resumed runs at the start: not counted in samples/s
        statuses = {s.run_name: results.read_status(out / s.run_name) or {} for s in specs}
        self.at_start = {name: st.get("steps", 0) or 0 for name, st in statuses.items()}
        # a run begun by this grid writes a new `started`: its notes are this grid's (no clock compared)
        self.started_before = {name: st.get("started") for name, st in statuses.items()}
        self.initial = sum(self.at_start.values())
        self.bar = None
        self.run_bars: dict[str, Any] = {}  # on a terminal: a line per running run, beneath the grid's
        if self.live and specs:
            from tqdm import tqdm

            self.bar = tqdm(
                total=self.total,
                initial=self.initial,
                unit="sample",
                unit_scale=True,
                dynamic_ncols=True,
                file=sys.stderr,
                smoothing=0.05,
                mininterval=self.every,
            )

    def say(self, text: str) -> None:
        if self.bar is None:
            self.echo(text)
        else:
            with self.bar.external_write_mode():
                self.echo(text)

    def note(self, run: str, text: str) -> None:
        """A run's note, said once, when it happens."""
        self.said[run] = self.said.get(run, 0) + 1
        self.say(f"note: {run}: {text}")

    def poll_notes(self, specs: list[RunSpec]) -> None:
        """Say the new notes that running runs of this grid keep in their status.json."""
        for spec in specs:
            status = results.read_status(self.out / spec.run_name)
            if (
                not status
                or status.get("state") != results.State.RUNNING
                or status.get("started") == self.started_before.get(spec.run_name)
            ):
                continue  # not begun by this grid: its notes are an older run's
            for text in (status.get("notes") or [])[self.said.get(spec.run_name, 0) :]:
                self.note(spec.run_name, str(text))

    def record(self, summary: dict[str, Any]) -> None:
        self.finished[summary["run"]] = summary
        line = self.run_bars.pop(summary["run"], None)
        if line is not None:
            line.close()
        for note in (summary.get("notes") or [])[self.said.get(summary["run"], 0) :]:
            self.note(summary["run"], note)
        if summary["state"] == results.State.FINISHED and summary.get("already"):
            self.say(f"finished {summary['run']} (by another process)")
        elif summary["state"] == results.State.FINISHED:
            self.say(f"finished {summary['run']}: return {summary['last_return']:.1f} in {summary['wall_time']:.0f}s")
        elif summary["state"] == results.State.BUSY:
            self.say(f"skipped {summary['run']}: running in another process")
        else:
            self.say(f"{summary['state']} {summary['run']}: {summary.get('error')}")

    def _status_steps(self, spec: RunSpec) -> int:
        return (results.read_status(self.out / spec.run_name) or {}).get("steps", 0) or 0

    def _elsewhere(self, spec: RunSpec) -> bool:
        """Finished or being run by another process: its samples are not this grid's work."""
        done = self.finished.get(spec.run_name)
        return bool(done) and (done["state"] == results.State.BUSY or bool(done.get("already")))

    def _steps(self, ours: bool = False) -> int:
        steps = 0
        for s in self.specs:
            if ours and self._elsewhere(s):
                continue
            done = self.finished.get(s.run_name)
            if done and done["state"] == results.State.FINISHED:
                steps += s.budget
            elif not done:
                steps += self._status_steps(s)
            else:  # failed, or busy elsewhere: what it had when this grid began
                steps += self.at_start[s.run_name]
        return steps

    def tick(self, running: int, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self.last < self.every:
            return
        self.last = now
        steps = self._steps()
        failed = sum(d["state"] not in (results.State.FINISHED, results.State.BUSY) for d in self.finished.values())
        ok = len(self.finished) - failed
        counts = f"{ok}/{len(self.specs)} done, {running} running, {failed} failed"
        # the rate and the ETA count only the samples this grid makes itself
        made = self._steps(ours=True) - sum(self.at_start[s.run_name] for s in self.specs if not self._elsewhere(s))
        elapsed = max(now - self.start, 1e-9)
        rate = made / elapsed
        left = sum(s.budget - self._status_steps(s) for s in self.specs if s.run_name not in self.finished)
        self._say_if_slow(elapsed, rate, left)
        if self.bar is not None:
            self.bar.set_postfix_str(counts, refresh=False)
            self.bar.update(max(steps, self.initial) - self.bar.n)
            self._run_lines()
            return
        self.echo(f"[{counts}] {rate:,.0f} samples/s, ETA {self._eta(elapsed, rate, left)}")

    # Until a grid has run this long, its speed is its start (imports, first evaluations), not its pace.
    MEASURE_AFTER = 120.0

    def _eta(self, elapsed: float, rate: float, left: int) -> str:
        """The measured ETA, or before the speed can be measured the estimate's, said as such."""
        if self.expected and elapsed < self.MEASURE_AFTER and left:
            return f"{max(self.expected - elapsed, 0) / 60:.1f} min (the estimate's; measured after {self.MEASURE_AFTER:.0f} s)"
        return f"{left / rate / 60:.1f} min" if rate > 0 else "?"

    def _say_if_slow(self, elapsed: float, rate: float, left: int) -> None:
        """Once: the grid runs at less than half the speed its estimate assumed (a busy or slower
        machine), judged after a tenth of the estimate or five minutes, whichever is later."""
        if self.said_slow or not self.expected or rate <= 0 or elapsed < max(300.0, self.expected / 10):
            return
        projected = elapsed + left / rate
        if projected > 2 * self.expected:
            self.said_slow = True
            self.say(
                f"note: the grid runs about {projected / self.expected:.1f}x slower than its estimate "
                f"({self.expected / 3600:.2f} h): about {projected / 3600:.2f} h at the speed measured so far "
                "(a busy or slower machine?)"
            )

    def _run_lines(self) -> None:
        """On a terminal, each running run of this grid its own line beneath the grid's."""
        from tqdm import tqdm

        for spec in self.specs:
            if spec.run_name in self.finished:
                continue
            status = results.read_status(self.out / spec.run_name) or {}
            if status.get("state") != results.State.RUNNING or status.get("started") == self.started_before.get(spec.run_name):
                continue  # not begun by this grid (yet)
            line = self.run_bars.get(spec.run_name)
            if line is None:
                # tqdm gives it the first free line beneath the grid's, and frees it when it closes
                line = tqdm(total=0, bar_format="{desc}", leave=False, file=sys.stderr, dynamic_ncols=True)
                self.run_bars[spec.run_name] = line
            line.set_description_str(run_line(spec, status))

    def close(self) -> None:
        for line in self.run_bars.values():
            line.close()
        self.run_bars.clear()
        if self.bar is not None:
            self.bar.close()


def run_line(spec: RunSpec, status: dict[str, Any]) -> str:
    """One running run's progress: its name, samples of its budget, and its last evaluation."""
    steps = int(status.get("steps") or 0)
    ret = status.get("last_return")
    last = f", return {ret:.1f} at its last evaluation" if isinstance(ret, (int, float)) else ""
    return f"  {spec.run_name}: {steps:,} of {spec.budget:,} samples ({100 * steps / max(spec.budget, 1):.0f}%){last}"
