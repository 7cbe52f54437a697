"""One run: build the algorithm, spend its budget in chunks, evaluate, and record everything.

`execute_run` is the module-level function a worker process receives (plain data in, plain data
out). Evaluation is the harness's and the same for every algorithm: at step 0 and every
`eval_every` real samples, `eval_episodes` episodes on a separately seeded copy of the task, once
with sampled actions and once with the mean action.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import platform
import stat
import subprocess
import sys
import threading
import time
import traceback
from pathlib import Path
from typing import Any, Callable

import numpy as np

from algos.common.errors import one_line
from harness.record import results
from harness.record.evaluation import evaluate
from harness.record.identity import RunSpec
from harness.record.results import disk_full
from harness.record.threads import configure_process
from harness.running import checkpoints
from harness.running.plan import Action, Entry, decide


class RunFailed(RuntimeError):
    """A run stopped for a reason of its own (e.g. NaN losses), recorded as its failure."""


class DirectoryReplaced(RunFailed):
    """The run's directory is no longer the one it opened (swapped for a link or another
    directory while it ran): it stops, and writes nothing more through that path."""


def _directory_identity(run_dir: Path) -> tuple[int, int] | None:
    """(device, inode) of the directory at `run_dir` reached without following a link at its
    name; None if it is a link or not a directory."""
    try:
        info = os.lstat(run_dir)
    except OSError:
        return None
    return (info.st_dev, info.st_ino) if stat.S_ISDIR(info.st_mode) else None


def code_revision() -> str:
    root = Path(__file__).resolve().parents[2]  # the checkout: harness/running/runner.py
    try:
        rev = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True, timeout=5
        )
        return rev.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "") if rev.returncode == 0 else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for pkg in ("torch", "numpy", "numba", "gymnasium", "mujoco", "dm-control", "slbo-bench"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            pass
    return out


def _check_finite(rows: list[dict[str, Any]], algo) -> None:
    """NaN or inf in a diagnostic is divergence. "No data" (no episode ended in the batch) is None,
    an empty cell in diagnostics.csv, and passes."""
    for row in rows:
        for k, v in row.items():
            if isinstance(v, (float, np.floating)) and not np.isfinite(v):
                raise RunFailed(
                    f"diagnostic {k!r} became {v} at {algo.samples} samples (read as divergence; "
                    "an algorithm logs None for no data)"
                )


@contextlib.contextmanager
def _output_to(log_path: Path, capture_fds: bool):
    """Send this run's output to its log: Python-level always; OS-level (MuJoCo's C code) in workers.
    A process whose stdout or stderr was closed (`harness run >&-`) gets them back closed."""
    log = results.open_nofollow(log_path, "a", buffering=1)
    try:
        saved: dict[int, int | None] = {}
        if capture_fds:
            for stream in (sys.stdout, sys.stderr):
                with contextlib.suppress(AttributeError, OSError, ValueError):
                    stream.flush()
            for fd in (1, 2):
                try:
                    saved[fd] = os.dup(fd)
                except OSError:  # closed: nothing to give back
                    saved[fd] = None
                os.dup2(log.fileno(), fd)
        try:
            with contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
                yield log
        finally:
            for stream in (sys.stdout, sys.stderr):
                with contextlib.suppress(AttributeError, OSError, ValueError):
                    stream.flush()
            for fd, old in saved.items():
                if old is None:
                    os.close(fd)
                else:
                    os.dup2(old, fd)
                    os.close(old)
    finally:
        with contextlib.suppress(OSError):  # a full disk fails the last flush; the run's failure says why
            log.close()


def _disk_full_reason(e: OSError) -> str:
    return "no space left on device" + (f" (writing {e.filename})" if e.filename else "")


class _Heartbeat:
    """While a run executes, a thread marks progress (`RunLock.touch`) each second in which its
    algorithm took samples or logged diagnostics. A worker that is stopped (SIGSTOP) or whose
    `learn` hangs gives none, and the driver reports the run stalled (harness.running.stopping.STALL_TIMEOUT)."""

    def __init__(self, lock: results.RunLock) -> None:
        self.lock, self.algo = lock, None
        self.stopped = threading.Event()
        self.thread = threading.Thread(target=self._beat, name="run-heartbeat", daemon=True)
        self.thread.start()

    def stop(self) -> None:
        """Stop and join the thread: one left running when the interpreter exits after a serial run
        aborts the process (`terminate called without an active exception`, exit -6)."""
        self.stopped.set()
        self.thread.join(timeout=5.0)

    def _beat(self) -> None:
        last = None
        while not self.stopped.wait(1.0):
            algo = self.algo
            # while the run sets up (imports, building the algorithm) every second counts as progress
            mark = time.time() if algo is None else (getattr(algo, "samples", 0), len(getattr(algo, "_diagnostics", ())))
            if mark != last:
                self.lock.touch()
                last = mark


_heartbeat: _Heartbeat | None = None


def _watch(algo) -> None:
    """Tell this process's heartbeat which algorithm's progress to watch."""
    if _heartbeat is not None:
        _heartbeat.algo = algo


class _Notes(list):
    """A run's notes for the user, said when they happen (not when the run ends, hours later):
    to `echo` where the run is in the driver's process, and into status.json once the run has
    one (the driver polls it)."""

    def __init__(self, echo: Callable[[str], None] | None = None) -> None:
        super().__init__()
        self.echo = echo
        self.run_dir: Path | None = None
        self.streams = sys.stdout, sys.stderr  # the terminal's, before the run sends its output to run.log

    def say(self, *texts: str) -> None:
        for text in texts:
            self.append(text)
            if self.echo is not None:
                inner = sys.stdout, sys.stderr
                sys.stdout, sys.stderr = self.streams
                try:
                    self.echo(text)
                finally:
                    sys.stdout, sys.stderr = inner
        if self.run_dir is not None and texts:
            with contextlib.suppress(OSError):  # a note never fails the run
                results.write_status(self.run_dir, "running", notes=list(self))


def _say(notes: list[str], text: str) -> None:
    notes.say(text) if isinstance(notes, _Notes) else notes.append(text)


def execute_run(
    entry_dict: dict[str, Any],
    in_worker: bool = True,
    tensorboard: bool = False,
    keep_checkpoint: bool = True,
    wandb_group: str | None = None,
    echo_note: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Carry out the plan's entry for one run (`harness.running.plan.Entry.to_dict()`: plain data, what a
    worker process receives): under the run's lock its action is decided again by the plan's own
    function (`harness.running.plan.decide`), said if it changed since the plan, and acted on here, in
    one place. Returns the run's summary. A run another process holds is left alone (state
    'busy'). `tensorboard`: also write its evaluations and diagnostics as TensorBoard scalars in
    its directory, live; `keep_checkpoint`: keep the whole final checkpoint when it finishes (its
    agent is kept always).

    The summary's `notes` are things the user must hear about (a damaged file set aside). Each is
    said when it happens: passed to `echo_note` (a run in the driver's process) and kept in
    status.json's `notes`, which the driver polls; `disk_full` tells it to stop the grid."""
    planned = Entry.from_dict(entry_dict)
    spec = planned.spec
    run_dir = planned.run_dir
    unsafe = results.unsafe_run_path(planned.out, spec.run_name)
    if unsafe:  # nothing is written: status.json too would land outside the results directory
        return {"run": spec.run_name, "state": "failed", "error": f"{unsafe}; refusing to run it (nothing written)"}
    global _heartbeat
    lock = results.RunLock(run_dir)
    notes = _Notes(echo_note)
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        if not lock.acquire():
            return {"run": spec.run_name, "state": "busy", "error": "running in another process"}
        _heartbeat = _Heartbeat(lock)
        entry = _recheck(planned, notes)
        if entry.action is Action.SKIP:
            return {**_finished_summary(spec, results.read_status(run_dir) or {}), "notes": list(notes)}
        if entry.action is Action.CONFLICT and planned.action is not Action.CONFLICT:
            why = "a finished run of other settings appeared there after the plan; rerun the command to see it"
            return {"run": spec.run_name, "state": "failed", "error": why, "notes": list(notes)}
        if entry.action is Action.CONFLICT:  # --force: the finished run is kept whole beside the new one
            lock = _replace(entry, lock, notes)
        _clear_the_way(entry, notes)
        return _execute_locked(spec, run_dir, in_worker, notes, tensorboard, keep_checkpoint, entry, wandb_group)
    except results.UnsafeFile as e:
        reason = f"{e.filename} {e.strerror}"
        with contextlib.suppress(OSError):  # status.json is written without following links
            results.write_status(run_dir, "failed", error=reason)
        return {"run": spec.run_name, "state": "failed", "error": reason, "notes": list(notes)}
    except OSError as e:
        if not disk_full(e):
            raise
        reason = _disk_full_reason(e)
        with contextlib.suppress(OSError):
            results.write_status(run_dir, "failed", error=reason)
        return {"run": spec.run_name, "state": "failed", "error": reason, "disk_full": True, "notes": list(notes)}
    finally:
        if _heartbeat is not None:
            _heartbeat.stop()
            _heartbeat = None
        lock.release()


