"""Hand-written derivatives of a tanh MLP (`algos.nets.mlp`): forward with saved layer inputs,
reverse mode (J^T u) and forward mode (J v) with respect to the weights.

Why by hand: TRPO's Fisher-vector products and the value fit run ~330 times per update on small
networks, where autograd's graph building and dispatch cost several times the arithmetic
(a double-backward Fisher product ~3.8 ms against ~1 ms here; an autograd+Adam value step ~500 us
against ~120 us). Tests compare every function with autograd.
"""

from __future__ import annotations

import torch
from torch import nn


def linear_layers(net: nn.Sequential) -> list[nn.Linear]:
    """The Linear layers of a tanh MLP; refuses any other architecture."""
    if not all(isinstance(m, (nn.Linear, nn.Tanh)) for m in net):
        raise TypeError("hand-written derivatives support Linear/Tanh MLPs only")
    return [m for m in net if isinstance(m, nn.Linear)]


def forward(weights: list[torch.Tensor], biases: list[torch.Tensor], x: torch.Tensor) -> tuple[list[torch.Tensor], torch.Tensor]:
    """(inputs of every layer, output): inputs[0] = x, inputs[i] = tanh activations."""
    inputs = [x]
    for w, b in zip(weights[:-1], biases[:-1]):
        inputs.append(torch.tanh(torch.addmm(b, inputs[-1], w.t())))
    return inputs, torch.addmm(biases[-1], inputs[-1], weights[-1].t())


def vjp(
    weights: list[torch.Tensor],
    inputs: list[torch.Tensor],
    grad_out: torch.Tensor,
    grad_w: list[torch.Tensor],
    grad_b: list[torch.Tensor],
) -> None:
    """Write d(sum(grad_out * output))/d(weights, biases) into grad_w / grad_b (J^T u)."""
    g = grad_out
    for i in range(len(weights) - 1, -1, -1):
        torch.mm(g.t(), inputs[i], out=grad_w[i])
        torch.sum(g, 0, out=grad_b[i])
        if i > 0:
            g = torch.ops.aten.tanh_backward(g @ weights[i], inputs[i])


def jvp(
    weights: list[torch.Tensor],
    inputs: list[torch.Tensor],
    tangent_w: list[torch.Tensor],
    tangent_b: list[torch.Tensor],
) -> torch.Tensor:
    """Directional derivative of the output along (tangent_w, tangent_b) (J v), at the point
    whose layer inputs `forward` saved."""
    d_out = torch.addmm(tangent_b[0], inputs[0], tangent_w[0].t())
    for i in range(1, len(weights)):
        d_in = torch.ops.aten.tanh_backward(d_out, inputs[i])  # through the tanh before layer i
        d_out = torch.addmm(tangent_b[i], inputs[i], tangent_w[i].t()).addmm_(d_in, weights[i].t())
    return d_out


def split_flat(flat: torch.Tensor, linears: list[nn.Linear]) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """Views of a flat vector laid out like [w0, b0, w1, b1, ...] (the order of net.parameters())."""
    ws, bs, offset = [], [], 0
    for lin in linears:
        for shape, dest in ((lin.weight.shape, ws), (lin.bias.shape, bs)):
            n = shape.numel()
            dest.append(flat[offset : offset + n].view(shape))
            offset += n
    return ws, bs
