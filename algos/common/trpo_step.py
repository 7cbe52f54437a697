"""One TRPO update on a batch of transitions from anywhere (the real task for model-free TRPO,
imagined rollouts of a learned model for SLBO / MB-TRPO).

Policy step (Schulman et al. 2015, the paper's TRPO table): maximise the surrogate
    L(theta) = mean_t[ pi_theta(a_t|s_t) / pi_old(a_t|s_t) * A_t ] + lambda_ent * H(pi_theta)
subject to mean_t KL(pi_old || pi_theta) <= max_kl, by a natural-gradient step: solve
(F + damping I) x = grad L with 10 conjugate-gradient iterations (F = Hessian of the mean KL
at theta_old), scale x to the trust-region boundary, sqrt(2 max_kl / x^T (F + damping I) x), and
backtrack by halving up to 10 times until KL <= 1.5 max_kl and L did not decrease; if no trial
passes, the old parameters are kept. Then the value function is fitted to GAE targets.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Callable, NamedTuple

import torch
from torch import nn

from algos.base import AlgorithmError, Settings, field
from algos.common import tanh_mlp
from algos.common.gae import gae_advantages
from algos.common.policy import GaussianPolicy
from algos.common.value import ValueFitter, ValueFunction


class TransitionBatch(NamedTuple):
    """Time-ordered transitions (N, ...); consecutive rows belong to one trajectory piece until
    an episode end. `terminals`: s' is a true terminal (no bootstrap). `timeouts`: the piece was
    cut after this step without a terminal (time limit, end of an imagined rollout): bootstrap
    V(s'). The last row of the batch is always treated as an end."""

    obs: torch.Tensor  # (N, obs_dim) raw (unnormalised) states
    actions: torch.Tensor  # (N, act_dim) the sampled actions (before any clipping)
    rewards: torch.Tensor  # (N,)
    next_obs: torch.Tensor  # (N, obs_dim)
    terminals: torch.Tensor  # (N,) bool
    timeouts: torch.Tensor  # (N,) bool


KERNELS = ("fast", "plain")


@dataclasses.dataclass
class TRPOSettings(Settings):
    """The paper's TRPO table: the one place its settings live (model-free TRPO's settings, and
    the base of SLBO's, whose policy updates run on imagined data)."""

    samples_per_update: int = field(4000, "samples per TRPO update (real: 8 x 500 steps in the reference)")
    max_kl: float = field(0.01, "trust region: mean over the batch of the summed KL(old || new)")
    cg_iters: int = field(10, "conjugate-gradient iterations for the natural-gradient direction")
    cg_damping: float = field(0.1, "damping added to the Fisher matrix: (F + damping I) x = g")
    max_backtracks: int = field(10, "line-search halvings before the step is rejected")
    accept_kl_ratio: float = field(1.5, "a line-search trial is accepted only if KL <= ratio * max_kl")
    gamma: float = field(0.99, "discount")
    gae_lambda: float = field(0.95, "GAE lambda")
    normalise_advantages: bool = field(True, "standardise advantages per batch")
    value_lr: float = field(1e-3, "Adam learning rate of the value fit")
    value_epochs: int = field(5, "epochs of the value fit per update")
    value_batch_size: int = field(64, "minibatch size of the value fit")
    value_drop_last: bool = field(
        False,
        "skip each epoch's last, partial minibatch, as the reference's iterator does (310 Adam steps a "
        "fit on 4,000 samples); False keeps it (315)",
    )
    entropy_coef: float = field(0.0, "entropy bonus coefficient in the surrogate (0 for model-free TRPO)")
    entropy_kind: str = field("plain", "entropy bonus: 'plain' Gaussian entropy or the reference's 'limited' entropy")
    entropy_off_fraction: float = field(0.5, "fraction of total_samples after which the entropy coefficient is 0")
    total_samples: int = field(1_000_000, "the run's real-sample budget (the harness sets it); for entropy switch-off")
    policy_hidden: list[int] = field([32, 32], "policy mean network hidden sizes (tanh)")
    value_hidden: list[int] = field([64, 64], "value network hidden sizes (tanh)")
    init_log_std: float = field(0.0, "initial log standard deviation of the policy (std 1)")
    kernels: str = field(
        "fast",
        "'fast': hand-written derivatives (Fisher products, surrogate gradient, value fit), a fused imagined "
        "step and a numpy actor, for the Linear/Tanh policy and value and Linear/ReLU model; 'plain': plain "
        "PyTorch and autograd for the same maths (any architecture; slower)",
    )

    def check_budget(self) -> None:
        """A budget (total_samples, set by the harness from --steps) below one update never learns."""
        if self.total_samples < self.samples_per_update:
            raise AlgorithmError(
                f"a budget of {self.total_samples} samples is less than one update "
                f"(samples_per_update {self.samples_per_update}): the run would never learn"
            )

    def validate(self) -> None:
        if self.samples_per_update < 2 or self.max_kl <= 0 or self.value_batch_size < 1:
            raise AlgorithmError("samples_per_update >= 2, max_kl > 0 and value_batch_size >= 1 are required")
        if self.entropy_kind not in ("plain", "limited"):
            raise AlgorithmError(f"entropy_kind must be 'plain' or 'limited', not {self.entropy_kind!r}")
        if self.kernels not in KERNELS:
            raise AlgorithmError(f"kernels must be 'fast' or 'plain', not {self.kernels!r}")
        self.check_budget()
        if any(h < 1 for h in [*self.policy_hidden, *self.value_hidden]):
            raise AlgorithmError(f"hidden sizes must be >= 1, got policy {self.policy_hidden}, value {self.value_hidden}")


# --- flat-parameter helpers -----------------------------------------------------------------
def policy_params(policy: GaussianPolicy) -> list[nn.Parameter]:
    return [*policy.mean_net.parameters(), policy.log_std]


def flat_params(params: list[nn.Parameter]) -> torch.Tensor:
    return torch.cat([p.detach().reshape(-1) for p in params])


@torch.no_grad()
def set_flat_params(params: list[nn.Parameter], flat: torch.Tensor) -> None:
    offset = 0
    for p in params:
        n = p.numel()
        p.copy_(flat[offset : offset + n].view_as(p))
        offset += n


# --- the pieces of the policy step ----------------------------------------------------------
def mean_kl(old_mean: torch.Tensor, old_log_std: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """Mean over the batch of sum over action dims of KL(N_old || N_new) for diagonal Gaussians."""
    var_ratio = torch.exp(2 * (old_log_std - log_std))  # sigma_old^2 / sigma_new^2
    per_dim = (log_std - old_log_std) + 0.5 * (var_ratio + (old_mean - mean) ** 2 * torch.exp(-2 * log_std) - 1)
    return per_dim.sum(-1).mean()


def conjugate_gradient(
    matvec: Callable[[torch.Tensor], torch.Tensor], b: torch.Tensor, iters: int = 10, residual_tol: float = 1e-10
) -> torch.Tensor:
    """Approximately solve A x = b for symmetric positive-definite A given only x -> A x."""
    x = torch.zeros_like(b)
    r = b.clone()
    p = b.clone()
    r_dot = r.dot(r)
    for _ in range(iters):
        if r_dot <= residual_tol:
            break
        ap = matvec(p)
        alpha = r_dot / p.dot(ap)
        x += alpha * p
        r -= alpha * ap
        new_r_dot = r.dot(r)
        p = r + (new_r_dot / r_dot) * p
        r_dot = new_r_dot
    return x


class LineSearchResult(NamedTuple):
    accepted: bool
    backtracks: int  # halvings before acceptance (max_backtracks when rejected)
    surrogate: float  # at the final parameters
    kl: float


def backtracking_line_search(
    params: list[nn.Parameter],
    old_flat: torch.Tensor,
    full_step: torch.Tensor,
    evaluate: Callable[[], tuple[float, float]],
    old_surrogate: float,
    max_kl: float,
    max_backtracks: int = 10,
    accept_kl_ratio: float = 1.5,
) -> LineSearchResult:
    """Try old + full_step * 0.5^k for k = 0..max_backtracks-1; keep the first trial whose
    (surrogate, kl) = evaluate() has kl <= accept_kl_ratio * max_kl and surrogate >= old; else
    restore the old parameters."""
    for k in range(max_backtracks):
        set_flat_params(params, old_flat + full_step * (0.5**k))
        surrogate, kl = evaluate()
        if math.isfinite(surrogate) and kl <= accept_kl_ratio * max_kl and surrogate >= old_surrogate:
            return LineSearchResult(True, k, surrogate, kl)
    set_flat_params(params, old_flat)
    return LineSearchResult(False, max_backtracks, old_surrogate, 0.0)


def plain_fisher_vector_product(
    policy: GaussianPolicy, obs_n: torch.Tensor, damping: float
) -> Callable[[torch.Tensor], torch.Tensor]:
    """v -> (F + damping I) v with F the Hessian of the mean KL(pi_old || pi) at pi_old, by
    autograd's double backward (the plain twin of `make_fisher_vector_product`; any policy net)."""
    params = policy_params(policy)
    with torch.no_grad():
        old_mean, old_log_std = policy.mean_normalised(obs_n), policy.log_std.detach().clone()
    kl = mean_kl(old_mean, old_log_std, policy.mean_normalised(obs_n), policy.log_std)
    grads = torch.autograd.grad(kl, params, create_graph=True)
    flat_grad = torch.cat([g.reshape(-1) for g in grads])

    def fisher_vector_product(v: torch.Tensor) -> torch.Tensor:
        hv = torch.autograd.grad(flat_grad @ v, params, retain_graph=True)
        return torch.cat([h.reshape(-1) for h in hv]).add_(v, alpha=damping)

    return fisher_vector_product


class MeanNetAt(NamedTuple):
    """The policy's mean network at a batch of normalised states, in `tanh_mlp`'s block layout:
    what the surrogate's gradient and every Fisher-vector product of one policy step reuse."""

    layout: tanh_mlp.BlockLayout
    blocks: list[torch.Tensor]
    saved: tanh_mlp.Saved
    mean: torch.Tensor

    @staticmethod
    @torch.no_grad()
    def of(policy: GaussianPolicy, obs_n: torch.Tensor) -> "MeanNetAt":
        layout = tanh_mlp.BlockLayout(tanh_mlp.linear_layers(policy.mean_net))
        flat = torch.cat([p.detach().reshape(-1) for p in policy.mean_net.parameters()])
        blocks = layout.blocks(layout.from_params(flat))
        saved, mean = tanh_mlp.forward(blocks, obs_n)
        return MeanNetAt(layout, blocks, saved, mean)

    def vjp(self, grad_mean: torch.Tensor) -> torch.Tensor:
        """d(sum(grad_mean * mean))/d(mean-net parameters), flat in parameters() order."""
        grad = grad_mean.new_empty(self.layout.size)
        tanh_mlp.vjp(self.blocks, self.saved, grad_mean, self.layout.blocks(grad))
        return self.layout.to_params(grad)


def make_fisher_vector_product(
    policy: GaussianPolicy, obs_n: torch.Tensor, damping: float, at: MeanNetAt | None = None
) -> Callable[[torch.Tensor], torch.Tensor]:
    """v -> (F + damping I) v, F = Hessian of the mean KL(pi_old || pi) at pi = pi_old.

    For a Gaussian with state-independent log-std the Hessian at the old policy is the Fisher
    matrix in closed form (the terms with second derivatives of the mean vanish there, because
    they multiply mean - old_mean = 0):
        F = [ (1/N) J^T diag(1/sigma^2) J     0   ]      J = d mean(s_t) / d mean-net weights
            [            0                   2 I  ]      (rows for the log-std)
    so one product is a forward-mode and a reverse-mode pass through the mean network
    (`tanh_mlp.jvp` / `tanh_mlp.vjp`, in their block layout), no double backward. `at`: the
    mean network already evaluated at obs_n.
    """
    at = at or MeanNetAt.of(policy, obs_n)
    n_mean = at.layout.size
    precision = torch.exp(-2 * policy.log_std.detach()) / obs_n.shape[0]  # 1 / (N sigma^2)

    @torch.no_grad()
    def fisher_vector_product(v: torch.Tensor) -> torch.Tensor:
        jv = tanh_mlp.jvp(at.blocks, at.saved, at.layout.blocks(at.layout.from_params(v[:n_mean])))
        out = torch.cat([at.vjp(jv.mul_(precision)), 2.0 * v[n_mean:]])
        return out.add_(v, alpha=damping)

    return fisher_vector_product


def policy_step(
    policy: GaussianPolicy,
    obs_n: torch.Tensor,
    actions: torch.Tensor,
    advantages: torch.Tensor,
    config: TRPOSettings,
    entropy_coef: float = 0.0,
) -> dict[str, float]:
    """The natural-gradient step with line search on already-normalised observations."""
    params = policy_params(policy)
    old_flat = flat_params(params)

    fast = config.kernels == "fast"
    at = MeanNetAt.of(policy, obs_n) if fast else None
    log_std = policy.log_std
    # clone: detach() would alias the parameter that the line search overwrites in place
    with torch.no_grad():
        old_mean = at.mean if at is not None else policy.mean_normalised(obs_n)
    old_log_std = log_std.detach().clone()
    old_log_prob = policy.log_prob(old_mean, actions, old_log_std)

    def surrogate(mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
        ratio = torch.exp(policy.log_prob(mean, actions, log_std) - old_log_prob)
        objective = (ratio * advantages).mean()
        if entropy_coef:
            objective = objective + entropy_coef * policy.entropy(config.entropy_kind, mean)
        return objective

    if at is not None:
        # Gradient: autograd from the surrogate back to the mean actions and the log-std, then the
        # hand-written reverse pass through the mean network (at the forward the Fisher products reuse).
        mean = at.mean.clone().requires_grad_()
        surr = surrogate(mean, log_std)
        grad_mean, grad_log_std = torch.autograd.grad(surr, [mean, log_std])
        grad = torch.cat([at.vjp(grad_mean), grad_log_std])
        fisher_vector_product = make_fisher_vector_product(policy, obs_n, config.cg_damping, at)
    else:  # the plain twin: autograd through the whole policy, Fisher products by double backward
        surr = surrogate(policy.mean_normalised(obs_n), log_std)
        grad = torch.cat([g.reshape(-1) for g in torch.autograd.grad(surr, params)])
        fisher_vector_product = plain_fisher_vector_product(policy, obs_n, config.cg_damping)
    old_surrogate = surr.item()
    step_dir = conjugate_gradient(fisher_vector_product, grad, config.cg_iters)
    shs = step_dir.dot(fisher_vector_product(step_dir)).item()  # x^T (F + damping I) x
    expected = grad.dot(step_dir).item()
    if not (math.isfinite(shs) and shs > 0 and expected > 0):
        # No ascent direction (e.g. zero advantages and no entropy bonus): keep the old policy.
        result = LineSearchResult(False, 0, old_surrogate, 0.0)
        step_size = 0.0
    else:
        step_size = math.sqrt(2 * config.max_kl / shs)

        @torch.no_grad()
        def evaluate() -> tuple[float, float]:
            new_mean = tanh_mlp.evaluate(policy.mean_net, obs_n) if fast else policy.mean_normalised(obs_n)
            surr_new = surrogate(new_mean, policy.log_std).item()
            return surr_new, mean_kl(old_mean, old_log_std, new_mean, policy.log_std).item()

        result = backtracking_line_search(
            params,
            old_flat,
            step_dir * step_size,
            evaluate,
            old_surrogate,
            config.max_kl,
            config.max_backtracks,
            config.accept_kl_ratio,
        )
    with torch.no_grad():
        entropy = policy.entropy("plain").item()
    return {
        "kl": result.kl,
        "entropy": entropy,
        "surrogate_improvement": result.surrogate - old_surrogate,
        "expected_improvement": expected * step_size,
        "step_accepted": float(result.accepted),
        "backtracks": float(result.backtracks),
        "policy_std": policy.log_std.detach().exp().mean().item(),
    }


def values_of(value_fn: ValueFunction, obs_n: torch.Tensor, kernels: str) -> torch.Tensor:
    """V at normalised states: through `tanh_mlp.evaluate` (the compiled tanh) with the fast
    kernels, the module itself with the plain ones."""
    if kernels == "fast":
        return tanh_mlp.evaluate(value_fn.net, obs_n).squeeze(-1)
    return value_fn.value_normalised(obs_n)


def trpo_update(
    policy: GaussianPolicy,
    value_fn: ValueFunction,
    value_fitter: ValueFitter,
    batch: TransitionBatch,
    config: TRPOSettings | None = None,
    entropy_coef: float = 0.0,
    generator: torch.Generator | None = None,
) -> dict[str, float]:
    """GAE with the current value function, one policy step, then the value fit.

    The policy and value function must share one normaliser; it is read, never updated, here.
    `generator` drives the value fit's minibatch shuffling. Returns diagnostics: kl, entropy,
    surrogate_improvement, expected_improvement, step_accepted, backtracks, policy_std,
    value_loss_before / value_loss (mean squared error on the batch before / after the fit),
    explained_variance (of the value function before the fit), mean_reward, entropy_coef,
    seconds_value_fit.
    """
    config = config or TRPOSettings()
    # A learned model's rollouts may carry autograd history; nothing here differentiates it.
    batch = TransitionBatch(*(t.detach() for t in batch))
    n = batch.obs.shape[0]
    with torch.no_grad():
        # One normalisation and one value forward for s and s' together (latency-bound sizes).
        both_n = policy.normaliser(torch.cat([batch.obs, batch.next_obs]).float())
        both_values = values_of(value_fn, both_n, config.kernels)
    obs_n = both_n[:n]
    values, next_values = both_values[:n].numpy(), both_values[n:].numpy()
    terminals = batch.terminals.bool().numpy()
    advantages = gae_advantages(
        batch.rewards.numpy(),
        values,
        next_values,
        terminals,
        terminals | batch.timeouts.bool().numpy(),
        config.gamma,
        config.gae_lambda,
    )
    targets = torch.from_numpy(advantages + values).float()
    adv = torch.from_numpy(advantages).float()
    if config.normalise_advantages:
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)

    diagnostics = policy_step(policy, obs_n, batch.actions.float(), adv, config, entropy_coef)

    values_t = both_values[:n]
    value_loss_before = (values_t - targets).pow(2).mean().item()
    fit_start = time.perf_counter()
    value_fitter.fit(obs_n, targets, config.value_epochs, config.value_batch_size, generator, config.value_drop_last)
    seconds_value_fit = time.perf_counter() - fit_start
    with torch.no_grad():
        new_values = values_of(value_fn, obs_n, config.kernels)
        value_loss = (new_values - targets).pow(2).mean().item()
        explained = 1.0 - (targets - values_t).var().item() / max(targets.var().item(), 1e-12)
    diagnostics.update(
        value_loss_before=value_loss_before,
        value_loss=value_loss,
        explained_variance=explained,
        mean_reward=batch.rewards.float().mean().item(),
        entropy_coef=entropy_coef,
        seconds_value_fit=seconds_value_fit,
    )
    return diagnostics
