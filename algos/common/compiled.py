"""Compiled kernels (numba) for the loops PyTorch runs one small kernel at a time.

A value fit is 315 sequential Adam steps on 64 samples; in PyTorch each step is 14 kernel
launches whose dispatch costs more than their arithmetic. Here the whole fit is one compiled call:
the matrix products go to BLAS (numba's `np.dot`, scipy's OpenBLAS), everything between them --
the tanh, its derivative, the loss gradient, Adam -- is compiled loops over contiguous rows.

numba installs as a wheel with its own LLVM, so nothing here needs a C compiler. Where numba or
its BLAS cannot be loaded, `available()` is False, the PyTorch fast path runs instead and
`note_unavailable()` prints one line saying so. Compiled functions are cached on disk
(numba's `cache=True`) after their first compilation, which takes a few seconds.

BLAS threads follow torch's (`torch.get_num_threads()`, which the harness sets per worker), via
threadpoolctl, the first time a kernel runs in a process.

The tanh is a rational approximation (Eigen's for float32: a degree-13 odd polynomial over a
degree-6 even one, on [-9, 9]), within 6 units in the last place of the exact tanh, where
`torch.tanh` is within 2: the results differ from the PyTorch paths at float rounding.
"""

from __future__ import annotations

import sys

import numpy as np

try:
    import numba
    import threadpoolctl
except ImportError as e:  # pragma: no cover - the dependency is installed by pyproject
    numba = None
    _IMPORT_ERROR: str | None = str(e)
else:
    _IMPORT_ERROR = None

_state: dict[str, object] = {}


def _njit(**options):
    """numba.njit with this module's options: IEEE semantics but for reassociation and
    contraction into FMAs (lets reductions vectorise), numpy's error model (a division by zero
    gives inf, not an exception: no branch in the loops), cached on disk."""

    def wrap(fn):
        if numba is None:
            return fn
        return numba.njit(fastmath={"reassoc", "contract", "nsz", "arcp"}, error_model="numpy", cache=True, **options)(fn)

    return wrap


# --- elementwise ------------------------------------------------------------------------------
@_njit(inline="always")
def tanh(x):
    """tanh for float32 (Eigen's rational approximation; within 6 ulp), vectorisable."""
    c = np.float32(9.0)
    x = c if x > c else x
    x = -c if x < -c else x
    x2 = x * x
    p = x2 * np.float32(-2.76076847742355e-16) + np.float32(2.00018790482477e-13)
    p = x2 * p + np.float32(-8.60467152213735e-11)
    p = x2 * p + np.float32(5.12229709037114e-08)
    p = x2 * p + np.float32(1.48572235717979e-05)
    p = x2 * p + np.float32(6.37261928875436e-04)
    p = x2 * p + np.float32(4.89352455891786e-03)
    p = x * p
    q = x2 * np.float32(1.19825839466702e-06) + np.float32(1.18534705686654e-04)
    q = x2 * q + np.float32(2.26843463243900e-03)
    q = x2 * q + np.float32(4.89352518554385e-03)
    return p / q


@_njit()
def tanh_inplace(x):
    """x = tanh(x) over a flat float32 array (one array: a separate output that may alias the
    input would keep LLVM from vectorising the loop)."""
    for i in range(x.size):
        x[i] = tanh(x[i])


@_njit()
def tanh_and_slope(x, slope):
    """x = tanh(x) in place and slope = 1 - tanh(x)^2, over flat float32 arrays."""
    one = np.float32(1.0)
    for i in range(x.size):
        h = tanh(x[i])
        x[i] = h
        slope[i] = one - h * h


@_njit(inline="always")
def _adam(flat, grad, exp_avg, exp_avg_sq, lr, beta1, beta2, eps, step):
    """One Adam step in place, torch.optim.Adam's formula (step counted from 1)."""
    bias_correction1 = 1.0 - beta1**step
    bias_correction2_sqrt = np.float32(np.sqrt(1.0 - beta2**step))
    step_size = np.float32(lr / bias_correction1)
    b1, b2, e = np.float32(beta1), np.float32(beta2), np.float32(eps)
    one = np.float32(1.0)
    for i in range(flat.size):
        g = grad[i]
        m = exp_avg[i] + (one - b1) * (g - exp_avg[i])
        v = b2 * exp_avg_sq[i] + (one - b2) * g * g
        exp_avg[i], exp_avg_sq[i] = m, v
        flat[i] -= step_size * m / (np.sqrt(v) / bias_correction2_sqrt + e)


