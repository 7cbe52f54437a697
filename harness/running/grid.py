"""A grid of runs: what the user typed, parsed (sample counts, `--set` values) and expanded into
run specifications (`harness.record.identity.RunSpec`), every one checked before anything runs.
"""

from __future__ import annotations

import dataclasses
import decimal
import itertools
import math
import re
import types
import typing
from typing import Any

import algos
from harness import tasks
from harness.record.identity import RunSpec, _format, _freeze


class GridError(ValueError):
    """Bad user input; the CLI prints it as one line and exits with code 2."""


MAX_SEED = 2**32 - 1


_SUFFIXES = {"k": 1_000, "m": 1_000_000, "g": 1_000_000_000}
MAX_COUNT = 10**15  # samples: a billion times the paper's budget


def parse_count(text: str, what: str = "value") -> int:
    """'1M' -> 1_000_000, '200k' -> 200_000, '1e5' -> 100_000, '4000' -> 4000, exactly: the digits
    are read as a decimal number, never through a float (which rounds above 2**53)."""
    s = str(text).strip().lower().replace("_", "")
    scale = 1
    if s and s[-1] in _SUFFIXES:
        s, scale = s[:-1], _SUFFIXES[s[-1]]
    try:
        number = decimal.Decimal(s)
    except (decimal.InvalidOperation, ValueError):
        raise GridError(f"{what} {text!r} is not a number (accepted: 4000, 200k, 1M, 1e5)") from None
    if not number.is_finite():
        raise GridError(f"{what} {text!r} is not a finite number (accepted: 4000, 200k, 1M, 1e5)")
    if number.adjusted() > 18:  # before any arithmetic: 1e999999999 is a number too
        raise GridError(f"{what} {text!r} is too large (at most {MAX_COUNT:.0e})")
    value = decimal.Context(prec=len(s) + 25).multiply(number, scale)  # exact: enough digits for any input
    if abs(value) > MAX_COUNT:
        raise GridError(f"{what} {text!r} is too large (at most {MAX_COUNT:.0e})")
    if value != value.to_integral_value():
        raise GridError(f"{what} {text!r} is not a whole number")
    return int(value)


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


def parse_overrides(
    items: tuple[str, ...], algo_names: list[str], notes: list[str] | None = None
) -> dict[str, dict[str, list[Any]]]:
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
            notes.append(f"--set {algo}.{field_name}: a value given twice is run once ({', '.join(_format(v) for v in unique)})")
        out.setdefault(algo, {})[field_name] = unique
    return out


# --- the grid -----------------------------------------------------------------------------------


def _check(
    algo_names: list[str], task_names: list[str], seeds: list[int], budget: int, eval_every: int, eval_episodes: int
) -> None:
    """Refuse (GridError, one line) a request no run of which could run."""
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


def _check_reward_fn(a: str, cls, task_names: list[str]) -> None:
    """An algorithm that needs a reward function of observations runs only on tasks with one."""
    for t in task_names:
        if getattr(cls, "needs_reward_fn", False) and tasks.get_task(t).reward_fn is None:
            with_one = ", ".join(n for n in tasks.names() if tasks.get_task(n).reward_fn is not None)
            raise GridError(
                f"{a} cannot run on {t}: it needs a reward function of observations, which {t} does not "
                f"have; tasks with one: {with_one}"
            )


def build_grid(
    algo_names: list[str],
    task_names: list[str],
    seeds: list[int],
    budget: int,
    overrides: dict[str, dict[str, list[Any]]],
    eval_every: int,
    eval_episodes: int,
    device: str = "cpu",
    threads: int = 1,
    preset: str | None = None,
    named: dict[str, set[str]] | None = None,
) -> list[RunSpec]:
    """Check the request and expand it: algorithm × each override combination × task × seed.

    With a `preset`, run names show the preset's name and, of the overrides, only the fields in
    `named[algo]` (those the user set); without one every override is in the name."""
    _check(algo_names, task_names, seeds, budget, eval_every, eval_episodes)
    specs = []
    for a in algo_names:
        cls, _ = algos.get(a)
        sweep = overrides.get(a, {})
        _check_reward_fn(a, cls, task_names)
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
