"""What a run is: its specification, its directory's name, its result hash, and, judged from its
files, which cell of a grid it belongs to (which runs are the same experiment).

A run is a pure function of (algorithm, its settings, task, seed, budget, evaluation protocol).
`RunSpec` holds exactly that as plain data (it is what a worker process receives), names the
run's directory by its grid coordinates, and hashes what determines the result.

Two runs may be pooled (as seeds of one curve, or as one run found in two directories) only when
what determines their results is the same. A run's `config.json` records its spec and its result
hash. Judged against today's code:

- *current*: the recorded hash is the one its spec gives today. Its *cell* is the result key
  without the seed: runs of one cell are seeds of one experiment.
- *superseded*: the hash is today's but for an older settings schema, task version or algorithm
  code version (`superseded`): its results belong to older code. It keeps its own
  cell, labelled apart.
- *refused*: no readable config.json, or a hash that its recorded spec does not give under any
  version (a hash format older than today's): nothing says what it was, so it is left out by name.
- *unjudged*: an algorithm or task not registered here (a plugin not loaded): its cell comes
  from the recorded spec as it stands, and readers say that it was not checked.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import os
import re
from pathlib import Path
from typing import Any

import algos
from harness import tasks
from harness.record import results


def digest(data: Any) -> str:
    """The one digest of the harness: 16 hex digits of the SHA-256 of `data` as sorted JSON (a
    result key gives the result hash; a key without the seed, the cell)."""
    return hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()[:16]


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
    def label(self) -> str:
        """The run's name without task and seed, as everything a user sees names it: its
        directory, `compare`'s and `plot`'s labels, `--reference`, the API's frames."""
        return run_label(self.algo, self.short_variant)

    @property
    def run_name(self) -> str:
        """Directory of this run below the output folder: task/algo[@short_variant]/seed<N>."""
        return f"{self.task}/{self.label}/seed{self.seed}"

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
            "algo": self.algo,
            "task": self.task,
            "seed": self.seed,
            "budget": self.budget,
            "settings": changed,
            "schema": SETTINGS_SCHEMA,
            "eval_every": self.eval_every,
            "eval_episodes": self.eval_episodes,
            "device": self.device,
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
        return digest(self.result_key())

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


def run_label(algo: str, variant: str) -> str:
    """algo, or algo@variant for settings other than the defaults (`trpo@tiny`, `slbo@multi_step=4`)."""
    return algo + (f"@{_safe(variant)}" if isinstance(variant, str) and variant else "")


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=,\[\]+-]", "_", text)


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
        with results.open_regular(run_dir / results.CONFIG) as f:  # never blocks on a planted FIFO
            config = json.load(f)
        recorded = config["hash"]
        spec = RunSpec.from_dict(config["spec"])
        if spec.algo not in algos.names() or spec.task not in tasks.names():
            return None
        key = spec.result_key()
    except (OSError, ValueError, KeyError, TypeError):
        return None

    if digest(key) == recorded:
        return None
    version = key.pop("task_version", 1)
    algo_version = key.pop("algo_version", 1)
    for schema, old_version, old_algo in itertools.product(
        range(SETTINGS_SCHEMA, 1, -1), range(version, 0, -1), range(algo_version, 0, -1)
    ):
        if (schema, old_version, old_algo) == (SETTINGS_SCHEMA, version, algo_version):
            continue
        old = (
            {**key, "schema": schema}
            | ({"task_version": old_version} if old_version != 1 else {})
            | ({"algo_version": old_algo} if old_algo != 1 else {})
        )
        if digest(old) == recorded:
            what = (
                ([f"settings schema {schema} (today {SETTINGS_SCHEMA})"] if schema != SETTINGS_SCHEMA else [])
                + ([f"{spec.task} version {old_version} (today {version})"] if old_version != version else [])
                + (
                    [f"{spec.algo}'s code version {old_algo} on {spec.task} (today {algo_version})"]
                    if old_algo != algo_version
                    else []
                )
            )
            return "made by older code: " + ", ".join(what)
    return None


@dataclasses.dataclass(frozen=True)
class Identity:
    kind: str  # current | superseded | refused | unjudged
    hash: str = ""  # the recorded result hash
    cell: str = ""  # digest of the result key without the seed ("" when refused)
    key: tuple[tuple[str, str], ...] = ()  # the seedless key, flattened, for saying how cells differ
    why: str = ""  # for superseded, refused and unjudged runs