# --- the value fit ------------------------------------------------------------------------------
@_njit()
def _value_fit(
    flat, grad, exp_avg, exp_avg_sq, x_all, targets, perms, batch_size, drop_last, shapes, offsets, lr, beta1, beta2, eps, step
):
    """Minibatch Adam regression of a tanh MLP onto targets, every epoch's minibatches in order.

    flat, grad, exp_avg, exp_avg_sq: the weights, gradient and Adam moments in block layout
    (`tanh_mlp.BlockLayout`: layer l is a (rows_l, cols_l) = (in + 1, out) block [W^T; b] at
    offsets[l]). x_all: (n, in_0 + 1) inputs with a last column of ones. perms: (epochs, n)
    sample orders. Returns Adam's step count after the fit."""
    n = x_all.shape[0]
    n_layers = shapes.shape[0]
    # Scratch for the largest minibatch: layer l's input (B, rows_l), its output before the tanh
    # (B, cols_l), and two gradient buffers (B, max cols).
    in_offsets = np.zeros(n_layers + 1, np.int64)
    width = 1
    for i in range(n_layers):
        in_offsets[i + 1] = in_offsets[i] + batch_size * shapes[i, 0]
        width = max(width, shapes[i, 0], shapes[i, 1])
    inputs = np.ones(in_offsets[n_layers], np.float32)
    pre = np.empty(batch_size * width, np.float32)
    grads = np.empty((2, batch_size * width), np.float32)
    n_batches = n // batch_size if drop_last else (n + batch_size - 1) // batch_size
    one = np.float32(1.0)
    for epoch in range(perms.shape[0]):
        for b in range(n_batches):
            lo = b * batch_size
            rows_b = min(n, lo + batch_size) - lo
            scale = np.float32(2.0 / rows_b)  # d mean((v - y)^2) / dv = (2/B)(v - y)
            x = inputs[: rows_b * shapes[0, 0]].reshape(rows_b, shapes[0, 0])
            for r in range(rows_b):
                x[r] = x_all[perms[epoch, lo + r]]
            # forward: inputs of every layer (tanh of the one before, then the column of ones)
            for i in range(n_layers - 1):
                rows, cols = shapes[i, 0], shapes[i, 1]
                a = inputs[in_offsets[i] : in_offsets[i] + rows_b * rows].reshape(rows_b, rows)
                w = flat[offsets[i] : offsets[i] + rows * cols].reshape(rows, cols)
                z = pre[: rows_b * cols].reshape(rows_b, cols)
                np.dot(a, w, z)
                h = inputs[in_offsets[i + 1] : in_offsets[i + 1] + rows_b * (cols + 1)].reshape(rows_b, cols + 1)
                for r in range(rows_b):
                    for j in range(cols):
                        h[r, j] = tanh(z[r, j])
            last = n_layers - 1
            rows, cols = shapes[last, 0], shapes[last, 1]
            a = inputs[in_offsets[last] : in_offsets[last] + rows_b * rows].reshape(rows_b, rows)
            w = flat[offsets[last] : offsets[last] + rows * cols].reshape(rows, cols)
            g = grads[0, : rows_b * cols].reshape(rows_b, cols)
            np.dot(a, w, g)
            for r in range(rows_b):
                y = targets[perms[epoch, lo + r]]
                for j in range(cols):
                    g[r, j] = scale * (g[r, j] - y)
            # backward: each block's gradient, then the gradient at the layer's tanh outputs
            cur = 0
            for i in range(last, -1, -1):
                rows, cols = shapes[i, 0], shapes[i, 1]
                a = inputs[in_offsets[i] : in_offsets[i] + rows_b * rows].reshape(rows_b, rows)
                g = grads[cur, : rows_b * cols].reshape(rows_b, cols)
                np.dot(a.T, g, grad[offsets[i] : offsets[i] + rows * cols].reshape(rows, cols))
                if i > 0:
                    w = flat[offsets[i] : offsets[i] + (rows - 1) * cols].reshape(rows - 1, cols)  # W^T
                    g_in = grads[1 - cur, : rows_b * (rows - 1)].reshape(rows_b, rows - 1)
                    np.dot(g, w.T, g_in)
                    for r in range(rows_b):
                        for j in range(rows - 1):
                            t = a[r, j]
                            g_in[r, j] *= one - t * t
                    cur = 1 - cur
            step += 1
            _adam(flat, grad, exp_avg, exp_avg_sq, lr, beta1, beta2, eps, step)
    return step