def _kind(action: Action) -> Action:
    """Run, resume, set aside and extend are one kind of work: this run's, carried on. A retry
    after a worker died resumes what the first attempt set aside or extended."""
    return action if action in (Action.SKIP, Action.CONFLICT) else Action.RUN


def _recheck(planned: Entry, notes) -> Entry:
    """The run's action decided again under its lock, by the plan's function: another process may
    have run, finished or replaced it since the plan. A change of kind is said, and the new
    action wins."""
    entry = decide(planned.spec, planned.out)
    if _kind(entry.action) is not _kind(planned.action):
        notes.say(
            f"the plan said {planned.action.name.lower().replace('_', ' ')}, but under the run's lock its "
            f"directory says {entry.action.name.lower().replace('_', ' ')} (it changed since the plan); doing that"
        )
    return entry


def _finished_summary(spec: RunSpec, status: dict[str, Any]) -> dict[str, Any]:
    """A run another process finished between the plan and the lock."""
    return {
        "run": spec.run_name,
        "state": "finished",
        "last_return": status.get("last_return", float("nan")),
        "wall_time": status.get("wall_time", 0.0),
        "steps": status.get("steps"),
        "already": True,
    }


def _replace(entry: Entry, lock: results.RunLock, notes) -> results.RunLock:
    """--force: keep the finished run of other settings whole as `seed<N>.replaced-<time>` (its
    lock goes with it, still held), and lock the fresh directory the new run starts in."""
    aside = results.set_aside(entry.run_dir, "replaced")
    notes.say(f"--force: the finished run of other settings was kept as {aside.name}")
    entry.run_dir.mkdir()
    fresh = results.RunLock(entry.run_dir)
    if not fresh.acquire():  # nobody else can hold a directory made just now
        raise RunFailed(f"{entry.run_dir} was locked by another process as soon as it was made")
    lock.release()
    if _heartbeat is not None:
        _heartbeat.lock = fresh
    return fresh


