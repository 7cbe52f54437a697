"""Gaussian MLP policy: normalised state -> 32 tanh -> 32 tanh -> mean, state-independent log-std.

The policy reads a `RunningNormaliser` it does not own (the same object feeds the value function
and, in SLBO, the dynamics model), so `state_dict` of a policy contains a copy of the normaliser's
buffers; algorithms save the normaliser once on its own and the policy's weights next to it.

Two entropy bonuses are offered (`entropy(kind)`):

- "plain": the Gaussian's differential entropy, sum_d (log sigma_d + 0.5 log(2 pi e)).
- "limited": the reference code's idea of an entropy that stops rewarding sigma beyond about 2
  (actions are normalised to [-1, 1], so a wider Gaussian only adds clipped noise). We use the
  smooth bounded form, per action dim,
      0.5 log(2 pi e) + softmin(log sigma_d, log 2),   softmin(u, m) = m - softplus(beta (m - u)) / beta
  with beta = 4: it equals the plain entropy (slope ~1) for sigma well below 2, is smooth, and is
  bounded above by 0.5 log(2 pi e) + log 2, with slope sigmoid(beta (m - u)) falling to 0 as
  sigma grows past 2 (slope 0.94 at sigma = 1, 0.5 at sigma = 2, 0.06 at sigma = 4).
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from algos.common.normaliser import RunningNormaliser
from algos.nets import mlp

EntropyKind = Literal["plain", "limited"]
_HALF_LOG_2PI_E = 0.5 * math.log(2 * math.pi * math.e)
_HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)
LIMITED_ENTROPY_MAX_STD = 2.0
LIMITED_ENTROPY_SHARPNESS = 4.0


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
        self.mean_net = mlp([self.obs_dim, *hidden, act_dim], nn.Tanh, output_scale=0.01)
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

    def entropy(self, kind: EntropyKind = "plain") -> torch.Tensor:
        """Entropy bonus of the (state-independent) Gaussian, summed over action dims."""
        if kind == "plain":
            return (self.log_std + _HALF_LOG_2PI_E).sum()
        if kind == "limited":
            beta, cap = LIMITED_ENTROPY_SHARPNESS, math.log(LIMITED_ENTROPY_MAX_STD)
            soft_min = cap - F.softplus(beta * (cap - self.log_std)) / beta
            return (soft_min + _HALF_LOG_2PI_E).sum()
        raise ValueError(f"unknown entropy kind {kind!r}; valid: plain, limited")

    # --- acting -----------------------------------------------------------------------------
    @torch.no_grad()
    def sample(self, obs: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        mean = self(obs)
        noise = torch.randn(mean.shape, generator=generator, dtype=mean.dtype, device=mean.device)
        return mean + noise * self.log_std.exp()

    def numpy_actor(self) -> "NumpyActor":
        """A frozen numpy copy for stepping a real env one observation at a time: a torch
        forward costs ~30 us of dispatch per step, the numpy one a few us."""
        return NumpyActor(self)


class NumpyActor:
    """Snapshot of a `GaussianPolicy` (and its normaliser) evaluated with numpy."""

    def __init__(self, policy: GaussianPolicy) -> None:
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
