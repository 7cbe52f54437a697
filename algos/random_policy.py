"""Uniform random actions: the zero point of normalised scores."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from algos.base import Algorithm, Settings


@dataclasses.dataclass
class RandomSettings(Settings):
    pass


class RandomPolicy(Algorithm):
    name = "random"
    Settings = RandomSettings
    deterministic_act = False  # uniform actions in both modes

    @classmethod
    def learns_regardless_of_budget(cls, settings) -> bool:
        return True

    def __init__(self, task, settings, seed, device="cpu"):
        super().__init__(task, settings, seed, device)
        self.rng = np.random.default_rng(seed)

    def learn(self, n_samples: int) -> None:
        self.samples += n_samples  # nothing to learn; the budget is still accounted for

    def act(self, obs: np.ndarray, deterministic: bool) -> np.ndarray:
        shape = obs.shape[:-1] + (self.task.act_dim,)
        return self.rng.uniform(-1.0, 1.0, size=shape).astype(np.float32)

    def state_dict(self) -> dict[str, Any]:
        return {"samples": self.samples, "rng": self.rng.bit_generator.state}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.samples = state["samples"]
        self.rng.bit_generator.state = state["rng"]
