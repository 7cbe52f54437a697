"""State-value function V(s): normalised state -> 64 tanh -> 64 tanh -> 1, and its regression fit
(Adam lr 1e-3, 5 epochs of shuffled minibatches of 64, after the policy step).

The fit is 315 Adam steps on 64 samples per TRPO update (SLBO does 800 updates per stage), so it
is latency-bound: autograd and torch.optim.Adam cost ~450-700 us a step on one CPU thread, mostly
dispatch. `ValueFitter` does the same maths -- mean squared error, backprop through the tanh MLP,
Adam with torch's defaults -- in 14 kernels a step. `tests/test_trpo_parts.py` checks it against
autograd + torch.optim.Adam.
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


class _Minibatch:
    """Scratch buffers for one minibatch size: every hidden activation sits in the first columns
    of a buffer whose last column is one, so each layer is one matmul with its bias as the last
    row of its (in + 1, out) weight block; the transposed views are made once."""

    def __init__(self, rows: int, hidden: list[int]) -> None:
        self.pre = [torch.empty((rows, h)) for h in hidden]  # pre-activations, then their gradients
        self.act = [torch.ones((rows, h + 1)) for h in hidden]  # tanh(pre) and a column of ones
        self.act_t = [a.t() for a in self.act]
        self.tanh = [a[:, :-1] for a in self.act]
        self.out = torch.empty((rows, 1))


class ValueFitter:
    """Minibatch Adam regression of a tanh-MLP `ValueFunction` onto targets; keeps Adam's moment
    estimates between fits (as one persistent torch.optim.Adam would).

    A fit is 315 sequential Adam steps on 64 samples, so its cost is the number of kernels per
    step: the weights live in one flat vector as (in + 1, out) blocks [W^T; b] (inputs carry a
    column of ones), so a step is 14 kernels -- forward (3 matmuls, 2 tanh; the last matmul
    also subtracts the target and scales by the loss's 2/B), backward (5 matmuls, 2 tanh
    derivatives) and torch's fused Adam -- with no bias sums, broadcasts, transposes or
    allocations. Adam's state is saved in the parameter order of `value_fn` (`state_dict`)."""

    def __init__(
        self, value_fn: ValueFunction, lr: float = 1e-3, betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8
    ) -> None:
        self.linears = tanh_mlp.linear_layers(value_fn.net)
        self.layout = tanh_mlp.BlockLayout(self.linears)
        self.lr, self.betas, self.eps = lr, betas, eps
        self.exp_avg = torch.zeros(self.layout.size)  # in block layout
        self.exp_avg_sq = torch.zeros(self.layout.size)
        self.steps = 0
        self._buffers: dict[int, _Minibatch] = {}

    def _minibatch(self, rows: int) -> _Minibatch:
        if rows not in self._buffers:
            self._buffers[rows] = _Minibatch(rows, [lin.out_features for lin in self.linears[:-1]])
        return self._buffers[rows]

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
        params = [p for lin in self.linears for p in (lin.weight, lin.bias)]
        flat = self.layout.from_params(torch.cat([p.detach().reshape(-1) for p in params]))
        grad = torch.empty_like(flat)
        blocks, grad_blocks = self.layout.blocks(flat), self.layout.blocks(grad)
        # Backward through layer i + 1 multiplies by its weights without the bias row.
        weights_t = [b[:-1].t() for b in blocks[1:]]
        beta1, beta2 = self.betas
        step = torch.tensor(float(self.steps))  # Adam's step count, as the fused kernel wants it
        one = torch.tensor(1.0)  # adding a tensor skips wrapping a Python number (~1 us a step)
        n = obs_n.shape[0]
        x_all = torch.cat([obs_n, torch.ones(n, 1)], 1)
        targets = targets.reshape(-1, 1).float()
        last = len(blocks) - 1
        for _ in range(epochs):
            perm = torch.randperm(n, generator=generator)
            # Gather once per epoch; minibatches are then slices (views).
            x_epoch, y_epoch = x_all[perm], targets[perm]
            for start in range(0, n, batch_size):
                x, y = x_epoch[start : start + batch_size], y_epoch[start : start + batch_size]
                mb = self._minibatch(x.shape[0])
                # forward; the output layer returns d(mean (V - y)^2)/dV = (2/B)(V - y) directly
                h = x
                for i in range(last):
                    torch.tanh(torch.mm(h, blocks[i], out=mb.pre[i]), out=mb.tanh[i])
                    h = mb.act[i]
                scale = 2.0 / x.shape[0]
                g = torch.addmm(y, h, blocks[last], beta=-scale, alpha=scale, out=mb.out)
                # backward
                for i in range(last, 0, -1):
                    torch.mm(mb.act_t[i - 1], g, out=grad_blocks[i])
                    g = torch.ops.aten.tanh_backward(torch.mm(g, weights_t[i - 1], out=mb.pre[i - 1]), mb.tanh[i - 1],
                                                     grad_input=mb.pre[i - 1])
                torch.mm(x.t(), g, out=grad_blocks[0])
                # Adam: torch.optim.Adam(fused=True)'s kernel, one call for the whole vector
                step.add_(one)
                torch._fused_adam_([flat], [grad], [self.exp_avg], [self.exp_avg_sq], [], [step], lr=self.lr,
                                   beta1=beta1, beta2=beta2, weight_decay=0.0, eps=self.eps, amsgrad=False,
                                   maximize=False)
        # Counted in Python: a float32 step tensor stops counting exactly beyond 2**24 steps.
        self.steps += epochs * -(-n // batch_size)
        torch.nn.utils.vector_to_parameters(self.layout.to_params(flat), params)

    def state_dict(self) -> dict[str, Any]:
        """Adam's moments in the order of `value_fn.parameters()`."""
        return {"exp_avg": self.layout.to_params(self.exp_avg), "exp_avg_sq": self.layout.to_params(self.exp_avg_sq),
                "steps": self.steps}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.exp_avg.copy_(self.layout.from_params(state["exp_avg"]))
        self.exp_avg_sq.copy_(self.layout.from_params(state["exp_avg_sq"]))
        self.steps = int(state["steps"])
