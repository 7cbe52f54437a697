"""A FIFO replay buffer of single transitions for off-policy learning (SAC).

Each transition is one float32 row [obs | action | reward | terminated | next_obs] of one
preallocated (capacity, row_dim) array, so a minibatch is a single numpy gather (one fancy index)
instead of five, and the obs/action columns that the Q network reads are already adjacent.

Only `terminated` is stored: a time-out at the horizon is not a terminal, so its transition is
stored with terminated = 0 and the TD target bootstraps from next_obs.

Size: capacity * (2 * obs_dim + act_dim + 2) * 4 bytes; a 1M buffer on our humanoid (obs 53,
act 17 with the rllab-style layout) is 1e6 * 125 * 4 = 500 MB. Storing next_obs implicitly (as the
next row's obs) would save 212 MB there but needs episode-boundary bookkeeping (the reset obs of a
new episode is not the last step's next_obs), so the plain layout is kept.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch


class Batch(NamedTuple):
    """A minibatch of transitions as torch tensors (views into one gathered array)."""

    obs_act: torch.Tensor  # (B, obs_dim + act_dim), the Q network's input for the stored actions
    obs: torch.Tensor  # (B, obs_dim)
    action: torch.Tensor  # (B, act_dim)
    reward: torch.Tensor  # (B,)
    terminated: torch.Tensor  # (B,) 1.0 at a true terminal, 0.0 otherwise (time-outs included)
    next_obs: torch.Tensor  # (B, obs_dim)


def buffer_nbytes(capacity: int, obs_dim: int, act_dim: int) -> int:
    """Bytes a buffer of this shape preallocates."""
    return capacity * (2 * obs_dim + act_dim + 2) * np.dtype(np.float32).itemsize


class ReplayBuffer:
    """Preallocated FIFO storage; the oldest transitions are overwritten once full."""

    def __init__(self, capacity: int, obs_dim: int, act_dim: int) -> None:
        self.capacity, self.obs_dim, self.act_dim = capacity, obs_dim, act_dim
        # Column layout of a row.
        self._a = obs_dim
        self._r = obs_dim + act_dim
        self._t = self._r + 1
        self._n = self._t + 1
        self.row_dim = self._n + obs_dim
        # np.empty: the OS commits pages only when they are first written, so an unused 1M buffer
        # costs nothing until it fills.
        self.data = np.empty((capacity, self.row_dim), dtype=np.float32)
        self.pos = 0  # next row to write
        self.size = 0  # rows filled

    @property
    def nbytes(self) -> int:
        return self.data.nbytes

    def __len__(self) -> int:
        return self.size

    def add(self, obs: np.ndarray, action: np.ndarray, reward: float, terminated: bool, next_obs: np.ndarray) -> None:
        row = self.data[self.pos]
        row[: self._a] = obs
        row[self._a : self._r] = action
        row[self._r] = reward
        row[self._t] = float(terminated)
        row[self._n :] = next_obs
        self.pos = (self.pos + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size: int, rng: np.random.Generator) -> Batch:
        """`batch_size` transitions drawn uniformly with replacement."""
        idx = rng.integers(0, self.size, size=batch_size)
        rows = torch.from_numpy(self.data[idx])  # one gather into a fresh (B, row_dim) array
        return Batch(
            obs_act=rows[:, : self._r],
            obs=rows[:, : self._a],
            action=rows[:, self._a : self._r],
            reward=rows[:, self._r],
            terminated=rows[:, self._t],
            next_obs=rows[:, self._n :],
        )

    # Save / restore: only the filled rows, as they lie (with the write position, so FIFO order
    # continues after a restore).
    def state_dict(self) -> dict[str, Any]:
        return {"data": torch.from_numpy(self.data[: self.size].copy()), "pos": self.pos, "size": self.size}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        data = state["data"].numpy() if isinstance(state["data"], torch.Tensor) else np.asarray(state["data"])
        if data.shape[1] != self.row_dim or state["size"] > self.capacity:
            raise ValueError(f"replay buffer shape {data.shape} does not fit capacity {self.capacity} x {self.row_dim}")
        self.data[: state["size"]] = data
        self.pos, self.size = int(state["pos"]), int(state["size"])
