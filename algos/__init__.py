"""Algorithms behind one interface (`algos.base.Algorithm`), found by registry name. Other
algorithms join the registry through `register` (the harness imports the modules named in
$HARNESS_PLUGINS: `harness.record.plugins`).

Imports are lazy so that `harness list` and the CLI's input checks do not import torch models.
"""

from __future__ import annotations

import dataclasses
import importlib
from typing import Any

# name -> (module, class, settings overrides that make this variant). SLBO, SLBO-MSE and MB-TRPO
# are one algorithm with three settings, as in the paper.
REGISTRY: dict[str, tuple[str, str, dict[str, Any]]] = {
    "random": ("algos.random_policy", "RandomPolicy", {}),
    "trpo": ("algos.trpo", "TRPO", {}),
    "sac": ("algos.sac", "SAC", {}),
    "sac-v1": ("algos.sac_v1", "SACv1", {}),  # the paper's SAC: value network, fixed temperature
    "slbo": ("algos.slbo", "SLBO", {}),
    "slbo-mse": ("algos.slbo", "SLBO", {"model_loss": "squared"}),
    "mb-trpo": ("algos.slbo", "SLBO", {"n_inner": 1, "n_model": 2000, "n_policy": 200}),
}


# Named sets of settings (`harness run --preset NAME`), one source for the tests, the demo and the
# CLI. "tiny": seconds per run on every task, with its budget (PRESET_RUNS), for tests and trying
# things (it learns little); "demo": the scaled-down SLBO and SAC of `make demo` (minutes, learns
# a little). An algorithm without an entry runs its defaults under that preset.
PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "tiny": {
        # a 250-step batch ends no 500-step episode: its episode_return is "no data" (None)
        "trpo": {"samples_per_update": 250, "n_envs": 1},
        "sac": {"learning_starts": 200, "batch_size": 32, "q_hidden": [32, 32], "log_every": 250},
        # the toy point task has no SAC-paper reward scale; 5 as for the MuJoCo tasks
        "sac-v1": {"learning_starts": 200, "batch_size": 32, "q_hidden": [32, 32], "reward_scale": 5.0, "log_every": 250},
        # each model-based variant keeps its shape: SLBO alternates model and policy steps several
        # times a stage, MB-TRPO fits the model once, then takes many policy steps
        **{
            name: {
                "samples_per_stage": 500,
                "n_inner": 2,
                "n_model": 5,
                "n_policy": 2,
                "imagined_rollouts": 4,
                "imagined_horizon": 50,
                "model_hidden": [32, 32],
            }
            for name in ("slbo", "slbo-mse")
        },
        "mb-trpo": {
            "samples_per_stage": 500,
            "n_inner": 1,
            "n_model": 10,
            "n_policy": 4,
            "imagined_rollouts": 4,
            "imagined_horizon": 50,
            "model_hidden": [32, 32],
        },
    },
    "demo": {
        "slbo": {"n_inner": 2, "n_policy": 10, "samples_per_stage": 2000},
        "sac": {"learning_starts": 1000, "q_hidden": [64, 64]},
    },
}


class RegistryError(Exception):
    """A registration that would replace an algorithm without saying so."""


def register(
    name: str,
    module: str,
    cls_name: str,
    overrides: dict[str, Any] | None = None,
    presets: dict[str, dict[str, Any]] | None = None,
    override: bool = False,
) -> None:
    """Add an algorithm (e.g. from a plugin module named in $HARNESS_PLUGINS); `presets` maps a
    preset name ("tiny", "demo") to its settings overrides. A name that is taken (slbo, random) is
    refused unless `override=True`: the new algorithm would take the old one's run directories and
    result hashes, so its runs would pass for the old one's."""
    entry = (module, cls_name, dict(overrides or {}))
    if name in REGISTRY and REGISTRY[name] != entry and not override:
        old_module, old_cls, _ = REGISTRY[name]
        raise RegistryError(
            f"algorithm {name!r} is already registered ({old_module}.{old_cls}); "
            f"{module}.{cls_name} may replace it only with register(..., override=True)"
        )
    REGISTRY[name] = entry
    for preset, values in (presets or {}).items():
        PRESETS.setdefault(preset, {})[name] = dict(values)


# What a preset sets besides algorithm settings: the run's budget and evaluation, in `harness run`'s
# option names, used where the command line leaves them at their defaults. "tiny" on its own must
# be seconds a run on every task and algorithm (tests/test_integrity.py runs every pair).
PRESET_RUNS: dict[str, dict[str, Any]] = {
    "tiny": {"steps": 1_000, "eval_every": 500, "eval_episodes": 2},
}


def preset_run(preset_name: str) -> dict[str, Any]:
    """The budget and evaluation options (`steps`, `eval_every`, `eval_episodes`) of a preset, {}
    for a preset that sets none (then `harness run`'s own defaults apply)."""
    return dict(PRESET_RUNS.get(preset_name, {}))


def preset(name: str, preset_name: str) -> dict[str, Any]:
    """The settings overrides of `preset_name` for algorithm `name` ({} where it has none)."""
    if preset_name not in PRESETS:
        raise KeyError(f"unknown preset {preset_name!r}; valid: {', '.join(PRESETS)}")
    return dict(PRESETS[preset_name].get(name, {}))


def names() -> list[str]:
    return list(REGISTRY)


def get(name: str) -> tuple[type, Any]:
    """The algorithm class and its default settings for registry `name`."""
    if name not in REGISTRY:
        raise KeyError(f"unknown algorithm {name!r}; valid: {', '.join(names())}")
    module, cls_name, overrides = REGISTRY[name]
    cls = getattr(importlib.import_module(module), cls_name)
    return cls, dataclasses.replace(cls.Settings(), **overrides)
