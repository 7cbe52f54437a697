"""A grid of runs: what the user asked for, checked and expanded into run specifications.

A run is a pure function of (algorithm, its settings, task, seed, budget, evaluation protocol).
`RunSpec` holds exactly that as plain data (it is what a worker process receives), names the
run's directory by its grid coordinates, and hashes what determines the result.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import re
import types
import typing
from pathlib import Path
from typing import Any

import algos
from harness import tasks


class GridError(ValueError):
    """Bad user input; the CLI prints it as one line and exits with code 2."""


MAX_SEED = 2**32 - 1


_SUFFIXES = {"k": 1_000, "m": 1_000_000, "g": 1_000_000_000}


def parse_count(text: str, what: str = "value") -> int:
    """'1M' -> 1_000_000, '200k' -> 200_000, '1e5' -> 100_000, '4000' -> 4000."""
    s = str(text).strip().lower().replace("_", "")
    try:
        if s and s[-1] in _SUFFIXES:
            value = float(s[:-1]) * _SUFFIXES[s[-1]]
        else:
            value = float(s)
    except ValueError:
        raise GridError(f"{what} {text!r} is not a number (accepted: 4000, 200k, 1M, 1e5)") from None
    if not math.isfinite(value):
        raise GridError(f"{what} {text!r} is not a finite number (accepted: 4000, 200k, 1M, 1e5)")
    if value != int(value):
        raise GridError(f"{what} {text!r} is not a whole number")
    return int(value)


# The version of what settings mean. Bump it when a change makes results made before it
# incomparable with the same settings (a default that changes what is computed, a task's physics);
# adding a setting whose default keeps the old behaviour needs no bump. Runs made before the
# version existed hash their full settings without it, so they never match a current request:
# `harness run` reports them as finished with other settings (`--force` sets them aside).
#   2: the reference's SLBO details and rllab's torques, the paper's SAC policy and update order
#      (the commits are in CHANGELOG.md); the hash covers only non-default settings.
SETTINGS_SCHEMA = 2


@dataclasses.dataclass(frozen=True)
class RunSpec:
    algo: str
    task: str
    seed: int
    budget: int  # real environment samples
    overrides: tuple[tuple[str, Any], ...]  # settings fields changed from the registry's defaults
    eval_every: int
    eval_episodes: int
    device: str = "cpu"
    threads: int = 1
    # The short name of the overrides in the run's directory and labels: the preset's name and the
    # settings the user set (`demo,multi_step=2`); "" means all overrides (`variant`). Not part of
    # the result: config.json keeps every setting.
    tag: str = ""

    @property
    def variant(self) -> str:
        """The overrides as 'field=value,...' ('' for the registry's defaults)."""
        return ",".join(f"{k}={_format(v)}" for k, v in self.overrides)

    @property
    def short_variant(self) -> str:
        """What names this run's settings in its directory and in labels: the tag, else `variant`."""
        return self.tag or self.variant

    @property
    def run_name(self) -> str:
        """Directory of this run below the output folder: task/algo[@short_variant]/seed<N>."""
        algo = self.algo + (f"@{_safe(self.short_variant)}" if self.short_variant else "")
        return f"{self.task}/{algo}/seed{self.seed}"

    def settings(self):
        cls, defaults = algos.get(self.algo)
        values = dict(self.overrides)
        # Settings that depend on the budget (e.g. when the entropy bonus switches off) follow it
        # unless set explicitly.
        if "total_samples" in {f.name for f in dataclasses.fields(defaults)} and "total_samples" not in values:
            values["total_samples"] = self.budget
        return cls, dataclasses.replace(defaults, **values)

    def result_key(self) -> dict[str, Any]:
        """What determines the result: the settings that differ from the algorithm class's
        defaults, the settings schema's version (so that a new setting with a default leaves every
        finished run's key alone), the task's version and the algorithm's code version on it once
        they have been raised, and the torch threads when they are not 1. Threads change the order
        of floating-point sums in torch's kernels, so the returns (4th digit after 1,000 TRPO
        steps, 1 against 64 threads). 1, the default, stays out of the key, so every run made with
        one thread keeps its hash; one made with more before threads entered the key now reads as
        made with other settings."""
        cls, settings = self.settings()
        defaults = dataclasses.asdict(cls.Settings())
        changed = {k: v for k, v in dataclasses.asdict(settings).items() if k not in defaults or defaults[k] != v}
        key = {
            "algo": self.algo, "task": self.task, "seed": self.seed, "budget": self.budget,
            "settings": changed, "schema": SETTINGS_SCHEMA, "eval_every": self.eval_every,
            "eval_episodes": self.eval_episodes, "device": self.device,
        }
        version = tasks.get_task(self.task).version
        if version != 1:  # a task changed since its first version: only its runs are affected
            key["task_version"] = version
        algo_version = cls.result_version(self.task)
        if algo_version != 1:  # the algorithm's code changed what it computes on this task
            key["algo_version"] = algo_version
        if self.threads != 1:
            key["threads"] = self.threads
        return key

    def result_hash(self) -> str:
        blob = json.dumps(self.result_key(), sort_keys=True, default=str)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["overrides"] = [list(kv) for kv in self.overrides]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "RunSpec":
        return cls(**{**d, "overrides": tuple((k, _freeze(v)) for k, v in d["overrides"])})


def _freeze(v: Any) -> Any:
    return tuple(_freeze(x) for x in v) if isinstance(v, (list, tuple)) else v


def _format(v: Any) -> str:
    if isinstance(v, (list, tuple)):
        return "[" + "-".join(_format(x) for x in v) + "]"
    return str(v)


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=,\[\]+-]", "_", text)