def _clear_the_way(entry: Entry, notes) -> None:
    """What the entry's action asks of the directory before the run starts: what is not this run's
    kept aside under other names (never deleted), or the finished run it extends named."""
    run_dir = entry.run_dir
    if entry.action is Action.SET_ASIDE and entry.problem:
        notes.say(*_set_aside_unknown(run_dir, entry.problem))
    elif entry.action is Action.SET_ASIDE:
        steps = (results.read_status(run_dir) or {}).get("steps", "?")
        notes.say(_set_aside_run(run_dir, entry.recorded, steps, "an unfinished run with other settings"))
    elif entry.action is Action.EXTEND:
        notes.say(
            f"extending the finished run of {entry.done:,} samples (result hash {entry.recorded}) from its "
            f"kept checkpoint to {entry.spec.budget:,}"
        )


def _set_aside_unknown(run_dir: Path, problem: str) -> list[str]:
    """A run whose status.json is damaged is of unknown state: keep that file, and the CSVs when no
    checkpoint can vouch for them, under other names, then run it again."""
    kept = [results.set_aside(run_dir / results.STATUS).name]
    if not (run_dir / results.CHECKPOINT).exists():
        for name in (results.EVAL_CSV, results.DIAGNOSTICS_CSV):
            if (run_dir / name).exists():
                kept.append(results.set_aside(run_dir / name).name)
    return [f"{problem}; treated as unknown and run again, keeping " + ", ".join(kept)]


