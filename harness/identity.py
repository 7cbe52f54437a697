"""Which runs are the same experiment: a run's result hash, and the cell of a grid it belongs to.

Two runs may be pooled (as seeds of one curve, or as one run found in two directories) only when
what determines their results is the same. A run's `config.json` records its spec and its result
hash. Judged against today's code:

- *current*: the recorded hash is the one its spec gives today. Its *cell* is the result key
  without the seed: runs of one cell are seeds of one experiment.
- *superseded*: the hash is today's but for an older settings schema, task version or algorithm
  code version (`harness.grid.superseded`): its results belong to older code. It keeps its own
  cell, labelled apart.
- *refused*: no readable config.json, or a hash that its recorded spec does not give under any
  version (a hash format older than today's): nothing says what it was, so it is left out by name.
- *unjudged*: an algorithm or task not registered here (a plugin not loaded): its cell comes
  from the recorded spec as it stands, and readers say that it was not checked.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any

import algos
from harness import results, tasks
from harness.grid import RunSpec, superseded


@dataclasses.dataclass(frozen=True)
class Identity:
    kind: str  # current | superseded | refused | unjudged
    hash: str = ""  # the recorded result hash
    cell: str = ""  # digest of the result key without the seed ("" when refused)
    key: tuple[tuple[str, str], ...] = ()  # the seedless key, flattened, for saying how cells differ
    why: str = ""  # for superseded, refused and unjudged runs


def _digest(data: Any) -> str:
    return hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _flatten(key: dict[str, Any]) -> tuple[tuple[str, str], ...]:
    flat = {k: v for k, v in key.items() if k != "settings"}
    flat.update({f"{k}": v for k, v in key.get("settings", {}).items()})
    return tuple(sorted((k, json.dumps(v, default=str)) for k, v in flat.items()))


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
    if spec.algo not in algos.names() or spec.task not in tasks.names():
        missing = spec.algo if spec.algo not in algos.names() else spec.task
        seedless = {k: v for k, v in spec_dict.items() if k not in ("seed", "threads", "tag")}
        return Identity("unjudged", recorded, "u" + _digest(seedless), _flatten(seedless),
                        f"{missing} is not registered here (a plugin's runs need its module in HARNESS_PLUGINS): "
                        "taken as recorded, not checked against today's code")
    try:
        key = spec.result_key()
    except (TypeError, ValueError, KeyError) as e:
        return Identity("refused", recorded, why=f"its recorded settings are not valid today ({e})")
    key.pop("seed")
    if spec.result_hash() == recorded:
        return Identity("current", recorded, _digest(key), _flatten(key))
    why = superseded(run_dir)
    if why:
        return Identity("superseded", recorded, "s" + _digest({**key, "superseded": why}), _flatten(key), why)
    return Identity("refused", recorded, why=(
        "its recorded result hash is not what its recorded spec gives today under any version (a hash format "
        "older than today's; scripts/migrate_results.py brings such runs to today's format where today's code "
        "reproduces them)"))


def difference(key: tuple[tuple[str, str], ...], base: tuple[tuple[str, str], ...]) -> str:
    """How a cell's key differs from another's, as 'budget=200000, n_inner=1' (fields of `key`)."""
    other = dict(base)
    mine = dict(key)
    # total_samples follows the budget unless set: said once, as the budget
    parts = [f"{k}={json.loads(v)}" for k, v in key if other.get(k) != v
             and not (k == "total_samples" and v == mine.get("budget"))]
    parts += [f"{k} unset" for k in other if k not in mine]
    return ", ".join(parts) or "same settings, another hash"
