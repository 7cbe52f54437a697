"""Gaussian MLP policy: normalised state -> 32 tanh -> 32 tanh -> mean, state-independent log-std.

The policy reads a `RunningNormaliser` it does not own (the same object feeds the value function
and, in SLBO, the dynamics model), so `state_dict` of a policy contains a copy of the normaliser's
buffers; algorithms save the normaliser once on its own and the policy's weights next to it.

Initialisation as the reference: every layer's weights normc (each unit's incoming weight vector
drawn from N(0, 1) and scaled to norm 1; the output layer's to norm 0.01), biases 0, std 1.

Two entropy bonuses are offered (`entropy(kind, mean)`):

- "plain": the Gaussian's differential entropy, sum_d (log sigma_d + 0.5 log(2 pi e)).
- "limited": the reference code's `LimitedEntNormal`, per action dim with mean mu, std sigma,
  limit L = 2, lo = (-L - mu) / (sigma sqrt 2), hi = (L - mu) / (sigma sqrt 2):
      0.5 (log sigma + 0.5 log 2 pi)(erf(hi) - erf(lo)) + 0.5 (hi exp(-hi^2) - lo exp(-lo^2)),
  the part of the entropy integral that lies in [-L, L]. It depends on the mean too; at mu = 0
  it peaks near sigma = 1.9 and falls beyond (slope in log sigma 1.33 at sigma = 1, -0.57 at
  sigma = 3), so it pulls an over-wide policy back. Summed over dims, averaged over the batch.
"""

from __future__ import annotations

import copy
import math
from typing import Literal

import numpy as np
import torch
from torch import nn

from algos.common.normaliser import RunningNormaliser
from algos.nets import mlp

EntropyKind = Literal["plain", "limited"]
_HALF_LOG_2PI_E = 0.5 * math.log(2 * math.pi * math.e)
_HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)
LIMITED_ENTROPY_LIMIT = 2.0  # L of the reference's LimitedEntNormal (normalised action units)


def normc_(weight: torch.Tensor, norm: float, generator: torch.Generator | None = None) -> torch.Tensor:
    """Each row (one unit's incoming weights) drawn N(0, 1), then scaled to ℓ2 norm `norm`."""
    with torch.no_grad():
        weight.normal_(generator=generator)
        return weight.mul_(norm / weight.norm(dim=1, keepdim=True))


def limited_entropy(mean: torch.Tensor, log_std: torch.Tensor, limit: float = LIMITED_ENTROPY_LIMIT) -> torch.Tensor:
    """The reference's limited entropy per sample and action dim, (..., act_dim)."""
    scale = torch.exp(log_std) * math.sqrt(2.0)
    lo, hi = (-limit - mean) / scale, (limit - mean) / scale
    return 0.5 * (log_std + _HALF_LOG_2PI) * (torch.erf(hi) - torch.erf(lo)) + 0.5 * (
        hi * torch.exp(-hi * hi) - lo * torch.exp(-lo * lo)
    )


class GaussianPolicy(nn.Module):
    """pi(a|s) = N(mean(normalise(s)), diag(exp(log_std))^2)."""

    def __init__(
        self,
        normaliser: RunningNormaliser,
        act_dim: int,
        hidden: tuple[int, ...] = (32, 32),
        init_log_std: float = 0.0,
    ) -> None:
        super().__init__()
        self.normaliser = normaliser
        self.obs_dim = normaliser.dim
        self.act_dim = act_dim
        self.mean_net = mlp([self.obs_dim, *hidden, act_dim], nn.Tanh)
        linears = [m for m in self.mean_net if isinstance(m, nn.Linear)]
        for i, layer in enumerate(linears):
            normc_(layer.weight, 0.01 if i == len(linears) - 1 else 1.0)
        self.log_std = nn.Parameter(torch.full((act_dim,), float(init_log_std)))

    # --- the distribution -------------------------------------------------------------------
    def mean_normalised(self, obs_n: torch.Tensor) -> torch.Tensor:
        """Mean action of already-normalised observations (TRPO normalises a batch once)."""
        return self.mean_net(obs_n)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.mean_net(self.normaliser(obs))

    def log_prob(self, mean: torch.Tensor, actions: torch.Tensor, log_std: torch.Tensor | None = None) -> torch.Tensor:
        """log pi(a|s) summed over action dims, given the mean for each sample."""
        log_std = self.log_std if log_std is None else log_std
        z = (actions - mean) * torch.exp(-log_std)
        return -0.5 * (z * z).sum(-1) - log_std.sum() - self.act_dim * _HALF_LOG_2PI

    def entropy(self, kind: EntropyKind = "plain", mean: torch.Tensor | None = None) -> torch.Tensor:
        """Entropy bonus summed over action dims; "limited" needs the batch's mean actions
        (N, act_dim) and is averaged over it."""
        if kind == "plain":
            return (self.log_std + _HALF_LOG_2PI_E).sum()
        if kind == "limited":
            if mean is None:
                raise ValueError("the limited entropy depends on the mean actions: pass mean=")
            return limited_entropy(mean, self.log_std).sum(-1).mean()
        raise ValueError(f"unknown entropy kind {kind!r}; valid: plain, limited")

    # --- acting -----------------------------------------------------------------------------
    def numpy_actor(self) -> "NumpyActor":
        """A frozen numpy copy for stepping a real env one observation at a time: a torch
        forward costs ~30 us of dispatch per step, the numpy one a few us."""
        return NumpyActor(self)

    def actor(self, kernels: str = "fast") -> "NumpyActor | TorchActor":
        """The actor that steps the real env: the numpy copy ('fast') or the policy itself."""
        return NumpyActor(self) if kernels == "fast" else TorchActor(self)