def _set_aside_run(run_dir: Path, recorded: str, steps: Any, what: str) -> str:
    """A run of another result hash that cannot be resumed (`what` it is): keep its files under
    other names, so that starting this one loses none of its results."""
    names = (results.STATUS, results.CONFIG, results.CHECKPOINT, results.EVAL_CSV, results.DIAGNOSTICS_CSV, results.LOG)
    kept = [results.set_aside(run_dir / name, f"hash-{recorded}").name for name in names if (run_dir / name).exists()]
    return f"{what} (result hash {recorded}, {steps} samples) was here; the run starts over, keeping " + ", ".join(kept)


def _execute_locked(
    spec: RunSpec,
    run_dir: Path,
    in_worker: bool,
    notes: list[str],
    tensorboard: bool = False,
    keep_checkpoint: bool = False,
    entry: Entry | None = None,
    wandb_group: str | None = None,
) -> dict[str, Any]:
    start = time.time()
    results.write_status(
        run_dir,
        "running",
        pid=os.getpid(),
        host=platform.node(),
        steps=0,
        started=start,
        hash=spec.result_hash(),
        error=None,
        traceback=None,
        notes=list(notes),
    )
    if isinstance(notes, _Notes):
        notes.run_dir = run_dir  # from here on each note is also kept in status.json as it comes
    with _output_to(run_dir / results.LOG, capture_fds=in_worker) as log:
        try:
            extension = entry if entry is not None and entry.action is Action.EXTEND else None
            summary = _train_and_evaluate(spec, run_dir, log, notes, tensorboard, keep_checkpoint, extension, wandb_group)
        except BaseException as e:  # noqa: BLE001 - every failure is recorded, then re-raised if fatal
            state = "interrupted" if isinstance(e, KeyboardInterrupt) else "failed"
            reason = str(e) if isinstance(e, RunFailed) else _disk_full_reason(e) if disk_full(e) else f"{type(e).__name__}: {e}"
            with contextlib.suppress(OSError):  # the log may be on the disk that is full
                traceback.print_exc(file=log)
            if not isinstance(e, DirectoryReplaced):  # else the status would land where the path now leads
                results.write_status(
                    run_dir, state, error=reason, traceback=traceback.format_exc(), wall_time=time.time() - start
                )
            if isinstance(e, (KeyboardInterrupt, SystemExit)):
                raise
            return {
                "run": spec.run_name,
                "state": state,
                "error": reason,
                "wall_time": time.time() - start,
                "disk_full": disk_full(e),
                "notes": list(notes),
            }
    return {**summary, "notes": list(notes)}


