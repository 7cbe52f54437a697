"""Soft Actor-Critic (Haarnoja et al. 2018, "SAC: algorithms and applications"), the paper's
model-free off-policy baseline, with automatic temperature (`sac`). The paper's own SAC, the first
version with a value network and a fixed temperature as a reward scale (`sac-v1`), is in
algos/sac_v1.py and shares this module's networks, replay buffer, acting and update loop.

As in the SLBO paper: the SAC authors' hyperparameters, the *same 2 x 32 tanh policy network as
SLBO*, and 256-256 ReLU Q networks. Per environment step (after `learning_starts` uniform random
steps):

    sample a ~ pi(.|s), step the real env, store (s, a, r, terminated, s')
    sample a minibatch of 256 from the 1M replay buffer, then
    1. critic step: one Adam step on the Q loss
           0.5 * sum_i E[(Q_i(s, a) - y)^2],
           y = r + gamma * (1 - terminated) * (min_i Q'_i(s', a') - alpha * log pi(a'|s')),  a' ~ pi(.|s')
    2. actor step, against the Qs just updated: one Adam step on
           policy loss  E[alpha * log pi(a~|s) - min_i Q_i(s, a~)],  a~ ~ pi(.|s) (reparameterised)
           alpha loss   -E[log_alpha * (log pi(a~|s) + target_entropy)],  target_entropy = -dim(A)
       (alpha in both losses and in y is the value before this step)
    3. polyak-average the target Qs: Q' <- (1 - tau) Q' + tau Q

This is stable-baselines3's and the SAC authors' pseudo-code order (`update_order =
"critic-then-actor"`), so that our update is the maths of the SAC that users trust, step for step.
`update_order = "simultaneous"` is the softlearning code's order: the three losses from the same
pre-update parameters in one backward pass. It learns more slowly here: on halfcheetah at 25k
samples (3 seeds) the simultaneous update scores 137-157 with either policy against 268-297 for
critic-then-actor, whose 268 (tanh) is on par with stable-baselines3's 374 +- 209
(results/curated/sac_side_by_side/README.md, the ablation).

Only true terminals stop the bootstrap: a time-out at the horizon is stored as not terminated.

Speed (one thread, batch 256, one update per env step for 1M steps; see benchmarks/bench_sac.py):
- the twin Qs are one stacked-ensemble module: each layer is one batched matmul over both members;
- the actor step's backward runs with `inputs=` the policy's parameters (and log_alpha), so no Q
  weight gradient is computed for it (the Q weights are not moved by the policy loss);
- Adam is the fused kernel; the minibatch is one numpy gather from one preallocated array
  (algos/replay.py); the polyak update is one `_foreach_lerp_`; denormals are flushed to zero
  while learning; diagnostics accumulate as a tensor and sync with `.item()` only every
  `log_every` steps.
- "simultaneous" evaluates the Qs on the stored and the policy's actions as one batch of 2B rows
  whose weight gradient comes from the first B rows only (`_FirstRowsWeightGrad`).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time
from typing import Any

import numpy as np
import torch
from torch import nn

from algos.base import Algorithm, AlgorithmError, Settings, Task, field
from algos.common.denormals import flush_denormals
from algos.common.tanh_mlp import NARROW
from algos.env_state import get_env_state, set_env_state
from algos.nets import mlp
from algos.replay import Batch, ReplayBuffer

ACTIVATIONS: dict[str, type[nn.Module]] = {"tanh": nn.Tanh, "relu": nn.ReLU}
UPDATE_ORDERS = ("critic-then-actor", "simultaneous")


@dataclasses.dataclass
class SACSettings(Settings):
    gamma: float = field(0.99, "discount factor")
    tau: float = field(0.005, "polyak rate of the target Q networks (Q' <- (1 - tau) Q' + tau Q)")
    lr: float = field(3e-4, "Adam learning rate of the Q networks, the policy and the temperature")
    batch_size: int = field(256, "transitions per gradient step")
    buffer_size: int = field(1_000_000, "replay buffer capacity (FIFO)")
    learning_starts: int = field(
        5000,
        "uniform random actions for this many first env steps, then one gradient step per env step "
        "(5000 as in CleanRL; the SAC authors used 1000-10000 depending on the task)",
    )
    random_steps: int | None = field(
        None,
        "uniform random actions for this many first env steps; None means learning_starts. The SAC "
        "authors' code: 1000 (10000 on halfcheetah and ant) with learning_starts 1000",
    )
    gradient_steps: int = field(1, "gradient steps per env step once learning has started")
    policy_hidden: list[int] = field([32, 32], "policy hidden layer sizes (the paper: same 2 x 32 as SLBO)")
    policy_activation: str = field("tanh", "policy hidden activation: tanh (the paper's, SLBO's policy) or relu")
    q_hidden: list[int] = field([256, 256], "hidden layer sizes of each of the twin Q networks")
    log_std_min: float = field(-20.0, "lower clamp of the policy's pre-tanh log-std")
    log_std_max: float = field(2.0, "upper clamp of the policy's pre-tanh log-std")
    init_alpha: float = field(1.0, "initial temperature")
    autotune_alpha: bool = field(True, "learn the temperature towards target_entropy (else keep init_alpha)")
    target_entropy: float | None = field(None, "entropy target of the temperature; None means -dim(A)")
    update_order: str = field(
        "critic-then-actor",
        "critic-then-actor: the actor step uses the Qs just updated (SAC pseudo-code, stable-baselines3); "
        "simultaneous: all losses from the pre-update parameters in one backward (softlearning code)",
    )
    log_every: int = field(1000, "env steps between diagnostics rows (means over the window)")

    def validate(self) -> None:
        if self.policy_activation not in ACTIVATIONS:
            raise AlgorithmError(f"policy_activation must be one of {sorted(ACTIVATIONS)}, not {self.policy_activation!r}")
        if self.update_order not in UPDATE_ORDERS:
            raise AlgorithmError(f"update_order must be one of {UPDATE_ORDERS}, not {self.update_order!r}")
        if self.batch_size > self.buffer_size or self.buffer_size < 1:
            raise AlgorithmError(f"batch_size {self.batch_size} must be at most buffer_size {self.buffer_size}")
        if self.learning_starts < 1:
            raise AlgorithmError("learning_starts must be >= 1 (the first update needs one stored transition)")
        if self.random_steps is not None and self.random_steps < 0:
            raise AlgorithmError(f"random_steps must be >= 0 or None (= learning_starts), not {self.random_steps}")


# --------------------------------------------------------------------------------------------
# Networks
# --------------------------------------------------------------------------------------------
class EnsembleLinear(nn.Module):
    """`n` independent linear layers applied as one batched matmul: (n, B, in) -> (n, B, out).

    A (B, in) input is shared by all members. Initialised member-wise like nn.Linear.
    """

    def __init__(self, n: int, n_in: int, n_out: int) -> None:
        super().__init__()
        bound = 1.0 / math.sqrt(n_in)
        self.weight = nn.Parameter(torch.empty(n, n_in, n_out).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(n, 1, n_out).uniform_(-bound, bound))

    def forward(self, x: torch.Tensor, weight_grad_rows: int | None = None) -> torch.Tensor:
        """`weight_grad_rows`: only the first that many rows of the batch contribute to the weight
        and bias gradients (the input gradient still comes from every row)."""
        if x.dim() == 2:
            x = x.expand(self.weight.shape[0], *x.shape)
        if self.weight.shape[2] <= NARROW:
            return _NarrowOutput.apply(x, self.weight, self.bias, weight_grad_rows or x.shape[1])
        if weight_grad_rows is None:
            return torch.baddbmm(self.bias, x, self.weight)
        return _FirstRowsWeightGrad.apply(x, self.weight, self.bias, weight_grad_rows)


# A batched product with a narrow output (the Qs' last layer, 256 -> 1; `NARROW` outputs or fewer,
# as for TRPO's policy) is slow in MKL's bmm: at batch 256 the forward, input-gradient and
# weight-gradient products took 275, 100 and 345 us, the same products transposed or broadcast
# 96, 24 and 21 us.


class _FirstRowsWeightGrad(torch.autograd.Function):
    """y = x @ w + b over all rows, with dL/dw and dL/db from the first `n` rows only.

    This evaluates the Qs on the stored actions (rows [:n], which train the Qs) and on the policy's
    actions (rows [n:], whose gradient must reach only the policy) in one batched matmul per
    layer instead of two, with the same FLOPs as two separate passes.
    """

    @staticmethod
    def forward(ctx, x: torch.Tensor, w: torch.Tensor, b: torch.Tensor, n: int) -> torch.Tensor:
        ctx.save_for_backward(x, w)
        ctx.n = n
        return torch.baddbmm(b, x, w)

    @staticmethod
    def backward(ctx, grad_y: torch.Tensor):
        x, w = ctx.saved_tensors
        n = ctx.n
        grad_x = torch.matmul(grad_y, w.mT) if ctx.needs_input_grad[0] else None
        grad_w = torch.matmul(x[:, :n].mT, grad_y[:, :n])
        grad_b = grad_y[:, :n].sum(1, keepdim=True)
        return grad_x, grad_w, grad_b, None


class _NarrowOutput(torch.autograd.Function):
    """y = x @ w + b for a narrow w (n, in, out <= NARROW), in the shapes MKL is fast at: the
    forward and the weight gradient transposed, the input gradient of a single output a broadcast
    product. dL/dw and dL/db come from the first `n` rows of the batch (all of them by default)."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, w: torch.Tensor, b: torch.Tensor, n: int) -> torch.Tensor:
        ctx.save_for_backward(x, w)
        ctx.n = n
        return torch.baddbmm(b.mT, w.mT, x.mT).mT

    @staticmethod
    def backward(ctx, grad_y: torch.Tensor):
        x, w = ctx.saved_tensors
        n = ctx.n
        grad_x = None
        if ctx.needs_input_grad[0]:
            grad_x = grad_y * w.mT if w.shape[2] == 1 else torch.bmm(grad_y, w.mT)
        grad_w = torch.bmm(grad_y[:, :n].mT, x[:, :n]).mT
        grad_b = grad_y[:, :n].sum(1, keepdim=True)
        return grad_x, grad_w, grad_b, None


