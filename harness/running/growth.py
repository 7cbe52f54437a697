"""Whether a finished run grows to a larger budget: the same run but its budget, on its evaluation
grid, with its whole checkpoint kept and usable."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import algos
from harness import tasks
from harness.record import results
from harness.record.identity import RunSpec, misplaced
from harness.running import checkpoints


@dataclasses.dataclass(frozen=True)
class Growth:
    """Whether a finished run in a directory can be extended to a spec's larger budget: `budget`
    and `hash` of the finished run when it can; else `why` it cannot, said as what differs and
    the flag that fixes it."""

    budget: int = 0
    hash: str = ""
    why: str = ""

    def __bool__(self) -> bool:
        return not self.why


def growth(spec: RunSpec, run_dir: Path, status: dict[str, Any] | None = None) -> Growth:
    """Whether `spec` continues the finished run in `run_dir` (see `Growth`).

    A finished run is extended to a larger budget, rather than being a run of other settings,
    when it is today's run of the same settings but a smaller budget, its whole final checkpoint
    was kept, its budget lies on its evaluation grid (a multiple of the interval: else it holds
    an evaluation, at its last sample, that a run straight to the larger budget never makes), and
    its algorithm learns the same whatever the budget (`Algorithm.learns_regardless_of_budget`):
    then its first samples are those of a run straight to the larger budget, and the extension
    computes what that run would. `status`: the run's status.json as the caller read it."""
    try:
        status = results.read_status(run_dir) if status is None else status
        config = json.loads(results.read_bytes(run_dir / results.CONFIG).decode("utf-8"))
        old = RunSpec.from_dict(config["spec"])
        if old.run_name != spec.run_name:
            return Growth(why=misplaced(run_dir, old) or f"its {results.CONFIG} is of {old.run_name}")
        if old.algo not in algos.names() or old.task not in tasks.names():
            return Growth(why=f"{old.algo} on {old.task} is not registered here (a plugin not loaded?)")
        recorded = old.result_hash()
        if config.get("hash") != recorded or status.get("hash") != recorded or status.get("steps") != old.budget:
            return Growth(why="its config.json and status.json disagree (made by older code, or edited)")
        cls, settings = spec.settings()
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return Growth(why="its config.json is unreadable")
    differ = _differences(old, spec)
    if differ:
        return Growth(why=differ)
    if old.budget > spec.budget:
        return Growth(why=f"it has a larger budget ({old.budget:,} samples; {spec.budget:,} asked)")
    if old.budget % old.eval_every:
        return Growth(
            why=f"its budget {old.budget:,} is not a multiple of its evaluation interval {old.eval_every:,}, so it "
            "holds an evaluation a straight run never makes; it cannot grow (run the larger budget in another --out)"
        )
    if not cls.learns_regardless_of_budget(settings):
        return Growth(why=f"{spec.algo} with these settings learns differently under another budget; it cannot grow")
    if not (run_dir / results.CHECKPOINT).exists():
        return Growth(
            why=f"it finished at {old.budget:,} samples without its whole checkpoint, which growing it to "
            f"{spec.budget:,} needs (kept by default; it was dropped, by --drop-checkpoint or `harness prune`; "
            "run the larger budget in another --out)"
        )
    unusable = checkpoints.problem(run_dir, recorded)
    if unusable:
        return Growth(why=checkpoints.told(run_dir, unusable, finished=True))
    return Growth(old.budget, recorded)


def _differences(old: RunSpec, new: RunSpec) -> str:
    """What differs between a finished run's spec and a wanted one but the budget, as settings and
    the flags that give the finished run's values; '' when nothing does."""
    flags = {"eval_every": "--eval-every", "eval_episodes": "--eval-episodes", "device": "--device", "threads": "--threads"}
    said = []
    for name, flag in flags.items():
        if getattr(old, name) != getattr(new, name):
            said.append(f"{name} {getattr(old, name)} there ({getattr(new, name)} asked: {flag} {getattr(old, name)} grows it)")
    if old.overrides != new.overrides:
        said.append(f"settings {old.variant or '(defaults)'!r} there ({new.variant or '(defaults)'!r} asked)")
    return "; ".join(said)