def _train_and_evaluate(
    spec: RunSpec,
    run_dir: Path,
    log,
    notes: list[str],
    tensorboard: bool = False,
    keep_checkpoint: bool = False,
    extension: Entry | None = None,
    wandb_group: str | None = None,
) -> dict[str, Any]:
    """One run: its config, its algorithm built or resumed (or, for an `extension`, the finished
    run it extends), its budget learnt with evaluations, finished."""
    from harness.tasks import get_task

    configure_process(spec.threads)
    _seed_globals(spec.seed)
    task = get_task(spec.task)
    cls, settings = spec.settings()
    identity = {"algo": spec.algo, "task": spec.task, "seed": spec.seed, "variant": spec.short_variant}
    evals = results.CsvAppender(run_dir / results.EVAL_CSV, results.EVAL_COLUMNS)
    diagnostics = results.CsvAppender(run_dir / results.DIAGNOSTICS_CSV, [*identity, "samples"])
    history = _extended_from(run_dir, extension)
    algo, ckpt = _build_or_resume(
        spec,
        run_dir,
        notes,
        lambda: cls(task, settings, seed=spec.seed, device=spec.device),
        evals,
        diagnostics,
        extension.recorded if extension else None,
    )
    if extension and not ckpt:  # the kept checkpoint could not be used: the finished run is kept whole
        _say(notes, _set_aside_run(run_dir, extension.recorded, extension.done, "the finished run it was to extend"))
        history = []
    _write_config(run_dir, spec, settings, history)
    start = _begin(spec, run_dir, log, notes, algo, ckpt, evals, diagnostics)
    run = _Training(spec, run_dir, log, task, algo, identity, evals, diagnostics, start, opened=_directory_identity(run_dir))
    if tensorboard:  # beside the CSVs (which stay the record); a resume hides the steps it redoes
        from harness.running.tensorboard import ScalarLog

        # the checkpoint's own step was written before it and is not redone: hide only what came after
        run.scalars.append(ScalarLog(run_dir, purge_step=algo.samples + 1 if ckpt else 0))
    if wandb_group is not None:  # the same scalars in Weights & Biases, one W&B run per run, resumed with it
        from harness.running.wandb_log import WandbLog

        config = {"spec": spec.to_dict(), "settings": dataclasses.asdict(settings), "result_hash": spec.result_hash()}
        run.scalars.append(WandbLog(run_dir, spec.run_name, wandb_group, config, spec.result_hash()))
    last = run.train(resumed=bool(ckpt))
    return run.finish(settings, last, keep_checkpoint)


def _seed_globals(seed: int) -> None:
    """torch's and numpy's global RNGs, seeded with the run's seed before its algorithm is built."""
    import torch

    torch.manual_seed(seed)
    np.random.seed(seed)


def _extended_from(run_dir: Path, extension: Entry | None) -> list[dict[str, Any]]:
    """What the run was extended from, oldest first: the finished runs (budget, result hash, the
    code that made them) it continues, as its config.json records them."""
    try:
        config = json.loads(results.read_bytes(run_dir / results.CONFIG).decode("utf-8"))
    except (OSError, ValueError):
        config = {}
    history = list(config.get("extended_from") or []) if isinstance(config, dict) else []
    if extension:
        history.append({"budget": extension.done, "hash": extension.recorded, "code_revision": config.get("code_revision")})
    return history


def _write_config(run_dir: Path, spec: RunSpec, settings, extended_from: list[dict[str, Any]] | None = None) -> None:
    """config.json: the run's spec, settings and result hash, the code and libraries it ran on,
    and, for a run extended to a larger budget, the finished runs it continues."""
    import harness

    results.write_json_atomic(
        run_dir / results.CONFIG,
        {
            "spec": spec.to_dict(),
            "variant": spec.variant,
            "hash": spec.result_hash(),
            "settings": dataclasses.asdict(settings),
            "versions": versions(),
            "code_revision": code_revision(),
            "harness_version": harness.__version__,
            **({"extended_from": extended_from} if extended_from else {}),
        },
    )


