"""Generalised advantage estimation (gamma 0.99, lambda 0.95) over a time-ordered batch of
trajectory pieces, with the time-out / terminal distinction:

- at a true terminal the episode's future is worth 0: delta_t = r_t - V(s_t);
- at a time-out (the 500-step cut, or the end of a batch in the middle of an episode) the
  future is not 0 but unseen, so we bootstrap: delta_t = r_t + gamma V(s'_t) - V(s_t);
- either way the advantage recursion does not cross an episode end.
"""

from __future__ import annotations

import numpy as np


def gae_advantages(
    rewards: np.ndarray,
    values: np.ndarray,
    next_values: np.ndarray,
    terminals: np.ndarray,
    episode_ends: np.ndarray,
    gamma: float = 0.99,
    lam: float = 0.95,
) -> np.ndarray:
    """Advantages A_t for flat (N,) arrays in time order.

    values[t] = V(s_t), next_values[t] = V(s'_t); terminals[t]: s'_t is a true terminal;
    episode_ends[t]: the piece ends after step t (terminal or time-out). The last step of the
    batch is always treated as an end. Returns float64 (N,).
    """
    rewards = np.asarray(rewards, dtype=np.float64)
    not_terminal = 1.0 - np.asarray(terminals, dtype=np.float64)
    deltas = rewards + gamma * not_terminal * np.asarray(next_values, np.float64) - np.asarray(values, np.float64)
    carry = gamma * lam * (1.0 - np.asarray(episode_ends, dtype=np.float64))
    carry[-1] = 0.0
    # The recursion A_t = delta_t + carry_t A_{t+1} is sequential; on Python floats it costs
    # ~0.3 us a step (about 1 ms for 4000), far below torch's per-op cost.
    adv = [0.0] * len(deltas)
    running = 0.0
    for t, (d, c) in enumerate(zip(deltas.tolist()[::-1], carry.tolist()[::-1])):
        running = d + c * running
        adv[t] = running
    return np.array(adv[::-1], dtype=np.float64)
