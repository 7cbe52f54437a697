"""State-value function V(s): normalised state -> 64 tanh -> 64 tanh -> 1, and its regression fit
(Adam lr 1e-3, 5 epochs of shuffled minibatches of 64, after the policy step).

The fit is 315 Adam steps on 64 samples per TRPO update (SLBO does 800 updates per stage), so it
is latency-bound: autograd and torch.optim.Adam cost ~450-700 us a step on one CPU thread, mostly
dispatch. `ValueFitter` does the same maths -- mean squared error, backprop through the tanh MLP
(`tanh_mlp`), Adam with torch's defaults -- with ~30 tensor ops a step on one flat parameter
vector, ~4x faster. `tests/test_trpo_parts.py` checks it against autograd + torch.optim.Adam.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from algos.common import tanh_mlp
from algos.common.normaliser import RunningNormaliser
from algos.nets import mlp


class ValueFunction(nn.Module):
    def __init__(self, normaliser: RunningNormaliser, hidden: tuple[int, ...] = (64, 64)) -> None:
        super().__init__()
        self.normaliser = normaliser
        self.net = mlp([normaliser.dim, *hidden, 1], nn.Tanh, output_scale=1.0)

    def value_normalised(self, obs_n: torch.Tensor) -> torch.Tensor:
        return self.net(obs_n).squeeze(-1)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.value_normalised(self.normaliser(obs))


class ValueFitter:
    """Minibatch Adam regression of a tanh-MLP `ValueFunction` onto targets; keeps Adam's moment
    estimates between fits (as one persistent torch.optim.Adam would)."""

    def __init__(
        self, value_fn: ValueFunction, lr: float = 1e-3, betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8
    ) -> None:
        self.linears = tanh_mlp.linear_layers(value_fn.net)
        self.params = [p for lin in self.linears for p in (lin.weight, lin.bias)]
        self.lr, self.betas, self.eps = lr, betas, eps
        n = sum(p.numel() for p in self.params)
        self.exp_avg = torch.zeros(n)
        self.exp_avg_sq = torch.zeros(n)
        self.steps = 0

    @torch.no_grad()
    def fit(
        self,
        obs_n: torch.Tensor,
        targets: torch.Tensor,
        epochs: int = 5,
        batch_size: int = 64,
        generator: torch.Generator | None = None,
    ) -> None:
        """Fit V(obs_n) to targets; `obs_n` is already normalised (the normaliser does not move)."""
        # Work on one flat copy of the weights so Adam is a handful of ops on one vector.
        flat = torch.cat([p.reshape(-1) for p in self.params])
        grad = torch.empty_like(flat)
        weights, biases = tanh_mlp.split_flat(flat, self.linears)
        grad_w, grad_b = tanh_mlp.split_flat(grad, self.linears)
        beta1, beta2 = self.betas
        step = torch.tensor(float(self.steps))  # Adam's step count, as the fused kernel wants it
        n = obs_n.shape[0]
        targets = targets.reshape(-1, 1)
        for _ in range(epochs):
            perm = torch.randperm(n, generator=generator)
            # Gather once per epoch; minibatches are then slices (views).
            x_epoch, y_epoch = obs_n[perm], targets[perm]
            for start in range(0, n, batch_size):
                x, y = x_epoch[start : start + batch_size], y_epoch[start : start + batch_size]
                inputs, out = tanh_mlp.forward(weights, biases, x)
                # gradient of mean((out - y)^2)
                tanh_mlp.vjp(weights, inputs, (out - y).mul_(2.0 / x.shape[0]), grad_w, grad_b)
                # Adam: torch.optim.Adam(fused=True)'s kernel, one call for the whole vector
                step.add_(1.0)
                torch._fused_adam_([flat], [grad], [self.exp_avg], [self.exp_avg_sq], [], [step], lr=self.lr,
                                   beta1=beta1, beta2=beta2, weight_decay=0.0, eps=self.eps, amsgrad=False,
                                   maximize=False)
        # Counted in Python: a float32 step tensor stops counting exactly beyond 2**24 steps.
        self.steps += epochs * -(-n // batch_size)
        torch.nn.utils.vector_to_parameters(flat, self.params)

    def state_dict(self) -> dict[str, Any]:
        return {"exp_avg": self.exp_avg.clone(), "exp_avg_sq": self.exp_avg_sq.clone(), "steps": self.steps}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.exp_avg.copy_(state["exp_avg"])
        self.exp_avg_sq.copy_(state["exp_avg_sq"])
        self.steps = int(state["steps"])