# --- settings overrides -----------------------------------------------------------------------


def _split_values(text: str) -> list[str]:
    """Split a sweep on commas outside brackets: '1,2,4' -> 3 values, '[32,32],[64,64]' -> 2."""
    out, depth, cur = [], 0, ""
    for ch in text:
        depth += ch == "["
        depth -= ch == "]"
        if ch == "," and depth == 0:
            out.append(cur)
            cur = ""
        else:
            cur += ch
    out.append(cur)
    return [v.strip() for v in out]


def _convert(text: str, hint: Any, where: str) -> Any:
    """A --set value as the settings field's type: bool, int (1M, 200k), float, str, list[...],
    or Optional[...] ('none')."""
    name = getattr(hint, "__name__", str(hint))
    invalid = GridError(f"{where}: {text!r} is not a valid {name}")
    origin = typing.get_origin(hint)
    if hint is bool:
        words = {"true": True, "1": True, "yes": True, "on": True, "false": False, "0": False, "no": False, "off": False}
        if text.lower() not in words:
            raise invalid
        return words[text.lower()]
    if hint is int:
        try:
            return parse_count(text, where)
        except GridError:
            raise invalid from None
    if hint is float:
        try:
            value = float(text)
        except ValueError:
            raise invalid from None
        if not math.isfinite(value):  # nan/inf settings only surface as NaN losses minutes later
            raise GridError(f"{where}: {text!r} is not a finite number")
        return value
    if origin in (list, tuple):
        (item,) = set(typing.get_args(hint)) or {str}
        inner = text.strip()
        if not (inner.startswith("[") and inner.endswith("]")):
            raise GridError(f"{where}: {text!r} is not a list; write it as [32,32]")
        values = tuple(_convert(x, item, where) for x in _split_values(inner[1:-1]) if x)
        # Every list-of-int setting is a list of layer sizes: a size below 1 fails only when the
        # network is built, in a worker, after the run folder was written.
        if item is int and any(v < 1 for v in values):
            raise GridError(f"{where}: {text!r} holds a size below 1; layer sizes are positive integers, e.g. [32,32]")
        return values
    if origin in (typing.Union, types.UnionType):
        if text.lower() == "none":
            return None
        return _convert(text, next(a for a in typing.get_args(hint) if a is not type(None)), where)
    return text