def _flatten(key: dict[str, Any]) -> tuple[tuple[str, str], ...]:
    flat = {k: v for k, v in key.items() if k != "settings"}
    flat.update({f"{k}": v for k, v in key.get("settings", {}).items()})
    return tuple(sorted((k, json.dumps(v, default=str)) for k, v in flat.items()))


def seedless_key(spec: RunSpec) -> tuple[tuple[str, str], ...]:
    """The spec's result key without the seed, flattened as a judged run's `Identity.key`."""
    return _flatten({k: v for k, v in spec.result_key().items() if k != "seed"})


def misplaced(run_dir: Path, spec: RunSpec | None = None) -> str | None:
    """Why the run directory does not hold its own run (its config.json names another: copied or
    renamed), in the words `run`, `status` and every reader say it, with the command that fixes
    it; None when it does (or nothing says what it holds). Runs kept aside (`seed<N>.replaced-*`)
    are history and lie under other names by design."""
    run_dir = Path(run_dir)
    if ".replaced-" in run_dir.name:
        return None
    if spec is None:
        try:
            spec = RunSpec.from_dict(json.loads(results.read_bytes(run_dir / results.CONFIG).decode("utf-8"))["spec"])
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            return None
    where = "/".join(run_dir.parts[-3:])
    if where == spec.run_name:
        return None
    home = (Path(*run_dir.parts[:-3]) if len(run_dir.parts) > 3 else Path(".")) / spec.run_name
    fix = (
        f"remove it (rm -r {results.shown(run_dir)}): its run is at {results.shown(home)}"
        if os.path.lexists(home)
        else f"move it there (mv {results.shown(run_dir)} {results.shown(home)})"
    )
    return f"its {results.CONFIG} is of {spec.run_name}, not of {where} where it lies (copied or renamed); {fix}"


def judge(run_dir: Path) -> Identity:
    """The run's identity from its config.json (see the module's docstring)."""
    try:
        config = json.loads(results.read_bytes(run_dir / results.CONFIG).decode("utf-8"))
        recorded = config["hash"]
        spec_dict = config["spec"]
        spec = RunSpec.from_dict(spec_dict)
    except FileNotFoundError:
        return Identity("refused", why=f"no {results.CONFIG}: nothing records what the run was")
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
        return Identity("refused", why=f"{results.CONFIG} is unusable ({type(e).__name__})")
    if not isinstance(recorded, str):
        return Identity("refused", why=f"{results.CONFIG} records no result hash")
    elsewhere = misplaced(run_dir, spec)
    if elsewhere:
        return Identity("refused", recorded, why=elsewhere)
    if spec.algo not in algos.names() or spec.task not in tasks.names():
        missing = spec.algo if spec.algo not in algos.names() else spec.task
        seedless = {k: v for k, v in spec_dict.items() if k not in ("seed", "threads", "tag")}
        return Identity(
            "unjudged",
            recorded,
            "u" + digest(seedless),
            _flatten(seedless),
            f"{missing} is not registered here (a plugin's runs need its module in HARNESS_PLUGINS): "
            "taken as recorded, not checked against today's code",
        )
    try:
        key = spec.result_key()
    except (TypeError, ValueError, KeyError) as e:
        return Identity("refused", recorded, why=f"its recorded settings are not valid today ({e})")
    key.pop("seed")
    if spec.result_hash() == recorded:
        return Identity("current", recorded, digest(key), _flatten(key))
    why = superseded(run_dir)
    if why:
        return Identity("superseded", recorded, "s" + digest({**key, "superseded": why}), _flatten(key), why)
    return Identity(
        "refused",
        recorded,
        why=(
            "its recorded result hash is not what its recorded spec gives today under any version (a hash format "
            "older than today's; scripts/migrate_results.py brings such runs to today's format where today's code "
            "reproduces them)"
        ),
    )


def difference(key: tuple[tuple[str, str], ...], base: tuple[tuple[str, str], ...]) -> str:
    """How a cell's key differs from another's, as 'budget=200000, n_inner=1' (fields of `key`)."""
    other = dict(base)
    mine = dict(key)
    # total_samples follows the budget unless set: said once, as the budget
    parts = [
        f"{k}={json.loads(v)}" for k, v in key if other.get(k) != v and not (k == "total_samples" and v == mine.get("budget"))
    ]
    parts += [f"{k} unset" for k in other if k not in mine]
    return ", ".join(parts) or "same settings, another hash"