def _build_or_resume(
    spec: RunSpec,
    run_dir: Path,
    notes: list[str],
    build: Callable[[], Any],
    evals: results.CsvAppender,
    diagnostics: results.CsvAppender,
    extends: str | None = None,
) -> tuple[Any, dict[str, Any] | None]:
    """(the algorithm, its checkpoint): restored from the run's checkpoint (or that of the finished
    run of hash `extends`) with its CSVs as they were then, or (checkpoint None) built from its
    seed when there is no checkpoint it can use."""
    algo = build()
    ckpt, note = checkpoints.load(run_dir, spec.result_hash(), extends)
    if note:
        _say(notes, note)
    if not ckpt:
        return algo, None
    try:
        algo.load_state_dict(ckpt["algo"])
    except Exception as e:  # noqa: BLE001 - a checkpoint of the wrong structure would fail every retry
        aside = results.set_aside(run_dir / results.CHECKPOINT)
        _say(notes, f"checkpoint.pt has the wrong structure ({one_line(e)}); kept as {aside.name}; the run starts over")
        # A half-restored algorithm is not trusted: build it again from the same seeds.
        _seed_globals(spec.seed)
        return build(), None
    for appender, key in ((evals, "eval_csv"), (diagnostics, "diagnostics_csv")):
        restored = appender.restore(ckpt[key])
        if restored:
            _say(notes, restored)
    return algo, ckpt


def _begin(
    spec: RunSpec,
    run_dir: Path,
    log,
    notes: list[str],
    algo,
    ckpt: dict[str, Any] | None,
    evals: results.CsvAppender,
    diagnostics: results.CsvAppender,
) -> float:
    """The run's start time (a resumed run's less its wall time so far); its status and log say where it starts."""
    if ckpt:
        start = time.time() - ckpt["wall_time"]
        results.write_status(run_dir, "running", steps=algo.samples, checkpoint_steps=algo.samples)
        print(f"run {spec.run_name}: resumed from its checkpoint at {algo.samples} samples", file=log)
    else:
        evals.keep_first(0)
        diagnostics.keep_first(0)
        start = time.time()
        results.write_status(run_dir, "running", checkpoint_steps=0)
        print(f"run {spec.run_name}: {spec.algo} on {spec.task}, seed {spec.seed}, {spec.budget} samples", file=log)
    for n in notes:
        print(f"note: {n}", file=log)
    return start


