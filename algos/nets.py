"""Small MLP builders shared by the algorithms."""

from __future__ import annotations

import math

from torch import nn


def mlp(sizes: list[int], activation: type[nn.Module] = nn.Tanh, output_scale: float = 1.0) -> nn.Sequential:
    """Linear layers of `sizes` with `activation` between them; orthogonal init, zero biases,
    the output layer's weights scaled by `output_scale` (0.01 for policy means)."""
    layers: list[nn.Module] = []
    for i, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:])):
        linear = nn.Linear(n_in, n_out)
        last = i == len(sizes) - 2
        nn.init.orthogonal_(linear.weight, gain=output_scale if last else math.sqrt(2))
        nn.init.zeros_(linear.bias)
        layers.append(linear)
        if not last:
            layers.append(activation())
    return nn.Sequential(*layers)