def parse_overrides(items: tuple[str, ...], algo_names: list[str],
                    notes: list[str] | None = None) -> dict[str, dict[str, list[Any]]]:
    """['slbo.multi_step=1,2'] -> {'slbo': {'multi_step': [1, 2]}}, checked against the settings.
    A value given twice (also as 2k and 2000) is swept once, with a line in `notes`."""
    out: dict[str, dict[str, list[Any]]] = {}
    for item in items:
        m = re.fullmatch(r"([A-Za-z0-9_-]+)\.([A-Za-z_][A-Za-z0-9_]*)=(.+)", item.strip())
        if not m:
            raise GridError(f"--set {item!r} is malformed; expected ALGO.FIELD=VALUE[,VALUE...]")
        algo, field_name, raw = m.groups()
        if algo not in algo_names:
            raise GridError(f"--set {item!r} names algorithm {algo!r}, which is not in --algos ({', '.join(algo_names)})")
        if algo not in algos.names():
            raise GridError(f"unknown algorithm {algo!r}; valid: {', '.join(algos.names())}")
        cls, defaults = algos.get(algo)
        hints = typing.get_type_hints(type(defaults))
        fields = [f.name for f in dataclasses.fields(defaults)]
        if field_name not in fields:
            raise GridError(f"--set {item!r}: {algo} has no setting {field_name!r}; valid: {', '.join(fields) or '(none)'}")
        values = [_convert(v, hints[field_name], f"--set {algo}.{field_name}") for v in _split_values(raw)]
        unique = list(dict.fromkeys(values))
        if len(unique) < len(values) and notes is not None:
            notes.append(f"--set {algo}.{field_name}: a value given twice is run once "
                         f"({', '.join(_format(v) for v in unique)})")
        out.setdefault(algo, {})[field_name] = unique
    return out


# --- the grid -----------------------------------------------------------------------------------


def build_grid(
    algo_names: list[str], task_names: list[str], seeds: list[int], budget: int,
    overrides: dict[str, dict[str, list[Any]]], eval_every: int, eval_episodes: int,
    device: str = "cpu", threads: int = 1, preset: str | None = None,
    named: dict[str, set[str]] | None = None,
) -> list[RunSpec]:
    """Check the request and expand it: algorithm × each override combination × task × seed.

    With a `preset`, run names show the preset's name and, of the overrides, only the fields in
    `named[algo]` (those the user set); without one every override is in the name."""
    for a in algo_names:
        if a not in algos.names():
            raise GridError(f"unknown algorithm {a!r}; valid: {', '.join(algos.names())}")
    for t in task_names:
        if t not in tasks.names():
            raise GridError(f"unknown task {t!r}; valid: {', '.join(tasks.names())}")
    if budget <= 0:
        raise GridError(f"--steps must be positive, got {budget}")
    if not seeds:
        raise GridError("no seeds: --seeds must be positive")
    if max(seeds) > MAX_SEED:  # numpy seeds are 32-bit: such a run would fail in its worker
        raise GridError(f"seed {max(seeds)} is out of range; seeds are 0..{MAX_SEED}")
    if eval_every <= 0:
        raise GridError(f"--eval-every must be positive, got {eval_every}")
    if eval_every > budget:
        raise GridError(f"--eval-every {eval_every} is above the budget --steps {budget}")
    if eval_episodes <= 0:
        raise GridError(f"--eval-episodes must be positive, got {eval_episodes}")
    specs = []
    for a in algo_names:
        cls, _ = algos.get(a)
        sweep = overrides.get(a, {})
        for t in task_names:
            task = tasks.get_task(t)
            if getattr(cls, "needs_reward_fn", False) and task.reward_fn is None:
                raise GridError(
                    f"{a} cannot run on {t}: it needs a reward function of observations, which "
                    f"{t} does not have; tasks with one: "
                    + ", ".join(n for n in tasks.names() if tasks.get_task(n).reward_fn is not None)
                )
        for combo in itertools.product(*sweep.values()):
            chosen = tuple(sorted(zip(sweep.keys(), (_freeze(v) for v in combo))))
            tag = ""
            shown = (named or {}).get(a, set())
            if preset is not None and any(k not in shown for k, _ in chosen):  # the preset set something here
                tag = ",".join([preset] + [f"{k}={_format(v)}" for k, v in chosen if k in shown])
            for t in task_names:
                for s in seeds:
                    specs.append(RunSpec(a, t, s, budget, chosen, eval_every, eval_episodes, device, threads, tag))
    # Validate the settings once per spec shape now, not in a worker minutes later.
    for spec in {(s.algo, s.overrides): s for s in specs}.values():
        try:
            spec.settings()[1].validate()
        except (TypeError, ValueError) as e:  # AlgorithmError is a ValueError
            raise GridError(f"{spec.algo} settings {spec.variant!r} are invalid: {e}") from None
    return specs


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
SECONDS_PER_SAMPLE = {"random": 1e-4, "trpo": 2e-4, "sac": 8e-3, "sac-v1": 1e-2, "slbo": 6.1e-3,
                      "slbo-mse": 6.1e-3, "mb-trpo": 2.7e-3}