@dataclasses.dataclass
class _Training:
    """A run under way: its algorithm on its task, its CSVs, its clock and (optionally) its TensorBoard log."""

    spec: RunSpec
    run_dir: Path
    log: Any
    task: Any
    algo: Any
    identity: dict[str, Any]
    evals: results.CsvAppender
    diagnostics: results.CsvAppender
    start: float
    scalars: list[Any] = dataclasses.field(default_factory=list)  # TensorBoard's and W&B's logs, where asked for
    final_agent: dict[str, Any] | None = None  # the agent as the final evaluation finds it
    opened: tuple[int, int] | None = None  # the run directory's identity when the run began

    def still_here(self) -> None:
        """Raise DirectoryReplaced when the run directory is no longer the one the run opened: a
        directory swapped for a link (or another) mid-run would take its files elsewhere."""
        if self.opened is None or _directory_identity(self.run_dir) != self.opened:
            raise DirectoryReplaced(
                f"{self.run_dir} is no longer the directory the run opened (replaced or "
                "swapped for a link while it ran); it stopped and wrote nothing more there"
            )

    def train(self, resumed: bool) -> float:
        """Learn the budget in chunks up to each evaluation; after each, its diagnostics, an evaluation, a checkpoint."""
        spec, algo = self.spec, self.algo
        _watch(algo)
        last = self.evaluate() if not resumed else float("nan")
        while algo.samples < spec.budget:
            before = algo.samples
            chunk = min(spec.eval_every - algo.samples % spec.eval_every, spec.budget - algo.samples)
            algo.learn(chunk)
            if algo.samples != before + chunk:
                raise RunFailed(f"{spec.algo}.learn({chunk}) consumed {algo.samples - before} samples")
            rows = algo.pop_diagnostics()
            _check_finite(rows, algo)
            self.still_here()
            self.diagnostics.append({**self.identity, **row} for row in rows)
            for log in self.scalars:
                log.diagnostics(rows)
            if algo.samples >= spec.budget:  # the agent as the final evaluation finds it (acting RNG included)
                self.final_agent = algo.agent_state()
            last = self.evaluate()
            if algo.samples < spec.budget:
                self.checkpoint()
        return last

    def evaluate(self) -> float:
        """An evaluation with sampled and with mean actions, into eval.csv, the status and the log; the sampled mean."""
        spec, algo, start = self.spec, self.algo, self.start
        stochastic = evaluate(algo, self.task, spec.seed, spec.eval_episodes, deterministic=False)
        deterministic = evaluate(algo, self.task, spec.seed, spec.eval_episodes, deterministic=True)
        if not (np.isfinite(stochastic).all() and np.isfinite(deterministic).all()):
            raise RunFailed(f"evaluation return is not finite at {algo.samples} samples")
        self.still_here()
        self.evals.append(
            [
                {
                    **self.identity,
                    "steps": algo.samples,
                    "wall_time": round(time.time() - start, 3),
                    "return_mean": stochastic.mean(),
                    "return_std": stochastic.std(),
                    "det_return_mean": deterministic.mean(),
                    "det_return_std": deterministic.std(),
                    "episodes": spec.eval_episodes,
                }
            ]
        )
        for log in self.scalars:
            log.evaluation(algo.samples, stochastic, deterministic)
        results.write_status(
            self.run_dir,
            "running",
            steps=algo.samples,
            last_return=float(stochastic.mean()),
            last_det_return=float(deterministic.mean()),
        )
        print(
            f"  {algo.samples:>9d} samples  return {stochastic.mean():9.2f}  "
            f"(mean action {deterministic.mean():9.2f})  {time.time() - start:7.1f}s",
            file=self.log,
        )
        return float(stochastic.mean())

    def checkpoint(self) -> None:
        """checkpoint.pt: the algorithm's whole state and the CSVs so far, refused now if a resume could not use it."""
        from algos.conformance import weights_only_problem

        spec, algo = self.spec, self.algo
        self.still_here()
        state = algo.state_dict()
        bad = checkpoints.non_finite(state)
        if bad:
            raise RunFailed(f"parameter or state {bad!r} is NaN/inf at {algo.samples} samples")
        refused = weights_only_problem(state)
        if refused:  # it would be written, then refused at the resume (hours later): say it now
            raise RunFailed(
                f"{spec.algo}.state_dict() {refused}, which torch.load(weights_only=True) refuses: "
                "the run could never resume from its checkpoint"
            )
        checkpoints.save(
            self.run_dir,
            {
                "hash": spec.result_hash(),
                "algo": state,
                "eval_rows": self.evals.rows_written,
                "diagnostics_rows": self.diagnostics.rows_written,
                "wall_time": time.time() - self.start,
                "eval_csv": self.evals.snapshot(),
                "diagnostics_csv": self.diagnostics.snapshot(),
            },
        )
        results.write_status(self.run_dir, "running", checkpoint_steps=algo.samples)  # where a resume starts

    def finish(self, settings, last: float, keep_checkpoint: bool) -> dict[str, Any]:
        """The finished run: its agent file, its status with eval.csv's checksum, its summary."""
        from harness.record import agent as agent_file

        spec, algo, run_dir = self.spec, self.algo, self.run_dir
        self.still_here()
        # A finished run keeps its agent (the acting part: small); the whole checkpoint (SAC's is GBs)
        # only when asked, for continuing training later.
        agent_file.save(
            run_dir, spec, settings, self.final_agent if self.final_agent is not None else algo.agent_state(), algo.samples
        )
        if keep_checkpoint:
            self.checkpoint()
        wall = time.time() - self.start
        # The checksum lets `status`, `compare`, `plot` and `collect` flag the file if it is damaged later.
        eval_rows, eval_sha = results.file_digest(self.evals.path)
        results.write_status(
            run_dir,
            "finished",
            steps=algo.samples,
            last_return=last,
            wall_time=wall,
            samples_per_second=algo.samples / wall,
            eval_rows=eval_rows,
            eval_sha256=eval_sha,
        )
        if not keep_checkpoint:
            (run_dir / results.CHECKPOINT).unlink(missing_ok=True)
        for log in self.scalars:
            log.close()
        return {"run": spec.run_name, "state": "finished", "last_return": last, "wall_time": wall, "steps": algo.samples}