def value_fit(
    flat: np.ndarray,
    grad: np.ndarray,
    exp_avg: np.ndarray,
    exp_avg_sq: np.ndarray,
    x_all: np.ndarray,
    targets: np.ndarray,
    perms: np.ndarray,
    batch_size: int,
    drop_last: bool,
    shapes: np.ndarray,
    offsets: np.ndarray,
    lr: float,
    betas: tuple[float, float],
    eps: float,
    step: int,
) -> int:
    _limit_blas_threads()
    return _value_fit(
        flat,
        grad,
        exp_avg,
        exp_avg_sq,
        x_all,
        targets,
        perms,
        batch_size,
        drop_last,
        shapes,
        offsets,
        lr,
        betas[0],
        betas[1],
        eps,
        step,
    )


# --- imagined steps -------------------------------------------------------------------------------
@_njit(inline="always")
def _clamp(x, low, high):
    """torch.clamp: NaN stays NaN (a model that diverges must show it)."""
    x = low if x < low else x
    return high if x > high else x


@_njit(inline="always")
def _relu(x):
    """torch.clamp_min(x, 0): NaN stays NaN."""
    return np.float32(0.0) if x < 0 else x


@_njit(inline="always")
def _hidden_layers(h, pre, cur, units, n, weights, shapes, offsets, relu):
    """The hidden layers after the first, feature-major: h[cur] holds `units` rows of n (a row of
    ones goes after them); each layer's activations go to the other buffer. ReLU or tanh units.
    Returns (the buffer holding the last layer's activations, their rows)."""
    for i in range(shapes.shape[0]):
        rows, cols = shapes[i, 0], shapes[i, 1]
        hc = h[cur]
        hc[units * n : (units + 1) * n] = np.float32(1.0)
        w = weights[offsets[i] : offsets[i] + rows * cols].reshape(rows, cols)
        np.dot(w, hc[: cols * n].reshape(cols, n), pre[: rows * n].reshape(rows, n))
        hn = h[1 - cur]
        if relu:
            for j in range(rows * n):
                hn[j] = _relu(pre[j])
        else:
            for j in range(rows * n):
                hn[j] = tanh(pre[j])
        cur, units = 1 - cur, rows
    return cur, units


@_njit()
def _imagined_steps(
    states,
    actions,
    t0,
    t1,
    w_in,
    n_policy_in,
    policy_w,
    policy_shapes,
    policy_offsets,
    policy_last,
    w_action,
    model_w,
    model_shapes,
    model_offsets,
    w_out,
    clip_low,
    clip_high,
    clip_factor,
):
    """Steps t0..t1-1 of a batch of imagined rollouts, each states[t + 1] from states[t], in place.

    Feature-major (a layer's activations are (units, n) with a last row of ones, weights are
    (out, in + 1) with the bias as the last column), so every product is BLAS with the batch as
    its short side, the shape its small-batch kernels are fast at. states: (horizon + 1, n, d + 1)
    normalised, last column ones. actions: (horizon, n, act) holding the noise plus the policy's
    last bias; the policy's mean is added. w_in: (policy units + model units, d + 1), the policy's
    first layer over the model's state half of its first layer; policy_w / model_w: hidden layers
    (flat, `*_shapes` (out, in + 1) at `*_offsets`); policy_last (act, units); w_action (model
    units, act); w_out (d + 1, units + 1): the next state's change with the de- and
    re-normalisation folded in (its last row zero: the ones stay one). Then the clip to
    [clip_low, clip_high] and the factor clip_factor, per state column."""
    n = states.shape[1]
    d1 = states.shape[2]
    act = actions.shape[2]
    n_z = w_in.shape[0]
    n_model_in = n_z - n_policy_in
    width = max(n_z, policy_last.shape[1], w_out.shape[1])
    for i in range(policy_shapes.shape[0]):
        width = max(width, policy_shapes[i, 0] + 1)
    for i in range(model_shapes.shape[0]):
        width = max(width, model_shapes[i, 0] + 1)
    # Flat buffers, (units, n) matrices as views: every elementwise loop runs over one contiguous range.
    x = np.empty(d1 * n, np.float32)
    z = np.empty(n_z * n, np.float32)
    h = np.ones((2, width * n), np.float32)  # a layer's input: `units` rows of n, then a row of ones
    pre = np.empty(width * n, np.float32)
    a_t = np.empty(act * n, np.float32)
    clipped = np.empty(act * n, np.float32)
    zm = np.empty(n_model_in * n, np.float32)
    out = np.empty(d1 * n, np.float32)
    one = np.float32(1.0)
    for t in range(t0, t1):
        for r in range(n):
            for k in range(d1):
                x[k * n + r] = states[t, r, k]
        np.dot(w_in, x.reshape(d1, n), z.reshape(n_z, n))
        # the policy's mean action
        cur, units = 0, n_policy_in
        hc = h[0]
        for i in range(units * n):
            hc[i] = tanh(z[i])
        cur, units = _hidden_layers(h, pre, cur, units, n, policy_w, policy_shapes, policy_offsets, False)
        np.dot(policy_last, h[cur][: units * n].reshape(units, n), a_t.reshape(act, n))
        for r in range(n):
            for j in range(act):
                a = actions[t, r, j] + a_t[j * n + r]
                actions[t, r, j] = a
                clipped[j * n + r] = _clamp(a, -one, one)
        # the model's prediction
        np.dot(w_action, clipped.reshape(act, n), zm.reshape(n_model_in, n))
        cur, units = 0, n_model_in
        hc = h[0]
        offset = n_policy_in * n
        for i in range(units * n):
            hc[i] = _relu(z[offset + i] + zm[i])
        cur, units = _hidden_layers(h, pre, cur, units, n, model_w, model_shapes, model_offsets, True)
        hc = h[cur]
        hc[units * n : (units + 1) * n] = one
        np.dot(w_out, hc[: (units + 1) * n].reshape(units + 1, n), out.reshape(d1, n))
        for r in range(n):
            for k in range(d1):
                states[t + 1, r, k] = _clamp(x[k * n + r] + out[k * n + r], clip_low[k], clip_high[k]) * clip_factor[k]


