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
from harness import executor, tasks
from harness.grid import build_grid
from harness.plan import Action, Plan


def _grid(algo: str, task: str, budget: int, every: int) -> list:
    overrides = {algo: {k: [v] for k, v in algos.preset(algo, "tiny").items()}}
    return build_grid([algo], [task], [0], budget, overrides, every, 2, preset="tiny")


def check_extension(algo: str, task: str, budget: int) -> str | None:
    """None if a run of `budget` samples extended to 2 x `budget` has the eval.csv (but for wall
    times) of a run straight to 2 x `budget`, or, for an algorithm that does not declare it,
    if the plan refuses to extend; else what was wrong."""
    every = max(budget // 2, 1)
    cls, settings = _grid(algo, task, 2 * budget, every)[0].settings()
    declared = cls.learns_regardless_of_budget(settings)
    with tempfile.TemporaryDirectory(prefix="harness-check-") as tmp:
        extended, straight = Path(tmp) / "extended", Path(tmp) / "straight"
        quiet = dict(backend="serial")
        first = executor.run_grid(_grid(algo, task, budget, every), extended, echo=lambda _: None, keep_checkpoint=True, **quiet)
        if first.failed:
            return f"the run of {budget} samples failed: {first.summaries}"
        longer = _grid(algo, task, 2 * budget, every)
        (entry,) = Plan.of(longer, extended).entries
        if not declared:
            return None if entry.action is Action.CONFLICT else f"an undeclared algorithm was planned to {entry.action}"
        if entry.action is not Action.EXTEND:
            return f"the finished run of {budget} samples was planned to {entry.action.name}, not extended"
        run_dir = extended / longer[0].run_name
        before = (run_dir / "eval.csv").read_bytes()
        for out in (extended, straight):
            outcome = executor.run_grid(longer, out, echo=lambda _: None, **quiet)
            if outcome.failed:
                return f"the run to {2 * budget} samples in {out.name} failed: {outcome.summaries}"
        # an extension continues the finished run: its rows stay as they were (wall times too)
        if not (run_dir / "eval.csv").read_bytes().startswith(before):
            return f"the extension did not continue the finished run: its first {budget} samples' rows changed"
        config = json.loads((run_dir / "config.json").read_text())
        if [e.get("budget") for e in config.get("extended_from", [])] != [budget]:
            return f"config.json does not say what the run was extended from: {config.get('extended_from')!r}"
        a, b = (pd.read_csv(out / longer[0].run_name / "eval.csv").drop(columns="wall_time") for out in (extended, straight))
        if not a.equals(b):
            return (
                f"extended from {budget} to {2 * budget} samples, eval.csv differs from a run straight to "
                f"{2 * budget}: returns {a['return_mean'].tolist()} against {b['return_mean'].tolist()}"
            )
    return None


def run_checks(algo: str, task: str, budget: int | None) -> list[tuple[str, str | None]]:
    """Every check on algorithm `algo` on `task`: [(check, None if it passed else what was wrong)]."""
    budget = budget or conformance.default_budget(algo)
    outcome = conformance.run_checks(algo, tasks.get_task(task), budget)
    try:
        outcome.append(
            ("a finished run extended to a larger budget equals a run straight to it", check_extension(algo, task, budget))
        )
    except Exception as e:  # noqa: BLE001 - a crash is a failed check too, said in one line
        outcome.append(("a finished run extended to a larger budget equals a run straight to it", f"raised {one_line(e)}"))
    return outcome
