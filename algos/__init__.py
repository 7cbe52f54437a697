"""Algorithms behind one interface (`algos.base.Algorithm`), found by registry name.

Imports are lazy so that `harness list` and the CLI's input checks do not import torch models.
"""

from __future__ import annotations

import dataclasses
import importlib
import os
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
# CLI. "tiny": seconds per run, for tests and trying things (it learns little); "demo": the
# scaled-down SLBO and SAC of `make demo` (minutes, learns a little). An algorithm without an
# entry runs its defaults under that preset.
PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "tiny": {
        "trpo": {"samples_per_update": 250, "n_envs": 1},
        "sac": {"learning_starts": 200, "batch_size": 32, "q_hidden": [32, 32]},
        # the toy point task has no SAC-paper reward scale; 5 as for the MuJoCo tasks
        "sac-v1": {"learning_starts": 200, "batch_size": 32, "q_hidden": [32, 32], "reward_scale": 5.0},
        **{name: {"samples_per_stage": 500, "n_inner": 1, "n_model": 5, "n_policy": 2, "imagined_rollouts": 4,
                  "imagined_horizon": 50, "model_hidden": [32, 32]} for name in ("slbo", "slbo-mse", "mb-trpo")},
    },
    "demo": {
        "slbo": {"n_inner": 2, "n_policy": 10, "samples_per_stage": 2000},
        "sac": {"learning_starts": 1000, "q_hidden": [64, 64]},
    },
}


def register(name: str, module: str, cls_name: str, overrides: dict[str, Any] | None = None,
             presets: dict[str, dict[str, Any]] | None = None) -> None:
    """Add an algorithm (e.g. from a plugin module named in $HARNESS_PLUGINS); `presets` maps a
    preset name ("tiny", "demo") to its settings overrides."""
    REGISTRY[name] = (module, cls_name, dict(overrides or {}))
    for preset, values in (presets or {}).items():
        PRESETS.setdefault(preset, {})[name] = dict(values)


def preset(name: str, preset_name: str) -> dict[str, Any]:
    """The settings overrides of `preset_name` for algorithm `name` ({} where it has none)."""
    load_plugins()
    if preset_name not in PRESETS:
        raise KeyError(f"unknown preset {preset_name!r}; valid: {', '.join(PRESETS)}")
    return dict(PRESETS[preset_name].get(name, {}))


_plugins_loaded = False


def load_plugins() -> None:
    """Import the comma-separated modules of $HARNESS_PLUGINS once; they may call `register` (an
    algorithm) or `harness.tasks.register` (a task). Worker processes inherit the variable, so
    plugins run on the process pool too. Called on first use of the registries."""
    global _plugins_loaded
    if _plugins_loaded:
        return
    _plugins_loaded = True  # before importing: a plugin importing harness.tasks calls back here
    for plugin in filter(None, os.environ.get("HARNESS_PLUGINS", "").split(",")):
        importlib.import_module(plugin.strip())


def names() -> list[str]:
    load_plugins()
    return list(REGISTRY)


def get(name: str) -> tuple[type, Any]:
    """The algorithm class and its default settings for registry `name`."""
    load_plugins()
    if name not in REGISTRY:
        raise KeyError(f"unknown algorithm {name!r}; valid: {', '.join(names())}")
    module, cls_name, overrides = REGISTRY[name]
    cls = getattr(importlib.import_module(module), cls_name)
    return cls, dataclasses.replace(cls.Settings(), **overrides)
