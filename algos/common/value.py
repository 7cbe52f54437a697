"""State-value function V(s): normalised state -> 64 tanh -> 64 tanh -> 1, and its regression fit
(Adam lr 1e-3, 5 epochs of shuffled minibatches of 64, after the policy step).

The fit is 315 Adam steps on 64 samples per TRPO update (SLBO does 800 updates per stage), so it
is latency-bound: autograd and torch.optim.Adam cost ~450-700 us a step on one CPU thread, mostly
dispatch. `ValueFitter` does the same maths -- mean squared error, backprop through the tanh MLP,
Adam with torch's defaults -- in 14 kernels a step, and `CompiledValueFitter` the whole fit in one
compiled call (about 4x faster again; `compiled.py`). `tests/test_kernels.py` checks both against
autograd + torch.optim.Adam (`PlainValueFitter`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

from algos.common import compiled, tanh_mlp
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
    """Scratch buffers for one minibatch size, feature-major: layer i's input is (in + 1, B) with
    a last row of ones, so each layer is one matmul with its bias as the last row of its
    (in + 1, out) weight block, and every tanh and its derivative runs on contiguous rows."""

    def __init__(self, rows: int, hidden: list[int]) -> None:
        self.act_t = [torch.ones((h + 1, rows)) for h in hidden]  # tanh activations, then a row of ones
        self.tanh_t = [a[:-1] for a in self.act_t]
        self.grad_t = [torch.empty((h, rows)) for h in hidden]  # gradients of the pre-activations
        self.out_t = torch.empty((1, rows))


class PlainValueFitter:
    """The plain twin of `ValueFitter`: the same fit (mean squared error, the same shuffled
    minibatches, Adam with torch's defaults) by autograd and `torch.optim.Adam`, for any value
    network; the same `state_dict` layout, so a run may switch between the two."""

    def __init__(
        self, value_fn: ValueFunction, lr: float = 1e-3, betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8
    ) -> None:
        self.value_fn = value_fn
        self.params = list(value_fn.net.parameters())
        self.optimiser = torch.optim.Adam(self.params, lr=lr, betas=betas, eps=eps)
        self.steps = 0

    def fit(
        self,
        obs_n: torch.Tensor,
        targets: torch.Tensor,
        epochs: int = 5,
        batch_size: int = 64,
        generator: torch.Generator | None = None,
        drop_last: bool = False,
    ) -> None:
        n = obs_n.shape[0]
        targets = targets.reshape(-1).float()
        for _ in range(epochs):
            perm = torch.randperm(n, generator=generator)
            for idx in perm.split(batch_size):
                if drop_last and idx.numel() < batch_size:
                    break
                loss = (self.value_fn.value_normalised(obs_n[idx]) - targets[idx]).pow(2).mean()
                self.optimiser.zero_grad(set_to_none=True)
                loss.backward()
                self.optimiser.step()
                self.steps += 1

    def state_dict(self) -> dict[str, Any]:
        state = [self.optimiser.state.get(p, {}) for p in self.params]

        def flat(key: str) -> torch.Tensor:
            return torch.cat([s[key].reshape(-1) if key in s else torch.zeros(p.numel()) for s, p in zip(state, self.params)])

        return {"exp_avg": flat("exp_avg"), "exp_avg_sq": flat("exp_avg_sq"), "steps": self.steps}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.steps = int(state["steps"])
        offset = 0
        for p in self.params:
            k = p.numel()
            self.optimiser.state[p] = {
                "step": torch.tensor(float(self.steps)),
                "exp_avg": state["exp_avg"][offset : offset + k].view_as(p).clone(),
                "exp_avg_sq": state["exp_avg_sq"][offset : offset + k].view_as(p).clone(),
            }
            offset += k


class ValueFitter:
    """Minibatch Adam regression of a tanh-MLP `ValueFunction` onto targets; keeps Adam's moment
    estimates between fits (as one persistent torch.optim.Adam would).

    A fit is 315 sequential Adam steps on 64 samples, so its cost is the number of kernels per
    step: the weights live in one flat vector as (in + 1, out) blocks [W^T; b] (`tanh_mlp`'s
    layout) and activations are feature-major with a row of ones, so a step is 14 kernels --
    forward (3 matmuls, 2 tanh; the last matmul also subtracts the target and scales by the
    loss's 2/B), backward (5 matmuls, 2 tanh derivatives), the step count and torch's fused Adam
    -- with no bias sums, broadcasts, copies or allocations. Adam's state is saved in the
    parameter order of `value_fn` (`state_dict`)."""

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
        drop_last: bool = False,
    ) -> None:
        """Fit V(obs_n) to targets; `obs_n` is already normalised (the normaliser does not move).
        `drop_last`: skip each epoch's last, partial minibatch (the reference's iterator)."""
        params = [p for lin in self.linears for p in (lin.weight, lin.bias)]
        flat = self.layout.from_params(torch.cat([p.detach().reshape(-1) for p in params]))
        grad = torch.empty_like(flat)
        blocks, grad_blocks = self.layout.blocks(flat), self.layout.blocks(grad)
        blocks_t = [b.t() for b in blocks]
        weights_t = [b[:-1] for b in blocks]  # W^T (in, out): backward through a layer multiplies by it
        beta1, beta2 = self.betas
        step = torch.tensor(float(self.steps))  # Adam's step count, as the fused kernel wants it
        one = torch.tensor(1.0)  # adding a tensor skips wrapping a Python number (~1 us a step)
        n = obs_n.shape[0]
        x_all = torch.cat([obs_n, torch.ones(n, 1)], 1)
        targets = targets.reshape(-1).float()
        last = len(blocks) - 1
        for _ in range(epochs):
            perm = torch.randperm(n, generator=generator)
            # Gather once per epoch, feature-major; minibatches are column slices made in one call.
            xs = x_all[perm].t().contiguous().split(batch_size, 1)
            ys = targets[perm][None].split(batch_size, 1)
            if drop_last and n % batch_size:
                xs, ys = xs[:-1], ys[:-1]
            for x_t, y_t in zip(xs, ys):
                mb = self._minibatch(x_t.shape[1])
                # forward; the output layer returns d(mean (V - y)^2)/dV = (2/B)(V - y) directly
                h_t = x_t
                for i in range(last):
                    torch.mm(blocks_t[i], h_t, out=mb.tanh_t[i]).tanh_()
                    h_t = mb.act_t[i]
                scale = 2.0 / x_t.shape[1]
                g_t = torch.addmm(y_t, blocks_t[last], h_t, beta=-scale, alpha=scale, out=mb.out_t)
                # backward
                for i in range(last, 0, -1):
                    torch.mm(mb.act_t[i - 1], g_t.t(), out=grad_blocks[i])
                    g_t = torch.ops.aten.tanh_backward(
                        torch.mm(weights_t[i], g_t, out=mb.grad_t[i - 1]), mb.tanh_t[i - 1], grad_input=mb.grad_t[i - 1]
                    )
                torch.mm(x_t, g_t.t(), out=grad_blocks[0])
                # Adam: torch.optim.Adam(fused=True)'s kernel, one call for the whole vector
                step.add_(one)
                torch._fused_adam_(
                    [flat],
                    [grad],
                    [self.exp_avg],
                    [self.exp_avg_sq],
                    [],
                    [step],
                    lr=self.lr,
                    beta1=beta1,
                    beta2=beta2,
                    weight_decay=0.0,
                    eps=self.eps,
                    amsgrad=False,
                    maximize=False,
                )
        # Counted in Python: a float32 step tensor stops counting exactly beyond 2**24 steps.
        self.steps += epochs * (n // batch_size if drop_last else -(-n // batch_size))
        torch.nn.utils.vector_to_parameters(self.layout.to_params(flat), params)

    def state_dict(self) -> dict[str, Any]:
        """Adam's moments in the order of `value_fn.parameters()`."""
        return {
            "exp_avg": self.layout.to_params(self.exp_avg),
            "exp_avg_sq": self.layout.to_params(self.exp_avg_sq),
            "steps": self.steps,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.exp_avg.copy_(self.layout.from_params(state["exp_avg"]))
        self.exp_avg_sq.copy_(self.layout.from_params(state["exp_avg_sq"]))
        self.steps = int(state["steps"])


class CompiledValueFitter(ValueFitter):
    """`ValueFitter`'s fit as one compiled call (`compiled.value_fit`): the same minibatches (one
    `randperm` per epoch from the same generator), the same loss and Adam, BLAS for the products
    and compiled loops between them. The same state as `ValueFitter`, so either continues the other."""

    def __init__(
        self, value_fn: ValueFunction, lr: float = 1e-3, betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8
    ) -> None:
        super().__init__(value_fn, lr, betas, eps)
        self.shapes = np.array(self.layout.shapes, dtype=np.int64)
        self.offsets = np.cumsum([0] + [r * c for r, c in self.layout.shapes[:-1]]).astype(np.int64)

    @torch.no_grad()
    def fit(
        self,
        obs_n: torch.Tensor,
        targets: torch.Tensor,
        epochs: int = 5,
        batch_size: int = 64,
        generator: torch.Generator | None = None,
        drop_last: bool = False,
    ) -> None:
        params = [p for lin in self.linears for p in (lin.weight, lin.bias)]
        flat = self.layout.from_params(torch.cat([p.detach().reshape(-1) for p in params]))
        n = obs_n.shape[0]
        perms = torch.stack([torch.randperm(n, generator=generator) for _ in range(epochs)]).numpy()
        x_all = torch.cat([obs_n.float(), torch.ones(n, 1)], 1).numpy()
        self.steps = compiled.value_fit(
            flat.numpy(),
            np.empty(self.layout.size, np.float32),
            self.exp_avg.numpy(),
            self.exp_avg_sq.numpy(),
            x_all,
            np.ascontiguousarray(targets.reshape(-1).float().numpy()),
            perms,
            batch_size,
            drop_last,
            self.shapes,
            self.offsets,
            self.lr,
            self.betas,
            self.eps,
            self.steps,
        )
        torch.nn.utils.vector_to_parameters(self.layout.to_params(flat), params)


def make_value_fitter(value_fn: ValueFunction, lr: float, kernels: str = "fast") -> ValueFitter | PlainValueFitter:
    """The compiled fit for a Linear/Tanh value network (the PyTorch hand-written one where numba
    cannot run), else (or with kernels='plain') the plain one."""
    if kernels == "plain":
        return PlainValueFitter(value_fn, lr=lr)
    try:
        if compiled.available():
            return CompiledValueFitter(value_fn, lr=lr)
        compiled.note_unavailable()
        return ValueFitter(value_fn, lr=lr)
    except TypeError as e:
        raise TypeError(f"{e}; the value network is not Linear/Tanh: set kernels=plain") from None
