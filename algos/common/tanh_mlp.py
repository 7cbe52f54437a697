"""Hand-written derivatives of a tanh MLP (`algos.nets.mlp`) with respect to its weights: forward
with saved layer inputs, reverse mode (J^T u) and forward mode (J v).

Why by hand: TRPO's Fisher-vector products and the value fit run ~330 times per update on small
networks, where autograd's graph building and dispatch cost several times the arithmetic
(a double-backward Fisher product ~3.8 ms against ~1 ms here; an autograd+Adam value step ~500 us
against ~70 us). Tests compare every function with autograd.

Layout: layer i's weight W (out, in) and bias b (out) are one (in + 1, out) block [W^T; b], and
every saved layer input carries a trailing column of ones, so a layer, its forward-mode
derivative and its weight gradient (bias included) are each one plain matmul: no broadcast bias
copies, bias sums or transposed copies. `BlockLayout` maps flat vectors between this layout and
the order of `net.parameters()`.

Two things make the same maths faster on a CPU: the tanh of a large batch is the compiled one
(`compiled.tanh`, where numba runs), and a narrow output layer (a few action dims) is multiplied
transposed, the shape MKL is fast at (`NARROW`).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

from algos.common import compiled

# Below this many elements a compiled call's fixed cost outweighs its faster tanh.
COMPILED_TANH_MIN = 4096
# MKL multiplies a tall matrix by a narrow one (an output layer of a few action dims) slowly:
# 4000 x 33 by 33 x 6 takes 240 us, the same product transposed (6 x 33 by 33 x 4000) 56 us.
NARROW = 12


def _narrow(cols: int) -> bool:
    return 1 < cols <= NARROW


def mm(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """a @ b; for a narrow b as (b^T a^T)^T (a transposed view)."""
    return torch.mm(b.t(), a.t()).t() if _narrow(b.shape[1]) else torch.mm(a, b)


def mm_t_into(a: torch.Tensor, g: torch.Tensor, out: torch.Tensor) -> None:
    """out = a^T @ g (a weight gradient); for a narrow g as (g^T a)^T."""
    if _narrow(g.shape[1]):
        out.copy_(torch.mm(g.t(), a).t())
    else:
        torch.mm(a.t(), g, out=out)


def linear_layers(net: nn.Sequential) -> list[nn.Linear]:
    """The Linear layers of a tanh MLP; refuses any other architecture."""
    if not all(isinstance(m, (nn.Linear, nn.Tanh)) for m in net):
        raise TypeError("hand-written derivatives support Linear/Tanh MLPs only")
    return [m for m in net if isinstance(m, nn.Linear)]


class BlockLayout:
    """Flat vectors of an MLP's parameters as consecutive (in + 1, out) blocks [W^T; b]."""

    def __init__(self, linears: list[nn.Linear]) -> None:
        self.shapes = [(lin.in_features + 1, lin.out_features) for lin in linears]
        # index[k] = position in the parameters() order of block-layout element k
        index, offset = [], 0
        for lin in linears:
            n_in, n_out = lin.in_features, lin.out_features
            weight = torch.arange(n_out * n_in).view(n_out, n_in) + offset  # W[o, i]
            bias = torch.arange(n_out) + offset + n_out * n_in
            index.append(torch.cat([weight.t(), bias[None]]).reshape(-1))
            offset += n_out * (n_in + 1)
        self.index = torch.cat(index)
        self.size = offset

    def from_params(self, flat: torch.Tensor) -> torch.Tensor:
        """parameters() order -> block layout (a gather)."""
        return flat[self.index]

    def to_params(self, blocks_flat: torch.Tensor) -> torch.Tensor:
        """Block layout -> parameters() order."""
        out = torch.empty_like(blocks_flat)
        out[self.index] = blocks_flat
        return out

    def blocks(self, flat: torch.Tensor) -> list[torch.Tensor]:
        """(in + 1, out) views of a flat vector in block layout."""
        views, offset = [], 0
        for rows, cols in self.shapes:
            views.append(flat[offset : offset + rows * cols].view(rows, cols))
            offset += rows * cols
        return views