class TwinQ(nn.Module):
    """The twin Q networks Q_1, Q_2 (ReLU MLPs on [obs, action]) as one stacked ensemble."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: list[int], n: int = 2) -> None:
        super().__init__()
        sizes = [obs_dim + act_dim, *hidden, 1]
        self.layers = nn.ModuleList(EnsembleLinear(n, i, o) for i, o in zip(sizes[:-1], sizes[1:]))

    def forward(self, obs_act: torch.Tensor, weight_grad_rows: int | None = None) -> torch.Tensor:
        """(B, obs_dim + act_dim) -> (n, B) Q values; see EnsembleLinear for `weight_grad_rows`."""
        x = obs_act
        for layer in self.layers[:-1]:
            x = torch.relu(layer(x, weight_grad_rows))
        return self.layers[-1](x, weight_grad_rows).squeeze(-1)


class SquashedGaussianPolicy(nn.Module):
    """pi(a|s) = tanh(N(mu(s), sigma(s))): an MLP with mean and log-std heads (one output layer)."""

    def __init__(
        self, obs_dim: int, act_dim: int, hidden: list[int], log_std_min: float, log_std_max: float, activation: str = "tanh"
    ) -> None:
        super().__init__()
        self.net = mlp([obs_dim, *hidden, 2 * act_dim], activation=ACTIVATIONS[activation], output_scale=0.01)
        self.log_std_min, self.log_std_max = log_std_min, log_std_max

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(mean, log_std) of the pre-tanh Gaussian."""
        mean, log_std = self.net(obs).chunk(2, dim=-1)
        return mean, log_std.clamp(self.log_std_min, self.log_std_max)

    def sample(self, obs: torch.Tensor, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """A reparameterised sample a = tanh(mu + sigma * eps) and its log-probability."""
        mean, log_std = self(obs)
        eps = torch.randn(mean.shape, generator=generator, dtype=mean.dtype, device=mean.device)
        return squashed_gaussian(mean, log_std, eps)

    def sample_with(self, obs: torch.Tensor, eps: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The reparameterised sample for given standard-normal noise `eps`, and its log-probability."""
        mean, log_std = self(obs)
        return squashed_gaussian(mean, log_std, eps)


_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
_LOG_2 = math.log(2.0)


def squashed_gaussian(mean: torch.Tensor, log_std: torch.Tensor, eps: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """a = tanh(u), u = mean + exp(log_std) * eps; log pi(a) summed over action dims.

    Change of variables: log pi(a) = log N(u; mean, std) - sum log(1 - tanh(u)^2), with
    log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)) to stay finite where tanh saturates, and
    (u - mean) / std = eps so the Gaussian term needs no division.
    """
    u = mean + log_std.exp() * eps
    log_gauss = -0.5 * eps.pow(2) - log_std - _HALF_LOG_2PI
    log_det = 2.0 * (_LOG_2 - u - nn.functional.softplus(-2.0 * u))
    return torch.tanh(u), (log_gauss - log_det).sum(-1)


def td_target(
    reward: torch.Tensor,
    terminated: torch.Tensor,
    next_q: torch.Tensor,
    next_logp: torch.Tensor,
    alpha: torch.Tensor | float,
    gamma: float,
) -> torch.Tensor:
    """Soft TD target; bootstraps unless the transition was a true terminal (time-outs bootstrap)."""
    return reward + gamma * (1.0 - terminated) * (next_q - alpha * next_logp)


# --------------------------------------------------------------------------------------------
# The algorithm
# --------------------------------------------------------------------------------------------
class SAC(Algorithm):
    """SAC behind the harness interface. `learn(n)` consumes exactly n real env steps; the env and
    its current observation persist between calls, and a checkpoint holds the episode in progress
    (simulator state, time limit, reset RNG), so `load_state_dict` continues it where it was.

    Subclasses (sac-v1) replace the critic: `_build_critic` and `_critic_step`; the policy, the
    actor step, acting, the replay buffer and the update loop are shared."""

    name = "sac"
    Settings = SACSettings

    @classmethod
    def learns_regardless_of_budget(cls, settings) -> bool:
        """Nothing of SAC's (or sac-v1's) follows the budget: one gradient step per env step."""
        return True

    def __init__(self, task: Task, settings: SACSettings, seed: int, device: str = "cpu") -> None:
        super().__init__(task, settings, seed, device)
        s = settings
        obs_dim, act_dim = task.obs_dim, task.act_dim

        # Seeding: networks from a forked global RNG (leaves the caller's torch RNG untouched);
        # separate generators for training samples, minibatch indices / warm-up actions, and `act`.
        seeds = np.random.SeedSequence(seed).generate_state(4)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(seeds[0]))
            self.policy = SquashedGaussianPolicy(
                obs_dim, act_dim, s.policy_hidden, s.log_std_min, s.log_std_max, s.policy_activation
            ).to(self.device)
            # critic: the trained critic modules by name; target: polyak-averaged copies of some of
            # them, under the same names.
            self.critic, self.target = self._build_critic()
        self.log_alpha = nn.Parameter(torch.tensor(math.log(s.init_alpha), device=self.device), requires_grad=s.autotune_alpha)
        self.target_entropy = float(-act_dim if s.target_entropy is None else s.target_entropy)

        # Two Adams (same lr): the critic's, and the actor's for the policy and the temperature. On
        # CPU the fused kernel is the fastest.
        fused = self.device.type in ("cpu", "cuda")
        self._critic_params = [p for m in self.critic.values() for p in m.parameters()]
        self._target_params = [p for m in self.target.values() for p in m.parameters()]
        self._tracked_params = [p for k in self.target for p in self.critic[k].parameters()]
        self._actor_params = [*self.policy.parameters()] + ([self.log_alpha] if s.autotune_alpha else [])
        self.critic_optimizer = torch.optim.Adam(self._critic_params, lr=s.lr, fused=fused)
        self.actor_optimizer = torch.optim.Adam(self._actor_params, lr=s.lr, fused=fused)

        self.train_gen = torch.Generator(device=self.device).manual_seed(int(seeds[1]))
        self.act_gen = torch.Generator(device=self.device).manual_seed(int(seeds[2]))
        self.np_rng = np.random.default_rng(int(seeds[3]))
        self.buffer = ReplayBuffer(s.buffer_size, obs_dim, act_dim)

        self.env = task.make_env()
        self.env.action_space.seed(seed)
        self.obs, _ = self.env.reset(seed=seed)
        self.updates = 0
        self._episode_return, self._episode_length = 0.0, 0
        self._window_returns: list[float] = []
        # Running sums over a log window of: q loss, policy loss, alpha, entropy, mean Q.
        self._stats = torch.zeros(5, device=self.device)
        self._stats_n = 0
        self._window_start = time.perf_counter()

    def _build_critic(self) -> tuple[dict[str, nn.Module], dict[str, nn.Module]]:
        """The twin Qs, and their target copies."""
        self.q = TwinQ(self.task.obs_dim, self.task.act_dim, self.settings.q_hidden).to(self.device)
        self.q_target = copy.deepcopy(self.q).requires_grad_(False)
        return {"q": self.q}, {"q": self.q_target}

    # ---------------------------------------------------------------- acting
    def act(self, obs: np.ndarray, deterministic: bool) -> np.ndarray:
        with torch.no_grad():
            x = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
            if deterministic:
                action = torch.tanh(self.policy(x)[0])
            else:
                action = self.policy.sample(x, self.act_gen)[0]
        return action.cpu().numpy()

    def _explore(self, obs: np.ndarray) -> np.ndarray:
        """The behaviour action: uniform during warm-up, then a policy sample (training RNG)."""
        s = self.settings
        if self.samples < (s.learning_starts if s.random_steps is None else s.random_steps):
            return self.np_rng.uniform(-1.0, 1.0, self.task.act_dim).astype(np.float32)
        with torch.no_grad():
            x = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
            return self.policy.sample(x, self.train_gen)[0].cpu().numpy()

    # ---------------------------------------------------------------- learning
    def learn(self, n_samples: int) -> None:
        with flush_denormals():
            self._learn(n_samples)

    def _learn(self, n_samples: int) -> None:
        s = self.settings
        for _ in range(n_samples):
            action = self._explore(self.obs)
            next_obs, reward, terminated, truncated, _ = self.env.step(action)
            # Only `terminated` is stored: a time-out (truncated) still bootstraps from next_obs.
            self.buffer.add(self.obs, action, float(reward), bool(terminated), next_obs)
            self.samples += 1
            self._episode_return += float(reward)
            self._episode_length += 1
            if terminated or truncated:
                self._window_returns.append(self._episode_return)
                self._episode_return, self._episode_length = 0.0, 0
                self.obs, _ = self.env.reset()
            else:
                self.obs = next_obs

            if self.samples >= s.learning_starts:
                for _ in range(s.gradient_steps):
                    self._update()
            if self.samples % s.log_every == 0:
                self._log_window()

    def _update(self) -> None:
        """One gradient step: the critic's, then the actor's and the temperature's (or all three
        from the pre-update parameters with update_order = "simultaneous"); then the targets."""
        s = self.settings
        b = self.buffer.sample(s.batch_size, self.np_rng)
        if self.device.type != "cpu":
            b = type(b)(*(t.to(self.device, non_blocking=True) for t in b))
        # Noise of the policy samples for s (rows [:B]) and s' (rows [B:]).
        eps = torch.randn((2 * s.batch_size, self.task.act_dim), generator=self.train_gen, device=self.device)
        alpha = self.log_alpha.detach().exp()  # the temperature before this step, in every loss
        if s.update_order == "simultaneous":
            loss, stats = self._losses(b.obs_act, b.obs, b.next_obs, b.reward, b.terminated, eps)
            self.critic_optimizer.zero_grad(set_to_none=True)
            self.actor_optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.critic_optimizer.step()
            self.actor_optimizer.step()
        else:
            q_loss, q_mean = self._critic_step(b, eps, alpha)
            policy_loss, entropy = self._actor_step(b.obs, eps[: s.batch_size], alpha)
            stats = torch.stack([q_loss, policy_loss, alpha, entropy, q_mean])
        with torch.no_grad():
            torch._foreach_lerp_(self._target_params, self._tracked_params, s.tau)
        self.updates += 1
        self._stats += stats  # diagnostics stay tensors on the device: no per-step sync
        self._stats_n += 1

    def _critic_step(self, b: Batch, eps: torch.Tensor, alpha: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """One Adam step on the Q loss; returns (q loss, mean Q) detached."""
        s, n = self.settings, b.obs.shape[0]
        with torch.no_grad():
            next_action, next_logp = self.policy.sample_with(b.next_obs, eps[n:])
            next_q = self.q_target(torch.cat([b.next_obs, next_action], dim=1)).min(0).values
            y = td_target(b.reward, b.terminated, next_q, next_logp, alpha, s.gamma)
        q = self.q(b.obs_act)  # (2, B)
        q_loss = 0.5 * (q - y).pow(2).mean(1).sum()
        self.critic_optimizer.zero_grad(set_to_none=True)
        q_loss.backward()
        self.critic_optimizer.step()
        return q_loss.detach(), q.detach().mean()

    def _actor_step(self, obs: torch.Tensor, eps: torch.Tensor, alpha: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """One Adam step on the policy loss (against the current, just-updated Qs) and, with
        autotune_alpha, the temperature loss; returns (policy loss, entropy) detached."""
        a_pi, logp_pi = self.policy.sample_with(obs, eps)
        q_pi = self.q(torch.cat([obs, a_pi], dim=1)).min(0).values
        policy_loss = (alpha * logp_pi - q_pi).mean()
        entropy = -logp_pi.detach().mean()
        loss = policy_loss
        if self.settings.autotune_alpha:
            # d/d log_alpha = entropy - target: alpha falls while the entropy is above the target.
            loss = loss + self.log_alpha * (entropy - self.target_entropy)
        self.actor_optimizer.zero_grad(set_to_none=True)
        # inputs=: autograd computes no Q weight gradient for the policy loss (it does not move the Qs).
        loss.backward(inputs=self._actor_params)
        self.actor_optimizer.step()
        return policy_loss.detach(), entropy

    def _losses(
        self,
        obs_act: torch.Tensor,
        obs: torch.Tensor,
        next_obs: torch.Tensor,
        reward: torch.Tensor,
        terminated: torch.Tensor,
        eps: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """update_order = "simultaneous": the summed SAC losses of one minibatch from the pre-update
        parameters (one backward moves each network by its own loss only), and (q loss, policy
        loss, alpha, entropy, mean Q)."""
        s = self.settings
        n = obs.shape[0]
        alpha = self.log_alpha.detach().exp()

        # Policy samples for s (reparameterised, for the policy loss) and s' (for the target) in
        # one forward pass; the s' half is used under no_grad only.
        mean, log_std = self.policy(torch.cat([obs, next_obs]))
        actions, logp = squashed_gaussian(mean, log_std, eps)
        a_pi, logp_pi = actions[:n], logp[:n]

        with torch.no_grad():
            next_q = self.q_target(torch.cat([next_obs, actions[n:]], dim=1)).min(0).values
            y = td_target(reward, terminated, next_q, logp[n:], alpha, s.gamma)

        # Q on the stored actions (trains the Qs) and on the policy's actions (trains the policy
        # only: those rows give no weight gradient) in one pass over 2B rows.
        q_both = self.q(torch.cat([obs_act, torch.cat([obs, a_pi], dim=1)]), weight_grad_rows=n)
        q = q_both[:, :n]  # (2, B)
        q_loss = 0.5 * (q - y).pow(2).mean(1).sum()
        q_pi = q_both[:, n:].min(0).values
        policy_loss = (alpha * logp_pi - q_pi).mean()
        loss = q_loss + policy_loss
        entropy = -logp_pi.detach().mean()
        if s.autotune_alpha:
            # d/d log_alpha = entropy - target: alpha falls while the entropy is above the target.
            loss = loss + self.log_alpha * (entropy - self.target_entropy)
        stats = torch.stack([q_loss, policy_loss, alpha, entropy, q.mean()]).detach()
        return loss, stats

    def _log_window(self) -> None:
        now = time.perf_counter()
        row: dict[str, Any] = {"updates": self.updates, "steps_per_s": self.settings.log_every / (now - self._window_start)}
        if self._stats_n:
            q_loss, policy_loss, alpha, entropy, q_mean = (self._stats / self._stats_n).tolist()
            row.update(q_loss=q_loss, policy_loss=policy_loss, alpha=alpha, entropy=entropy, q_mean=q_mean)
        if self._window_returns:
            row["train_return"] = float(np.mean(self._window_returns))
        self.log(**row)
        self._stats.zero_()
        self._stats_n = 0
        self._window_returns = []
        self._window_start = now

    # ---------------------------------------------------------------- the agent (what `act` needs)
    def agent_state(self) -> dict[str, Any]:
        """The policy and the acting generator (no critic, optimisers or replay buffer)."""
        return {"samples": self.samples, "policy": copy.deepcopy(self.policy.state_dict()), "act_gen": self.act_gen.get_state()}

    def load_agent_state(self, state: dict[str, Any]) -> None:
        self.samples = int(state["samples"])
        self.policy.load_state_dict(state["policy"])
        self.act_gen.set_state(state["act_gen"])

    # ---------------------------------------------------------------- save / restore
    def state_dict(self) -> dict[str, Any]:
        """A snapshot (copies, not views of the live tensors) of everything learning depends on."""
        nets = copy.deepcopy(
            {
                "policy": self.policy.state_dict(),
                **{k: m.state_dict() for k, m in self.critic.items()},
                **{f"{k}_target": m.state_dict() for k, m in self.target.items()},
                "log_alpha": self.log_alpha.detach(),
                "critic_optimizer": self.critic_optimizer.state_dict(),
                "actor_optimizer": self.actor_optimizer.state_dict(),
            }
        )
        return {
            "samples": self.samples,
            "updates": self.updates,
            **nets,
            "train_gen": self.train_gen.get_state(),
            "act_gen": self.act_gen.get_state(),
            "np_rng": self.np_rng.bit_generator.state,
            "env": get_env_state(self.env),
            "obs": torch.from_numpy(np.asarray(self.obs).copy()),
            "episode": [self._episode_return, self._episode_length],
            "window_returns": list(self._window_returns),
            "stats": self._stats.clone(),
            "stats_n": self._stats_n,
            "buffer": self.buffer.state_dict(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.samples, self.updates = int(state["samples"]), int(state["updates"])
        self.policy.load_state_dict(state["policy"])
        for k, m in self.critic.items():
            m.load_state_dict(state[k])
        for k, m in self.target.items():
            m.load_state_dict(state[f"{k}_target"])
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        # Adam's load_state_dict keeps the given tensors as its state (no copy): copy, so that two
        # agents restored from one state do not share moment buffers.
        self.critic_optimizer.load_state_dict(copy.deepcopy(state["critic_optimizer"]))
        self.actor_optimizer.load_state_dict(copy.deepcopy(state["actor_optimizer"]))
        self.train_gen.set_state(state["train_gen"])
        self.act_gen.set_state(state["act_gen"])
        self.np_rng.bit_generator.state = state["np_rng"]
        self.buffer.load_state_dict(state["buffer"])
        # The episode in progress continues where it was (simulator state, time limit, reset RNG).
        set_env_state(self.env, state["env"])
        self.obs = state["obs"].numpy()
        self._episode_return, self._episode_length = float(state["episode"][0]), int(state["episode"][1])
        self._window_returns = list(state["window_returns"])
        self._stats.copy_(state["stats"])
        self._stats_n = int(state["stats_n"])
