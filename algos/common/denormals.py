"""Denormal floats flushed to zero while learning.

Denormals (Adam's second moments of tiny gradients, products with near-zero weights) cost x86
CPUs many times more per operation than normal floats: SAC's optimiser step took 4x longer
without the flush. TensorFlow, which the SLBO reference ran on, flushes them by default.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch


@contextlib.contextmanager
def flush_denormals() -> Iterator[None]:
    """Flush denormals to zero inside the block; torch's default (off) again after it."""
    torch.set_flush_denormal(True)
    try:
        yield
    finally:
        torch.set_flush_denormal(False)