def imagined_steps(states: np.ndarray, actions: np.ndarray, t0: int, t1: int, weights: tuple) -> None:
    """`_imagined_steps` with the weights `imagination._FusedStep.feature_major` made."""
    _limit_blas_threads()
    _imagined_steps(states, actions, t0, t1, *weights)


# --- availability ---------------------------------------------------------------------------------
def _limit_blas_threads() -> None:
    """BLAS threads = torch's threads, once per process (after numba has loaded its BLAS)."""
    if not _state.get("threads_set"):
        import torch

        threadpoolctl.threadpool_limits(torch.get_num_threads(), user_api="blas")
        _state["threads_set"] = True


def _warm_up() -> bool:
    """Every kernel once on tiny inputs of the types the callers pass: compiles them (or loads
    them from numba's cache) before a run's clock starts. True if the results are finite."""
    shapes = np.array([[3, 2], [3, 1]], np.int64)
    flat = np.full(9, 0.1, np.float32)
    value_fit(
        flat,
        *[np.zeros(9, np.float32) for _ in range(3)],
        np.ones((4, 3), np.float32),
        np.ones(4, np.float32),
        np.zeros((1, 4), np.int64),
        4,
        False,
        shapes,
        np.array([0, 6], np.int64),
        1e-3,
        (0.9, 0.999),
        1e-8,
        0,
    )
    x = np.full(4, 0.5, np.float32)
    tanh_inplace(x)
    tanh_and_slope(x, np.empty_like(x))
    states = np.ones((2, 1, 3), np.float32)
    weights = (
        np.full((4, 3), 0.1, np.float32),
        2,
        np.zeros(0, np.float32),
        np.zeros((0, 2), np.int64),
        np.zeros(0, np.int64),
        np.full((1, 2), 0.1, np.float32),
        np.full((2, 1), 0.1, np.float32),
        np.full(6, 0.1, np.float32),
        np.array([[2, 3]], np.int64),
        np.zeros(1, np.int64),
        np.full((3, 3), 0.1, np.float32),
        np.full(3, -100.0, np.float32),
        np.full(3, 100.0, np.float32),
        np.ones(3, np.float32),
    )
    imagined_steps(states, np.zeros((1, 1, 1), np.float32), 0, 1, weights)
    return bool(np.isfinite(flat).all() and np.isfinite(x).all() and np.isfinite(states).all())


def available() -> bool:
    """Whether the compiled kernels load and run here (tried once per process, on a tiny fit)."""
    if "available" not in _state:
        if numba is None:
            _state["available"], _state["reason"] = False, f"numba is not importable ({_IMPORT_ERROR})"
        else:
            try:
                _state["available"] = _warm_up()
                _state["reason"] = None if _state["available"] else "a test call gave non-finite numbers"
            except Exception as e:  # numba's typing or linking errors (e.g. no BLAS for np.dot)
                _state["available"], _state["reason"] = False, f"{type(e).__name__}: {str(e).splitlines()[0]}"
    return bool(_state["available"])


def note_unavailable() -> None:
    """One line on stderr, once per process, when the compiled kernels cannot run."""
    if not available() and not _state.get("noted"):
        print(f"note: compiled kernels unavailable ({_state['reason']}); using the PyTorch fast path", file=sys.stderr)
        _state["noted"] = True
