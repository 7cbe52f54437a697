"""The one interface between the harness and an algorithm.

The harness owns the budget, evaluation, logging, checkpoints and parallelism; an algorithm owns
only learning. The harness builds an algorithm from (task, settings, seed, device), advances it by
chunks of real environment samples with `learn`, asks it to act with `act`, drains its
per-iteration diagnostics, and saves/restores it through `state_dict` / `load_state_dict`. A
finished run keeps its agent (the acting part alone) through `agent_state` / `load_agent_state`.
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from typing import Any, Callable, ClassVar, Protocol

import gymnasium as gym
import numpy as np
import torch

# (obs, action, next_obs) -> (B,) tensors; actions are the policy's normalised actions in [-1, 1].
RewardFn = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]
TerminationFn = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]


class Task(Protocol):
    """What an algorithm may know about a task (the harness's task registry provides it)."""

    name: str
    obs_dim: int
    act_dim: int
    horizon: int
    # None where the task has no reward function of observations (dm_control suite tasks).
    reward_fn: RewardFn | None
    # None where the task never terminates early: its episodes end only at the horizon.
    termination_fn: TerminationFn | None

    def make_env(self) -> gym.Env:
        """A fresh copy of the task: Box(-1, 1) actions, truncated (not terminated) at `horizon`."""
        ...


class AlgorithmError(ValueError):
    """An algorithm cannot run with the given task or settings (a user error, not a crash)."""


def field(default: Any, help: str, **kwargs: Any) -> Any:
    """A settings field with its meaning attached (shown by `harness list` and `--set` errors)."""
    if isinstance(default, (list, dict, set)):
        return dataclasses.field(default_factory=lambda: type(default)(default), metadata={"help": help}, **kwargs)
    return dataclasses.field(default=default, metadata={"help": help}, **kwargs)


@dataclasses.dataclass
class Settings:
    """Base of every algorithm's typed settings; subclasses add fields made with `field`."""

    def validate(self) -> None:
        """Raise AlgorithmError for values the algorithm cannot run with (checked by the harness
        before a grid starts, and again when the algorithm is built)."""


class Algorithm(ABC):
    """A learning algorithm as the harness sees it.

    `learn(n)` consumes exactly `n` real environment steps (the harness's budget is exact); an
    algorithm that updates every k samples keeps its partial batch between calls.
    """

    name: ClassVar[str]
    Settings: ClassVar[type[Settings]]
    needs_reward_fn: ClassVar[bool] = False
    # act(obs, deterministic=True) repeats itself (False only for a policy that is random by design)
    deterministic_act: ClassVar[bool] = True

    @classmethod
    def learns_regardless_of_budget(cls, settings: "Settings") -> bool:
        """Whether its first N samples learn the same whatever the budget beyond N, so that a
        finished run with its checkpoint kept can be extended to a larger budget and give what a
        run straight to that budget gives (`harness check` tests it). False unless an algorithm
        says so: an entropy bonus switched off at a fraction of the budget, or a learning-rate
        schedule over it, make the budget part of the learning."""
        return False

    @classmethod
    def result_version(cls, task: str) -> int:
        """The version of what this algorithm's code computes on `task`. Raise it (for the tasks it
        affects) when a code change, not a setting, changes the results that runs made before it
        hold; from 2 on it is part of the runs' result hash, so those runs stop counting as today's
        and are reported as made by older code. 1 leaves every earlier hash as it was."""
        return 1

    def __init__(self, task: Task, settings: Settings, seed: int, device: str = "cpu") -> None:
        settings.validate()
        if self.needs_reward_fn and task.reward_fn is None:
            raise AlgorithmError(
                f"{self.name} needs a reward function of observations, which task {task.name!r} "
                "does not have (dm_control suite tasks have none); use an rllab-style task"
            )
        self.task = task
        self.settings = settings
        self.seed = seed
        self.device = torch.device(device)
        self.samples = 0  # real environment steps consumed so far
        self._diagnostics: list[dict[str, Any]] = []

    @abstractmethod
    def learn(self, n_samples: int) -> None:
        """Advance learning by exactly `n_samples` real environment steps."""

    @abstractmethod
    def act(self, obs: np.ndarray, deterministic: bool) -> np.ndarray:
        """Normalised action(s) in [-1, 1] for one observation (obs_dim,) or a batch (B, obs_dim)."""

    def log(self, **row: Any) -> None:
        """Record one diagnostics row (one inner iteration / update); the harness adds identity."""
        self._diagnostics.append({"samples": self.samples, **row})

    def pop_diagnostics(self) -> list[dict[str, Any]]:
        rows, self._diagnostics = self._diagnostics, []
        return rows

    @abstractmethod
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue learning: tensors, numbers, lists, dicts (no objects)."""

    @abstractmethod
    def load_state_dict(self, state: dict[str, Any]) -> None: ...

    # --- the agent: the acting part, kept when a run finishes ----------------------------------
    def agent_state(self) -> dict[str, Any]:
        """What `act` needs (the policy network, its normaliser, the acting RNG), as tensors,
        numbers, lists and dicts that `torch.load(weights_only=True)` accepts. The harness saves it
        as the run's agent; `load_agent_state` on an algorithm freshly built from the same task,
        settings and seed must make `act` answer as this one does. The default is the whole
        `state_dict`, which works for every algorithm (a plugin's too); an algorithm whose learning
        state is large (a replay buffer, a model's dataset) overrides both methods with the
        acting part alone."""
        return self.state_dict()

    def load_agent_state(self, state: dict[str, Any]) -> None:
        """Restore what `agent_state` returned, into an algorithm built from the same task,
        settings and seed; afterwards `act` may be called (learning need not be able to go on)."""
        self.load_state_dict(state)
