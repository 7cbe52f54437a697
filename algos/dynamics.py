"""The learned dynamics model of SLBO and its multi-step loss, as the reference code has them.

f(s, a): [normalised s, clip(a, -1, 1)] -> 500 ReLU -> 500 ReLU -> normalised state difference Δ_n;
ŝ' = s + Δ_n·σ_Δ + μ_Δ with the *raw* σ_Δ (a dimension that never changed in the data never changes
in a prediction), then clipped to [-100, 100] in normalised state units (normalise, clip,
un-normalise). Every layer's weights are truncated-normal with std 1e-5 and biases 0, so the model
starts by predicting the mean difference. Deterministic, one network (no ensemble).

Multi-step loss over windows of H consecutive real transitions: ŝ_0 = s_0, ŝ_{i+1} = f(ŝ_i, a_i);
error_i = ((ŝ_{i+1} − ŝ_i) − (s'_i − s_i)) / max(σ_Δ, 1e-6), the predicted difference against the
true one; where a real transition ended an episode, the next ŝ is reset to the real state.
Loss = mean over windows of (1/H)·Σ_i criterion(error_i).
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import nn

from algos.common.normaliser import RunningNormaliser
from algos.nets import mlp

PREDICTION_CLIP = 100.0  # |normalised predicted state| <= 100 (the reference's clip)
LOSS_STD_FLOOR = 1e-6  # the multi-step loss divides errors by max(σ_Δ, 1e-6) (the reference's floor)
INIT_STD = 1e-5  # truncated-normal std of every layer's initial weights

Criterion = Literal["l2", "squared", "l1"]


def criterion_of(error: torch.Tensor, criterion: Criterion) -> torch.Tensor:
    """Per-sample loss of an error (..., d) in σ_Δ units.

    l2: the ℓ2 norm, as the root-mean-square over dimensions (the reference code's form: ‖e‖/√d);
    squared: the squared ℓ2 norm, as the mean square over dimensions (SLBO-MSE);
    l1: mean absolute error over dimensions.
    """
    if criterion == "l2":
        return error.pow(2).mean(-1).add(1e-12).sqrt()
    if criterion == "squared":
        return error.pow(2).mean(-1)
    if criterion == "l1":
        return error.abs().mean(-1)
    raise ValueError(f"unknown model loss {criterion!r}; valid: l2, squared, l1")


def truncated_normal_(weight: torch.Tensor, std: float) -> torch.Tensor:
    """TensorFlow's truncated_normal_initializer: N(0, std²) redrawn outside ±2 std."""
    return nn.init.trunc_normal_(weight, mean=0.0, std=std, a=-2.0 * std, b=2.0 * std)


class DynamicsModel(nn.Module):
    def __init__(self, state_normaliser: RunningNormaliser, act_dim: int, hidden: tuple[int, ...] = (500, 500)):
        super().__init__()
        self.state_normaliser = state_normaliser  # shared with policy and value function
        self.diff_normaliser = RunningNormaliser(state_normaliser.dim)  # of s' − s; owned here
        self.net = mlp([state_normaliser.dim + act_dim, *hidden, state_normaliser.dim], nn.ReLU)
        for layer in self.net:
            if isinstance(layer, nn.Linear):
                truncated_normal_(layer.weight.data, INIT_STD)
                nn.init.zeros_(layer.bias)

    def normalised_difference(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        x = torch.cat([self.state_normaliser(obs), actions.clamp(-1.0, 1.0)], dim=-1)
        return self.net(x)

    def forward(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Predicted next state (raw units), clipped to ±100 in normalised state units."""
        predicted = obs + self.diff_normaliser.unnormalise(self.normalised_difference(obs, actions))
        norm = self.state_normaliser
        return norm.unnormalise(norm(predicted).clamp(-PREDICTION_CLIP, PREDICTION_CLIP))

    def multi_step_loss(
        self, obs: torch.Tensor, actions: torch.Tensor, next_obs: torch.Tensor, ends: torch.Tensor, criterion: Criterion = "l2"
    ) -> torch.Tensor:
        """Windows (B, H, ·): obs, actions, next_obs, and `ends` (B, H) where a real episode ended."""
        horizon = obs.shape[1]
        scale = self.diff_normaliser.raw_std.clamp_min(LOSS_STD_FLOOR).to(obs.dtype)
        s_hat = obs[:, 0]
        total = obs.new_zeros(obs.shape[0])
        for i in range(horizon):
            predicted = self(s_hat, actions[:, i])
            error = ((predicted - s_hat) - (next_obs[:, i] - obs[:, i])) / scale
            total = total + criterion_of(error, criterion)
            if i + 1 < horizon:
                s_hat = torch.where(ends[:, i : i + 1], obs[:, i + 1], predicted)
        return (total / horizon).mean()


class ModelTrainer:
    """Adam (lr 1e-3) with an L2 weight penalty (1e-5) and gradient-norm clipping (2.0)."""

    def __init__(
        self,
        model: DynamicsModel,
        lr: float = 1e-3,
        weight_decay: float = 1e-5,
        grad_clip: float = 2.0,
        criterion: Criterion = "l2",
    ) -> None:
        self.model = model
        self.criterion = criterion
        self.grad_clip = grad_clip
        # The fused kernel: one pass over the 270k parameters instead of ~10 (1.1 -> 0.4 ms a step).
        fused = next(model.net.parameters()).device.type in ("cpu", "cuda")
        self.optimiser = torch.optim.Adam(model.net.parameters(), lr=lr, weight_decay=weight_decay, fused=fused)

    def step(self, windows: tuple[torch.Tensor, ...]) -> float:
        loss = self.model.multi_step_loss(*windows, criterion=self.criterion)
        self.optimiser.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(self.model.net.parameters(), self.grad_clip)
        self.optimiser.step()
        return loss.item()

    @torch.no_grad()
    def loss(self, windows: tuple[torch.Tensor, ...]) -> float:
        return self.model.multi_step_loss(*windows, criterion=self.criterion).item()