class Saved(NamedTuple):
    """What `forward` keeps for the derivatives at one batch of inputs."""

    inputs: list[torch.Tensor]  # layer i's input with a column of ones: (N, in_i + 1)
    slopes: list[torch.Tensor]  # tanh'(pre-activation) = 1 - tanh^2 before layer i (i >= 1): (N, in_i)


def with_ones(x: torch.Tensor) -> torch.Tensor:
    return torch.cat([x, x.new_ones(x.shape[0], 1)], 1)


def _compiled_tanh(x: torch.Tensor) -> bool:
    return (
        x.numel() >= COMPILED_TANH_MIN
        and x.dtype == torch.float32
        and x.is_contiguous()
        and not x.requires_grad
        and compiled.available()
    )


def tanh_(x: torch.Tensor) -> torch.Tensor:
    """x = tanh(x) in place: the compiled tanh (`compiled.tanh`, 8x torch's here) on a large
    contiguous float32 tensor where numba runs, else torch's."""
    if _compiled_tanh(x):
        compiled.tanh_inplace(x.view(-1).numpy())
        return x
    return x.tanh_()


def tanh_with_slope(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(tanh(x), 1 - tanh(x)^2), the first in place of x."""
    if _compiled_tanh(x):
        slope = torch.empty_like(x)
        compiled.tanh_and_slope(x.view(-1).numpy(), slope.view(-1).numpy())
        return x, slope
    h = x.tanh_()
    return h, 1.0 - h * h


def evaluate(net: nn.Sequential, x: torch.Tensor) -> torch.Tensor:
    """net(x) for a Linear/Tanh MLP, without autograd, through `tanh_`."""
    with torch.no_grad():
        for m in net:
            if not isinstance(m, nn.Linear):
                x = tanh_(x)
            elif _narrow(m.out_features):
                x = torch.addmm(m.bias[:, None], m.weight, x.t()).t()
            else:
                x = torch.addmm(m.bias, x, m.weight.t())
    return x


def forward(blocks: list[torch.Tensor], x: torch.Tensor) -> tuple[Saved, torch.Tensor]:
    """(saved layer inputs and tanh slopes, output) of the MLP at x."""
    inputs, slopes = [with_ones(x)], []
    for block in blocks[:-1]:
        h, slope = tanh_with_slope(inputs[-1] @ block)
        inputs.append(with_ones(h))
        slopes.append(slope)
    return Saved(inputs, slopes), mm(inputs[-1], blocks[-1])


def vjp(blocks: list[torch.Tensor], saved: Saved, grad_out: torch.Tensor, grad_blocks: list[torch.Tensor]) -> None:
    """Write d(sum(grad_out * output))/d(blocks) into grad_blocks (J^T u)."""
    g = grad_out
    for i in range(len(blocks) - 1, -1, -1):
        mm_t_into(saved.inputs[i], g, grad_blocks[i])
        if i > 0:
            g = torch.mm(g, blocks[i][:-1].t()).mul_(saved.slopes[i - 1])


def jvp(blocks: list[torch.Tensor], saved: Saved, tangent_blocks: list[torch.Tensor]) -> torch.Tensor:
    """Directional derivative of the output along tangent_blocks (J v), at the saved point."""
    d_out = mm(saved.inputs[0], tangent_blocks[0])
    for i in range(1, len(blocks)):
        d_in = d_out.mul_(saved.slopes[i - 1])  # through the tanh before layer i
        if _narrow(blocks[i].shape[1]):  # transposed: see NARROW
            d_out = torch.mm(tangent_blocks[i].t(), saved.inputs[i].t()).addmm_(blocks[i][:-1].t(), d_in.t()).t()
        else:
            d_out = torch.mm(saved.inputs[i], tangent_blocks[i]).addmm_(d_in, blocks[i][:-1])
    return d_out
