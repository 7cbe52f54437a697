"""Algorithms that fail on purpose, registered through $HARNESS_PLUGINS for the harness tests."""

from __future__ import annotations

import dataclasses
import os

import algos
from algos.base import field
from algos.random_policy import RandomPolicy, RandomSettings


@dataclasses.dataclass
class FailingSettings(RandomSettings):
    fail_at: int = field(500, "real samples after which the failure happens")
    failure: str = field("raise", "raise | exit (os._exit, a hard worker death) | nan (a NaN diagnostic)")


class FailingPolicy(RandomPolicy):
    name = "failing"
    Settings = FailingSettings

    def learn(self, n_samples: int) -> None:
        super().learn(n_samples)
        if self.samples >= self.settings.fail_at:
            if self.settings.failure == "exit":
                os._exit(3)
            if self.settings.failure == "nan":
                self.log(loss=float("nan"))
                return
            raise RuntimeError("injected failure")


algos.register("failing", __name__, "FailingPolicy")


class NeedsRewardFn(RandomPolicy):
    name = "needs-reward-fn"
    needs_reward_fn = True


algos.register("needs-reward-fn", __name__, "NeedsRewardFn")