class NumpyActor:
    """Snapshot of a `GaussianPolicy` (and its normaliser) evaluated with numpy (Linear/Tanh only)."""

    def __init__(self, policy: GaussianPolicy) -> None:
        if not all(isinstance(m, (nn.Linear, nn.Tanh)) for m in policy.mean_net):
            raise TypeError("the numpy actor supports Linear/Tanh policies only: set kernels=plain")
        self.obs_mean, self.obs_std = policy.normaliser.numpy()
        linears = [m for m in policy.mean_net if isinstance(m, nn.Linear)]
        self.weights = [m.weight.detach().numpy().T.astype(np.float32) for m in linears]
        self.biases = [m.bias.detach().numpy().astype(np.float32) for m in linears]
        self.std = policy.log_std.detach().exp().numpy().astype(np.float32)

    def mean(self, obs: np.ndarray) -> np.ndarray:
        h = (np.asarray(obs, dtype=np.float32) - self.obs_mean) / self.obs_std
        for w, b in zip(self.weights[:-1], self.biases[:-1]):
            h = np.tanh(h @ w + b)
        return h @ self.weights[-1] + self.biases[-1]

    def sample(self, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        mean = self.mean(obs)
        return mean + self.std * rng.standard_normal(mean.shape, dtype=np.float32)


class TorchActor:
    """The plain twin of `NumpyActor`: the policy itself, the same noise draws."""

    def __init__(self, policy: GaussianPolicy) -> None:
        self.policy = policy

    @torch.no_grad()
    def mean(self, obs: np.ndarray) -> np.ndarray:
        return self.policy(torch.as_tensor(np.asarray(obs, dtype=np.float32))).numpy()

    def sample(self, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        mean = self.mean(obs)
        std = self.policy.log_std.detach().exp().numpy()
        return mean + std * rng.standard_normal(mean.shape, dtype=np.float32)


class ActsWithGaussianPolicy:
    """Acting and the saved agent of an algorithm whose policy is a `GaussianPolicy` on a shared
    state normaliser (TRPO, SLBO): it needs `policy`, `normaliser`, `act_rng`, `samples`,
    `settings.kernels` and keeps `_actor` (the policy's actor for those kernels)."""

    def act(self, obs: np.ndarray, deterministic: bool) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float32)
        action = self._actor.mean(obs) if deterministic else self._actor.sample(obs, self.act_rng)
        return action.astype(np.float32)  # unclipped, as collection (the env bounds the torque)

    def agent_state(self) -> dict:
        """The policy, its state normaliser and the acting RNG (nothing learning needs besides)."""
        return copy.deepcopy(
            {
                "samples": self.samples,
                "normaliser": self.normaliser.state_dict(),
                "policy": self.policy.state_dict(),
                "act_rng": self.act_rng.bit_generator.state,
            }
        )

    def load_agent_state(self, state: dict) -> None:
        self.samples = int(state["samples"])
        self.normaliser.load_state_dict(state["normaliser"])
        self.policy.load_state_dict(state["policy"])
        self.act_rng.bit_generator.state = state["act_rng"]
        self._actor = self.policy.actor(self.settings.kernels)
