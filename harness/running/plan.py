"""A request and its plan: what the user asked for, and what each of its runs needs done.

Every front door (`harness run`, `harness figure`, `harness.api.run`) turns what the user typed
into one checked `Request`: algorithms, tasks, seeds, budget, evaluation protocol, device, torch
threads, the user's settings and a preset, merged here and only here (the user's value wins over
the preset's, the preset's over the default). `Plan.of` then reads each run's state once and gives
each run one `Action`; the plan owns the cost estimate and the dry-run lines, and the executor
executes it without planning again.
"""

from __future__ import annotations

import dataclasses
import enum
import os
from pathlib import Path
from typing import Any, Callable, Iterable

import algos
from harness import tasks
from harness.record import results
from harness.record.identity import RunSpec
from harness.running import checkpoints
from harness.running.grid import MAX_SEED, GridError, build_grid, parse_count, parse_overrides
from harness.running.growth import growth

DEFAULT_BUDGET = 1_000_000
DEFAULT_EVAL_EVERY = 10_000
DEFAULT_EVAL_EPISODES = 10
DEFAULT_SEEDS = 1


def default_eval_every(budget: int) -> int:
    """A grid's evaluation interval when none is given: DEFAULT_EVAL_EVERY, or a tenth of a budget
    smaller than that (ten evaluations, where one interval would not fit)."""
    return DEFAULT_EVAL_EVERY if budget >= DEFAULT_EVAL_EVERY else max(budget // 10, 1)


def count_text(n: int) -> str:
    """A sample count as the options take it: 1000000 -> '1M', 10000 -> '10k'."""
    for suffix, unit in (("M", 1_000_000), ("k", 1_000)):
        if n >= unit and n % unit == 0:
            return f"{n // unit}{suffix}"
    return str(n)


def names(value: str | Iterable[str] | None) -> list[str]:
    """'a,b' or ['a', 'b'] -> ['a', 'b'] (empty items dropped)."""
    if value is None:
        return []
    items = value.split(",") if isinstance(value, str) else [str(v) for v in value]
    return [x.strip() for x in items if x.strip()]


def _unique(values: list, what: str, notes: list[str]) -> list:
    """Each value once: a grid point given twice is one run, not two runs racing for one directory."""
    unique = list(dict.fromkeys(values))
    if len(unique) < len(values):
        notes.append(f"{what}: a value given twice is run once ({', '.join(map(str, unique))})")
    return unique


def seed_values(seeds: int | str | None, seed_list: str | Iterable[int] | None) -> list[int]:
    """Seeds 0..N-1 for a count N, or an explicit list (`--seed-list 0,3,7`)."""
    if seed_list is not None and not (isinstance(seed_list, str) and not seed_list.strip()):
        try:
            values = [int(s) for s in names(seed_list)] if isinstance(seed_list, str) else [int(s) for s in seed_list]
        except (TypeError, ValueError):
            raise GridError(f"--seed-list {seed_list!r} must be comma-separated integers, e.g. 0,3,7") from None
        if not values or any(v < 0 for v in values):
            raise GridError(f"--seed-list {seed_list!r} must hold non-negative integers")
        return values
    try:
        n = int(str(1 if seeds is None else seeds).strip())
    except ValueError:
        raise GridError(f"--seeds {seeds!r} must be a positive integer (seeds 0..N-1)") from None
    if n <= 0:
        raise GridError(f"--seeds must be positive, got {n}")
    if n > MAX_SEED + 1:
        raise GridError(f"--seeds {n} is too many; seeds are 0..{MAX_SEED}")
    return list(range(n))


def _count(value: int | str, what: str) -> int:
    """A sample count given as a number or as text (`parse_count`), within the same bounds."""
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise GridError(f"{what} {value!r} is not a whole number (accepted: 4000, '200k', '1M', '1e5')")
    return parse_count(str(value), what)


def _check_device(device: str) -> None:
    if device not in ("cpu", "cuda") and not device.startswith("cuda:"):
        raise GridError(f"--device {device!r} is not valid; accepted: cpu, cuda, cuda:N")
    if device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise GridError(f"--device {device}: no CUDA device is available here; use --device cpu")


@dataclasses.dataclass(frozen=True)
class Request:
    """A checked request: every run of the grid follows from it (`specs`)."""

    algos: tuple[str, ...]
    tasks: tuple[str, ...]
    seeds: tuple[int, ...]
    budget: int
    eval_every: int
    eval_episodes: int
    # algorithm -> setting -> the values swept (the user's and the preset's, merged)
    overrides: dict[str, dict[str, list[Any]]]
    # algorithm -> the settings the user named (they, not the preset's, appear in run names)
    named: dict[str, set[str]]
    preset: str | None = None
    device: str = "cpu"
    threads: int = 1
    notes: tuple[str, ...] = ()  # what was folded (a value given twice), for the user to hear

    @classmethod
    def make(
        cls,
        algos_given: str | Iterable[str],
        tasks_given: str | Iterable[str] | None = None,
        seeds: int | str | None = 1,
        seed_list: str | Iterable[int] | None = None,
        steps: int | str | None = None,
        eval_every: int | str | None = None,
        eval_episodes: int | None = None,
        sets: Iterable[str] = (),
        settings: dict[str, dict[str, Any]] | None = None,
        preset: str | None = None,
        device: str = "cpu",
        threads: int = 1,
        default_budget: int = DEFAULT_BUDGET,
        default_eval_every: Callable[[int], int] = default_eval_every,
        default_eval_episodes: int = DEFAULT_EVAL_EPISODES,
        budget_flag: str = "--steps",
    ) -> "Request":
        """A request from what the user gave; None (or nothing) means "not given": the preset's
        value where it has one, else the default. `sets` are `--set ALGO.FIELD=V[,V...]` strings,
        `settings` the same as data ({"slbo": {"multi_step": [1, 2]}}: a list sweeps). Raises
        GridError (one line) for anything the CLI refuses; `budget_flag` names the budget in it
        (`harness figure` calls it --budget)."""
        notes: list[str] = []
        algo_names = _unique(names(algos_given), "--algos", notes)
        task_names = _unique(names(tasks.PAPER_TASKS if tasks_given is None else tasks_given), "--envs", notes)
        if not algo_names:
            raise GridError("--algos is empty; valid: " + ", ".join(algos.names()))
        if not task_names:
            raise GridError("--envs is empty; valid: " + ", ".join(tasks.names()))
        if preset is not None and preset not in algos.PRESETS:
            raise GridError(f"unknown preset {preset!r}; valid: {', '.join(algos.PRESETS)}")
        if isinstance(threads, bool) or not isinstance(threads, int) or threads <= 0:
            raise GridError(f"--threads must be positive, got {threads!r}")
        _check_device(device)
        budget, every, episodes = _protocol(
            steps, eval_every, eval_episodes, preset, default_budget, default_eval_every, default_eval_episodes, budget_flag
        )
        overrides, named = _settings(algo_names, sets, settings, preset, notes)
        seed_list_values = _unique(seed_values(seeds, seed_list), "--seed-list", notes)
        seeds_, notes_ = tuple(seed_list_values), tuple(notes)
        request = cls(
            tuple(algo_names),
            tuple(task_names),
            seeds_,
            budget,
            every,
            episodes,
            overrides,
            named,
            preset,
            device,
            threads,
            notes_,
        )
        request.specs()  # every check of the grid, now
        return request

    def specs(self) -> list[RunSpec]:
        return build_grid(
            list(self.algos),
            list(self.tasks),
            list(self.seeds),
            self.budget,
            self.overrides,
            self.eval_every,
            self.eval_episodes,
            self.device,
            self.threads,
            preset=self.preset,
            named=self.named,
        )


def _protocol(
    steps, eval_every, eval_episodes, preset, default_budget, default_eval_every, default_eval_episodes, budget_flag
) -> tuple[int, int, int]:
    """(budget, evaluation interval, episodes): what the user gave, else the preset's, else the default."""
    own = algos.preset_run(preset) if preset is not None else {}
    budget = _count(steps if steps is not None else own.get("steps", default_budget), budget_flag)
    if budget <= 0:
        raise GridError(f"{budget_flag} must be positive, got {budget}")
    every_given = eval_every if eval_every is not None else own.get("eval_every")
    every = _count(every_given, "--eval-every") if every_given is not None else default_eval_every(budget)
    episodes = eval_episodes if eval_episodes is not None else own.get("eval_episodes", default_eval_episodes)
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes <= 0:
        raise GridError(f"--eval-episodes must be positive, got {episodes!r}")
    return budget, every, episodes


def _settings(
    algo_names: list[str], sets: Iterable[str], settings: dict[str, dict[str, Any]] | None, preset: str | None, notes: list[str]
) -> tuple[dict[str, dict[str, list[Any]]], dict[str, set[str]]]:
    """(every algorithm's swept settings, the settings the user named): the user's `--set` strings
    or `settings` data first, then the preset's where the user set nothing."""
    overrides = parse_overrides(tuple(sets), algo_names, notes) if sets else {}
    for a, fields in (settings or {}).items():
        if a not in algo_names:
            raise GridError(f"settings for {a}, which is not among the algorithms {', '.join(algo_names)}")
        for k, v in fields.items():
            overrides.setdefault(a, {})[k] = list(v) if isinstance(v, list) else [v]
    named = {a: set(fields) for a, fields in overrides.items()}
    if preset is not None:
        for a in algo_names:
            if a in algos.names():
                for key, value in algos.preset(a, preset).items():
                    overrides.setdefault(a, {}).setdefault(key, [value])
    return overrides, named


class Action(enum.Enum):
    """What a run of the plan needs; the value is how the dry run says it."""

    RUN = "run"
    RESUME = "resume"
    SET_ASIDE = "run (unfinished one, other settings: kept aside)"
    EXTEND = "extend"  # a finished run of a smaller budget, from its kept checkpoint
    SKIP = "skip (finished)"
    REUSE = "reuse"
    CONFLICT = "CONFLICT (finished with other settings)"


@dataclasses.dataclass(frozen=True)
class Entry:
    """One run of a plan: its spec, where it lives, and what it needs."""

    spec: RunSpec
    out: Path
    action: Action
    done: int = 0  # samples a resumed run has behind it (its checkpoint's)
    source: Path | None = None  # where a reused run lies
    problem: str | None = None  # a finished run's damage, or an unusable status.json that is set aside
    recorded: str = ""  # the result hash recorded there (a conflicting, set-aside or extended run's)
    why: str = ""  # why a conflicting finished run cannot grow to this run

    def to_dict(self) -> dict[str, Any]:
        """Plain data for a worker process (`Entry.from_dict` gives it back)."""
        return {
            "spec": self.spec.to_dict(),
            "out": str(self.out),
            "action": self.action.name,
            "done": self.done,
            "source": None if self.source is None else str(self.source),
            "problem": self.problem,
            "recorded": self.recorded,
            "why": self.why,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Entry":
        return cls(
            RunSpec.from_dict(d["spec"]),
            Path(d["out"]),
            Action[d["action"]],
            d["done"],
            None if d["source"] is None else Path(d["source"]),
            d["problem"],
            d["recorded"],
            d["why"],
        )

    @property
    def run_dir(self) -> Path:
        return self.out / self.spec.run_name

    @property
    def name(self) -> str:
        return self.spec.run_name

    def line(self) -> str:
        """The dry run's line for this run."""
        if self.action is Action.RESUME:
            mark = f"resume ({self.done:,} of {self.spec.budget:,} done)"
        elif self.action is Action.EXTEND:
            mark = f"extend (finished at {self.done:,}, to {self.spec.budget:,})"
        elif self.action is Action.SET_ASIDE and self.problem:
            mark = "run (status.json unusable: kept aside)"
        elif self.action is Action.RUN and self.problem:
            mark = "run (checkpoint.pt unusable: kept aside)"
        else:
            mark = self.action.value
        why = f" ({self.why})" if self.action is Action.CONFLICT and self.why else ""
        if self.action is Action.RUN and self.problem:
            why = f" ({self.problem})"
        return f"{mark:<48} {self.source if self.action is Action.REUSE else self.run_dir}{why}"


# Seconds per real sample of one run of a grid that fills the development machine (2 runs on its
# 2 cores), evaluation included, per (1 + obs_dim / 100) of the task: for the cost estimates
# `harness run` and `harness figure` print before starting, and for scheduling the longest runs
# first. From the eval.csv wall times of the curated 100k and 1M runs (results/curated/):
# SLBO 101-115 s a stage of 10k on halfcheetah and walker2d (obs 24), 130-160 s on humanoid (39)
# and ant (44); SAC (sac-v1) 1.1-1.3e-2 s a sample on walker2d, 1.4-1.8e-2 on humanoid and ant;
# TRPO 2e-4 on walker2d, 3-5e-4 on humanoid and ant. Alone on an idle core, runs take 0.7-0.8x
# this (benchmarks/, docs/speed.md). MB-TRPO ≈ 2,000 model steps + 200 TRPO updates a stage.
# Those runs used the PyTorch kernels; the compiled ones (algos/common/compiled.py) take an SLBO
# stage to 0.68x, measured side by side (benchmarks/bench_slbo.py), and MB-TRPO's to about 0.77x
# (its model fit, which they do not change, is a larger share): the SLBO-family figures below are
# the runs' times scaled by those ratios.
SECONDS_PER_SAMPLE = {
    "random": 1e-4,
    "trpo": 2e-4,
    "sac": 8e-3,
    "sac-v1": 1e-2,
    "slbo": 6.1e-3,
    "slbo-mse": 6.1e-3,
    "mb-trpo": 2.7e-3,
}


# Seconds per real sample measured on whole runs of the full budget (default settings, evaluation
# every 10k, or 80k at 8M), where the model above is off by more than 20%: TRPO's time is mostly
# the task's own physics, which the observation size does not tell (swimmer steps 5x slower than
# halfcheetah). From finished runs' wall times in status.json: TRPO to 1M, seed 0 of the full
# Figure 1 on the 2-core machine with 2-4 runs beside it (swimmer 454 s, halfcheetah 113, ant 191,
# walker2d 95, humanoid 138), rounded up where its runs to 8M took longer (ant 1361 s for 8M;
# walker2d 1085-1606 s in results/curated/trpo8m; its halfcheetah runs took 353-1308 s). SLBO to
# 1M on halfcheetah and walker2d (headline1m: 6.0-10.0e-3 s over 3 seeds) is within 20% of the
# model and not listed.
MEASURED_SECONDS_PER_SAMPLE = {
    ("trpo", "swimmer"): 4.5e-4,
    ("trpo", "halfcheetah"): 1.1e-4,
    ("trpo", "ant"): 1.8e-4,
    ("trpo", "walker2d"): 1.4e-4,
    ("trpo", "humanoid"): 1.4e-4,
}


def spec_seconds(spec: RunSpec, samples: int | None = None) -> float:
    """Estimated seconds for `samples` of the run (default: its budget): the measured speed of its
    algorithm on its task where one is listed, else the algorithm's per-sample time scaled by the
    task's observation size. An algorithm not in the table (a plugin): 1 ms a sample; a task not
    registered: no observation-size scaling."""
    per_sample = MEASURED_SECONDS_PER_SAMPLE.get((spec.algo, spec.task))
    if per_sample is None:
        per_sample = SECONDS_PER_SAMPLE.get(spec.algo, 1e-3)
        try:
            per_sample *= 1 + tasks.get_task(spec.task).obs_dim / 100
        except KeyError:
            pass
    return (spec.budget if samples is None else samples) * per_sample


def estimate_seconds(specs: list[RunSpec], done: dict[str, int] | None = None) -> float:
    """Core-seconds the runs need at the measured speeds; `done` (run name -> samples) is what
    interrupted runs have behind them and resume from."""
    done = done or {}
    return sum(spec_seconds(s, max(s.budget - done.get(s.run_name, 0), 0)) for s in specs)


@dataclasses.dataclass(frozen=True)
class Estimate:
    core_hours: float
    hours: float  # wall hours on `parallel` runs at once, never less than the longest run
    parallel: int


def decide(spec: RunSpec, out: Path, reuse: dict[str, Path] | None = None) -> Entry:
    """The one action a run needs, from its directory's state read once: the plan's, and the
    worker's again under the run's lock (`harness.running.runner.execute_run`). `reuse`: result hash ->
    a finished run elsewhere (`harness figure --from`), used where it lies."""
    out = Path(out)
    if reuse and spec.result_hash() in reuse:
        return Entry(spec, out, Action.REUSE, source=reuse[spec.result_hash()])
    run_dir = out / spec.run_name
    status, unusable = results.load_status(run_dir)
    mine = spec.result_hash()
    if unusable:  # of unknown state: its files are kept aside and the run starts over
        return Entry(spec, out, Action.SET_ASIDE, problem=f"status.json was unusable ({unusable})")
    if status and status.get("state") == results.State.FINISHED:
        recorded = str(status.get("hash") or "")
        if recorded == mine:
            return Entry(spec, out, Action.SKIP, problem=results.finished_damage(run_dir, status))
        if not recorded:
            return Entry(spec, out, Action.CONFLICT, problem=results.finished_damage(run_dir, status))
        grown = growth(spec, run_dir, status)
        if grown:
            return Entry(spec, out, Action.EXTEND, done=grown.budget, recorded=grown.hash)
        return Entry(spec, out, Action.CONFLICT, recorded=recorded, why=grown.why)
    if status and status.get("hash") not in (None, mine):
        return Entry(spec, out, Action.SET_ASIDE, recorded=str(status.get("hash")), done=0)
    done = 0
    if status and status.get("hash") == mine and os.path.lexists(run_dir / results.CHECKPOINT):
        unusable = checkpoints.problem(run_dir, mine)
        if unusable:  # the worker keeps it aside and starts over, in these words
            return Entry(spec, out, Action.RUN, problem=checkpoints.told(run_dir, unusable, finished=False))
        done = max(status.get("checkpoint_steps") or 0, 0)
    return Entry(spec, out, Action.RESUME if done else Action.RUN, done=done)


@dataclasses.dataclass(frozen=True)
class Plan:
    """Every run of a request (or a figure's curves and dotted line) with its action."""

    entries: tuple[Entry, ...]

    @classmethod
    def of(cls, specs: Iterable[RunSpec], out: Path, reuse: dict[str, Path] | None = None) -> "Plan":
        """Each run's action in `out`; `reuse` (result hash -> run directory elsewhere, e.g. from
        `harness figure --from`) names finished runs that are used where they lie."""
        return cls(tuple(decide(s, Path(out), reuse) for s in specs))

    def __add__(self, other: "Plan") -> "Plan":
        return Plan(self.entries + other.entries)

    def having(self, *actions: Action) -> list[Entry]:
        return [e for e in self.entries if e.action in actions]

    def to_run(self, force: bool = False) -> list[Entry]:
        """The runs a worker executes: new, resumed, set aside, extended, and (with force) conflicting."""
        return self.having(Action.RUN, Action.RESUME, Action.SET_ASIDE, Action.EXTEND, *((Action.CONFLICT,) if force else ()))

    @property
    def finished(self) -> list[Entry]:
        return self.having(Action.SKIP)

    @property
    def conflicts(self) -> list[Entry]:
        return self.having(Action.CONFLICT)

    @property
    def reused(self) -> list[Entry]:
        return self.having(Action.REUSE)

    def estimate(self, workers: int, cores: int | None = None, force: bool = False) -> Estimate | None:
        """Core-hours of the runs to run, and wall hours on `workers` at once (and no more than
        `cores`, where the runs share one machine's cores): the runs taken longest first, each by
        the first worker free (as the executors start them), so three runs on two workers take two
        rounds. None when nothing is to run."""
        todo = self.to_run(force)
        if not todo:
            return None
        seconds = sorted((spec_seconds(e.spec, max(e.spec.budget - e.done, 0)) for e in todo), reverse=True)
        parallel = max(min(workers, len(todo), cores or workers), 1)
        free_at = [0.0] * parallel
        for s in seconds:
            free_at[free_at.index(min(free_at))] += s
        return Estimate(sum(seconds) / 3600, max(free_at) / 3600, parallel)

    def lines(self) -> list[str]:
        """The dry run: reused runs first (where they lie), then every other run in order."""
        return [e.line() for e in self.reused] + [e.line() for e in self.entries if e.action is not Action.REUSE]

    def summary(self) -> str:
        return (
            f"{len(self.entries)} runs: {len(self.to_run())} to run, {len(self.finished)} finished, "
            f"{len(self.conflicts)} conflicting"
        )

    def conflict_message(self, force_offered: bool = True) -> str | None:
        """Why the plan cannot run as it stands (finished runs of other settings), or None."""
        if not self.conflicts:
            return None
        first = self.conflicts[0]
        if first.problem:  # a damaged finished run: said as `harness status` says it
            return f"finished run {first.name}: {first.problem}"
        why = f": {first.why}" if first.why else ""
        return (
            f"{len(self.conflicts)} finished run(s) in {first.out} were made with other settings or an older "
            f"settings schema (e.g. {first.name}{why}); use another --out"
            + (", or --force to replace them (the old runs are kept aside)" if force_offered else "")
        )

    def admission(self, how, yes: bool, ask_above_hours: float = 1.0, what: str = "", force_offered: bool = True) -> "Admission":
        """What every front door says and asks before executing the plan with `how` (an
        `harness.running.executor.Execution`): the cost line, the dry run's lines, and either a refusal
        (conflicts without --force) or whether to ask (a grid estimated above `ask_above_hours`
        without `yes`)."""
        cores = how.local_cores()
        est = self.estimate(how.workers, cores, how.force)
        cost = (
            None
            if est is None or est.core_hours < 0.05
            else f"{what}{len(self.to_run(how.force))} run(s) to run: estimated {est.core_hours:.1f} core-hours at the "
            f"measured speeds, about {est.hours:.1f} h on {est.parallel} worker(s)"
        )
        refusal = self.conflict_message(force_offered) if self.conflicts and not how.force else None
        ask = refusal is None and est is not None and est.hours > ask_above_hours and not yes
        todo = len(self.to_run(how.force))
        at_once = (
            f"as many runs at once as the cluster at {how.address} has workers (the estimate above assumes "
            f"{how.workers} worker(s))"
            if how.address
            else f"{1 if how.backend == 'serial' else min(how.workers, todo)} worker(s)"
            if todo
            else "no run to start"
        )
        lines = [*self.lines(), self.summary(), f"executor: {how.backend}, {at_once}; nothing was run or written"]
        return Admission(cost, lines, refusal, ask, None if est is None else est.hours)


@dataclasses.dataclass(frozen=True)
class Admission:
    """A plan's admission at a front door: its cost line (None for a grid of minutes), its dry-run
    lines, the refusal that stops it (one line), whether to ask before starting it, its wall hours."""

    cost: str | None
    dry_run: list[str]
    refusal: str | None
    ask: bool
    hours: float | None

    def not_started(self, how_to_start: str) -> str:
        """The line of a grid not started because nobody said yes."""
        return f"not started: the grid is estimated at {self.hours:.1f} h ({how_to_start})"


def machine_cores() -> int:
    return os.cpu_count() or 1


# How a setting that differs is given on the command line, for the line that names runs nearly reused.
_FLAGS = {
    "eval_every": "--eval-every",
    "eval_episodes": "--eval-episodes",
    "budget": "--budget",
    "threads": "--threads",
    "device": "--device",
}


@dataclasses.dataclass(frozen=True)
class Reusable:
    """The finished, intact runs of today's code below some directories (`harness figure --from`):
    by result hash, and with each one's key (without the seed) for saying how it differs."""

    by_hash: dict[str, Path]
    keys: dict[str, tuple[tuple[str, str], ...]]

    @classmethod
    def below(cls, dirs: Iterable[Path]) -> "Reusable":
        """The first run found of each hash, in the order given."""
        from harness.record import identity

        by_hash: dict[str, Path] = {}
        keys: dict[str, tuple[tuple[str, str], ...]] = {}
        for d in dirs:
            for run_dir in results.find_runs(Path(d)):
                if ".replaced-" in run_dir.name:
                    continue
                status, problem = results.load_status(run_dir)
                if (
                    problem
                    or not status
                    or status.get("state") != results.State.FINISHED
                    or results.eval_problem(run_dir, status)
                ):
                    continue
                ident = identity.judge(run_dir)
                if ident.kind == "current" and status.get("hash") == ident.hash and ident.hash not in by_hash:
                    by_hash[ident.hash] = run_dir
                    keys[ident.hash] = ident.key
        return cls(by_hash, keys)

    def near_misses(self, *groups: tuple[Iterable[RunSpec], int]) -> list[str]:
        """One line per way in which runs here differ from wanted runs (not found here) in one
        setting only, the evaluation protocol counting as one: how many, the setting's value there
        and here, and the flag that would reuse them. `groups`: (wanted runs, the factor by which
        their evaluation interval is the flag's: a figure's dotted line evaluates 8x as rarely)."""
        from harness.record.identity import seedless_key

        found = set(self.keys.values())
        said: dict[str, list] = {}  # the flags (or what differs) -> [runs, what differs]
        for specs, scale in groups:
            for spec in (s for s in specs if s.result_hash() not in self.by_hash):
                mine = dict(seedless_key(spec))
                for key in found:
                    theirs = dict(key)
                    if (theirs.get("algo"), theirs.get("task")) != (mine.get("algo"), mine.get("task")):
                        continue  # another algorithm's or task's run is no near miss, whatever else agrees
                    differ = sorted(
                        k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k) and k != "total_samples"
                    )  # follows the budget
                    if differ and (len(differ) == 1 or set(differ) <= {"eval_every", "eval_episodes"}):
                        what = ", ".join(f"{k} {theirs.get(k, 'unset')} there ({mine.get(k, 'unset')} wanted)" for k in differ)
                        flags = " ".join(
                            f"{_FLAGS[k]} {_flag_value(k, theirs.get(k), scale)}" for k in differ if k in _FLAGS and k in theirs
                        )
                        said.setdefault(flags or what, [0, what])[0] += 1
                        break
        return [
            f"{n} wanted run(s) exist but with {what}" + (f": add {flags} to use them" if flags else "")
            for flags, (n, what) in said.items()
        ]


def _flag_value(setting: str, value: str | None, scale: int) -> str:
    """The flag's value that gives a run's recorded `value` of the setting."""
    if setting == "eval_every" and value is not None and scale != 1:
        return str(int(value) // scale)
    return str(value)
