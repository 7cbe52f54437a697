"""The checks `harness check ALGO` runs: the algorithm's interface (`algos.conformance`), and what
the harness relies on beyond it: an algorithm that declares it learns the same whatever its
budget (`Algorithm.learns_regardless_of_budget`) gives, in a finished run extended from N to 2N
samples, the eval.csv of a run straight to 2N."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import pandas as pd

import algos
from algos import conformance
from algos.common.errors import one_line
from harness import tasks
from harness.running import executor
from harness.running.grid import build_grid
from harness.running.plan import Action, Plan
from harness.running.stopping import CHECK_TIMEOUT


def _grid(algo: str, task: str, budget: int, every: int) -> list:
    overrides = {algo: {k: [v] for k, v in algos.preset(algo, "tiny").items()}}
    return build_grid([algo], [task], [0], budget, overrides, every, 2, preset="tiny")


def check_extension(algo: str, task: str, first: int, second: int, every: int) -> str | None:
    """None if a run of `first` samples (evaluating every `every`) extended to `second` has the
    eval.csv (but for wall times) of a run straight to `second`; or, where it cannot (a `first`
    off the evaluation grid, or an algorithm that does not declare it learns regardless of the
    budget), if the plan refuses to extend it and says why; else what was wrong."""
    longer = _grid(algo, task, second, every)
    cls, settings = longer[0].settings()
    growable = cls.learns_regardless_of_budget(settings) and first % every == 0
    with tempfile.TemporaryDirectory(prefix="harness-check-") as tmp:
        extended, straight = Path(tmp) / "extended", Path(tmp) / "straight"
        quiet = dict(backend="serial")
        done = executor.run_grid(_grid(algo, task, first, every), extended, echo=lambda _: None, keep_checkpoint=True, **quiet)
        if done.failed:
            return f"the run of {first} samples failed: {done.summaries}"
        (entry,) = Plan.of(longer, extended).entries
        if not growable:
            if entry.action is Action.CONFLICT and entry.why:
                return None
            return f"a run of {first} samples that cannot grow (every {every}) was planned to {entry.action.name}"
        if entry.action is not Action.EXTEND:
            return f"the finished run of {first} samples was planned to {entry.action.name}, not extended ({entry.why})"
        run_dir = extended / longer[0].run_name
        before = (run_dir / "eval.csv").read_bytes()
        for out in (extended, straight):
            outcome = executor.run_grid(longer, out, echo=lambda _: None, **quiet)
            if outcome.failed:
                return f"the run to {second} samples in {out.name} failed: {outcome.summaries}"
        # an extension continues the finished run: its rows stay as they were (wall times too)
        if not (run_dir / "eval.csv").read_bytes().startswith(before):
            return f"the extension did not continue the finished run: its first {first} samples' rows changed"
        config = json.loads((run_dir / "config.json").read_text())
        if [e.get("budget") for e in config.get("extended_from", [])] != [first]:
            return f"config.json does not say what the run was extended from: {config.get('extended_from')!r}"
        a, b = (pd.read_csv(out / longer[0].run_name / "eval.csv").drop(columns="wall_time") for out in (extended, straight))
        if not a.equals(b):
            return (
                f"extended from {first} to {second} samples (every {every}), eval.csv differs from a run straight "
                f"to {second}: returns {a['return_mean'].tolist()} against {b['return_mean'].tolist()}"
            )
    return None


def extension_cases(budget: int) -> dict[str, tuple[int, int, int]]:
    """The extensions `harness check` tries, as (first budget, second budget, interval): on the
    evaluation grid (N to 2N), to a budget off it, and from a budget off it (refused)."""
    every = max(budget // 2, 1)
    end_off = 2 * budget + every // 2
    return {
        f"extended from {budget} to {2 * budget} samples: a run straight to it (or refused where it learns by its budget)": (
            budget,
            2 * budget,
            every,
        ),
        f"extended from {budget} to {end_off} (a budget off the evaluation grid): likewise": (budget, end_off, every),
        f"extended from {budget + every // 2} (off the evaluation grid) to {2 * budget}: refused, the plan saying why": (
            budget + every // 2,
            2 * budget,
            every,
        ),
    }


def run_checks(algo: str, task: str, budget: int | None, timeout: float = CHECK_TIMEOUT) -> list[tuple[str, str | None]]:
    """Every check on algorithm `algo` on `task`, each in a process of its own limited to `timeout`
    seconds: [(check, None if it passed else what was wrong)]. An algorithm that hangs, exits
    (sys.exit, os._exit) or is killed fails that check with a line that says so."""
    budget = budget or conformance.default_budget(algo)
    labels = [*conformance.CHECKS, *extension_cases(budget)]
    return [(label, _in_own_process(label, algo, task, budget, timeout)) for label in labels]


def _in_own_process(label: str, algo: str, task: str, budget: int, timeout: float) -> str | None:
    """The check's answer from a process of its own, timed from when it has started (imported
    what it needs): killed after `timeout` seconds more."""
    context = _context()
    receive, send = context.Pipe(duplex=False)
    proc = context.Process(target=_check_child, args=(label, algo, task, budget, send), daemon=True)
    proc.start()
    send.close()
    answer = _NO_ANSWER
    if _received(receive, STARTUP_TIMEOUT) == _STARTED:
        answer = _received(receive, timeout)
    proc.join(5 if answer is not _NO_ANSWER else 0.5)
    if proc.is_alive():
        proc.kill()
        proc.join()
        if answer is _NO_ANSWER:
            return f"no answer after {timeout:g}s (the algorithm hangs?); its process was killed"
    if answer is _NO_ANSWER:
        code = proc.exitcode
        how = f"was killed by signal {-code}" if code is not None and code < 0 else f"exited with code {code}"
        return f"its process {how} before the check ended (sys.exit or os._exit in the algorithm?)"
    return answer


def _context():
    """Each check's process is forked from a server that has imported torch, the algorithms and the
    tasks once (`forkserver`, those modules preloaded): a fresh process per check, without each one
    importing them again. Where there is no forkserver, each is spawned."""
    import multiprocessing

    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload([__name__])
    return context


# A check's process may take this long to start (importing torch and the tasks on a busy machine).
STARTUP_TIMEOUT = 300.0
_NO_ANSWER = object()
_STARTED = "started"


def _received(receive, timeout: float):
    """The next message within `timeout` seconds; _NO_ANSWER when none came or the process ended."""
    try:
        return receive.recv() if receive.poll(timeout) else _NO_ANSWER
    except (EOFError, OSError):  # the child ended without a word
        return _NO_ANSWER


def _check_child(label: str, algo: str, task: str, budget: int, send) -> None:
    """One check in its own process: that it started, then its answer (None, or what was wrong)."""
    from harness.record import plugins

    plugins.load()
    tasks.get_task(task)
    algos.get(algo)
    send.send(_STARTED)
    try:
        if label in conformance.CHECKS:
            answer = dict(conformance.run_checks_named(algo, tasks.get_task(task), budget, [label]))[label]
        else:
            answer = check_extension(algo, task, *extension_cases(budget)[label])
    except BaseException as e:  # noqa: BLE001 - a crash, sys.exit included, is a failed check said in one line
        answer = f"raised {one_line(e)}"
    send.send(answer)
    send.close()