def spec_seconds(spec: RunSpec, samples: int | None = None) -> float:
    """Estimated seconds for `samples` of the run (default: its budget). An algorithm not in the
    table (a plugin): 1 ms a sample; a task not registered: no observation-size scaling."""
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


def superseded(run_dir: Path) -> str | None:
    """Why a run's result no longer stands for what today's code computes, or None.

    A run records its result hash in config.json. When the hash its spec gives today differs only
    by an older settings schema, an older version of its task (e.g. humanoid 1, the full humanoid) or
    an older code version of its algorithm on that task (`Algorithm.result_version`), the code has
    since changed what those settings compute: the run belongs to an older algorithm
    or task. Runs that cannot be judged give None: no config.json, an algorithm or task not
    registered here (a plugin not loaded), or a hash of the format before SETTINGS_SCHEMA 2 (those
    runs' READMEs say what they are)."""
    try:
        from harness import results

        with results.open_regular(run_dir / results.CONFIG) as f:  # never blocks on a planted FIFO
            config = json.load(f)
        recorded = config["hash"]
        spec = RunSpec.from_dict(config["spec"])
        if spec.algo not in algos.names() or spec.task not in tasks.names():
            return None
        key = spec.result_key()
    except (OSError, ValueError, KeyError, TypeError):
        return None

    def digest(k: dict[str, Any]) -> str:
        return hashlib.sha256(json.dumps(k, sort_keys=True, default=str).encode()).hexdigest()[:16]

    if digest(key) == recorded:
        return None
    version = key.pop("task_version", 1)
    algo_version = key.pop("algo_version", 1)
    for schema, old_version, old_algo in itertools.product(
            range(SETTINGS_SCHEMA, 1, -1), range(version, 0, -1), range(algo_version, 0, -1)):
        if (schema, old_version, old_algo) == (SETTINGS_SCHEMA, version, algo_version):
            continue
        old = {**key, "schema": schema} | ({"task_version": old_version} if old_version != 1 else {}) | \
              ({"algo_version": old_algo} if old_algo != 1 else {})
        if digest(old) == recorded:
            what = ([f"settings schema {schema} (today {SETTINGS_SCHEMA})"] if schema != SETTINGS_SCHEMA else []) + \
                   ([f"{spec.task} version {old_version} (today {version})"] if old_version != version else []) + \
                   ([f"{spec.algo}'s code version {old_algo} on {spec.task} (today {algo_version})"]
                    if old_algo != algo_version else [])
            return "made by older code: " + ", ".join(what)
    return None
