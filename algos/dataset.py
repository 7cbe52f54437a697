"""The dataset of real transitions (FIFO) and the Ornstein–Uhlenbeck exploration noise of SLBO."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch


class TransitionDataset:
    """The newest `capacity` real transitions in collection order, with episode-end flags.

    `ends[i]`: transition i ended an episode (a terminal or a time-out), so transition i + 1
    starts from a reset state; multi-step windows use it to reset the model's rollout.
    """

    def __init__(self, capacity: int, obs_dim: int, act_dim: int) -> None:
        self.capacity = capacity
        self.obs = np.zeros((capacity, obs_dim), np.float32)
        self.actions = np.zeros((capacity, act_dim), np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), np.float32)
        self.terminals = np.zeros(capacity, bool)
        self.timeouts = np.zeros(capacity, bool)
        self.size = 0
        self.next = 0  # physical index of the next write; the oldest row when full

    def add(self, obs, actions, next_obs, terminals, timeouts) -> None:
        for start in range(0, len(obs), self.capacity):  # a batch larger than capacity keeps its tail
            chunk = slice(start, start + self.capacity)
            n = len(obs[chunk])
            idx = (self.next + np.arange(n)) % self.capacity
            self.obs[idx], self.actions[idx], self.next_obs[idx] = obs[chunk], actions[chunk], next_obs[chunk]
            self.terminals[idx], self.timeouts[idx] = terminals[chunk], timeouts[chunk]
            self.next = (self.next + n) % self.capacity
            self.size = min(self.size + n, self.capacity)

    def _physical(self, logical: np.ndarray) -> np.ndarray:
        oldest = self.next if self.size == self.capacity else 0
        return (oldest + logical) % self.capacity

    def windows(self, starts: np.ndarray, horizon: int) -> tuple[torch.Tensor, ...]:
        """Windows of `horizon` consecutive transitions from logical start indices (oldest = 0):
        obs, actions, next_obs (B, H, ·) and ends (B, H)."""
        idx = self._physical(starts[:, None] + np.arange(horizon)[None, :])
        ends = self.terminals[idx] | self.timeouts[idx]
        return (
            torch.from_numpy(self.obs[idx]),
            torch.from_numpy(self.actions[idx]),
            torch.from_numpy(self.next_obs[idx]),
            torch.from_numpy(ends),
        )

    def sample_windows(self, n: int, horizon: int, rng: np.random.Generator) -> tuple[torch.Tensor, ...]:
        return self.windows(rng.integers(0, self.size - horizon + 1, size=n), horizon)

    def recent_windows(self, n_recent: int, horizon: int) -> tuple[torch.Tensor, ...]:
        """All windows that start within the newest `n_recent` transitions."""
        first = max(self.size - n_recent, 0)
        return self.windows(np.arange(first, self.size - horizon + 1), horizon)

    def state_dict(self) -> dict[str, Any]:
        order = self._physical(np.arange(self.size))
        return {
            k: torch.from_numpy(getattr(self, k)[order].copy()) for k in ("obs", "actions", "next_obs", "terminals", "timeouts")
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.size = self.next = 0
        self.add(*(state[k].numpy() for k in ("obs", "actions", "next_obs", "terminals", "timeouts")))


class OUNoise:
    """x ← x + θ(0 − x) + σ·N(0, 1) per step (θ = 0.15, σ = 0.3); as the reference, it starts at 0 once
    and is never reset (it carries over episode ends and stages)."""

    def __init__(self, dim: int, rng: np.random.Generator, theta: float = 0.15, sigma: float = 0.3) -> None:
        self.theta, self.sigma, self.rng = theta, sigma, rng
        self.x = np.zeros(dim, np.float32)

    def __call__(self) -> np.ndarray:
        self.x += self.theta * (0.0 - self.x) + self.sigma * self.rng.standard_normal(self.x.shape, dtype=np.float32)
        return self.x.copy()
