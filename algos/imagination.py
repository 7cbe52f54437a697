"""Imagined rollouts: the policy and the learned model stepped together, batched.

`n_rollouts` rollouts of `horizon` steps start from fresh draws of the task's reset distribution;
rewards and dones come from the task's batched functions of (obs, action, next_obs), which see the
sampled actions unclipped (only the model's input is clipped); a rollout that terminates restarts
from another fresh reset state. The result is a `TransitionBatch` of n_rollouts × horizon samples laid
out rollout by rollout, each rollout's last step a time-out, for the same TRPO update as real data.

Speed: 3.2M imagined steps per SLBO stage are 400,000 sequential steps of batch 8, so each step's
cost is its number of kernel launches. Policy and model share one state normaliser, so a rollout
stays in normalised coordinates: the policy's first layer and the model's state half of its first
layer are one matmul, the model's last layer has its output de-normalisation and the
re-normalisation of the next state folded into its weights, the action noise is drawn for the
whole rollout at once, states are written in place into one (horizon + 1) buffer, and biases are
weight rows against a column of ones (plain matmuls), and the model's ±100 clip is one clamp.
States return to raw units for the termination test once per block of steps (`imagine`), and for
the rewards and TRPO once, at the end. In PyTorch a step is 12 kernels; where numba runs, a block
of steps is one compiled call (`compiled.imagined_steps`, the same weights feature-major), whose
step is the 500x500 product at batch 8 (about 80 of its 100 µs on a 2-core AVX2 EPYC, BLAS's speed
at this shape) and little else.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from algos.base import RewardFn, TerminationFn
from algos.common import compiled
from algos.common.policy import GaussianPolicy
from algos.common.trpo_step import TransitionBatch
from algos.dynamics import PREDICTION_CLIP, DynamicsModel


def check_fused_architecture(policy: GaussianPolicy, model: DynamicsModel) -> None:
    """The fused step supports a Linear/Tanh policy mean, a Linear/ReLU `DynamicsModel` and one
    state normaliser shared by both; anything else needs `imagine_plain` (kernels=plain)."""
    if type(model) is not DynamicsModel or type(policy) is not GaussianPolicy:
        raise TypeError(
            f"the fused imagined step supports GaussianPolicy + DynamicsModel, not "
            f"{type(policy).__name__} + {type(model).__name__}: set kernels=plain"
        )
    if not all(isinstance(m, (nn.Linear, nn.Tanh)) for m in policy.mean_net) or not all(
        isinstance(m, (nn.Linear, nn.ReLU)) for m in model.net
    ):
        raise TypeError("the fused imagined step supports a Linear/Tanh policy and a Linear/ReLU model: set kernels=plain")
    if model.state_normaliser is not policy.normaliser:
        raise ValueError("imagine: the policy and the model must share one state normaliser")


class _FusedStep:
    """Frozen weights of policy + model arranged for one normalised imagined step.

    Every layer with a bias takes an input with a trailing column of ones and has its bias as the
    last row of its weight matrix: a plain matmul is ~3 µs cheaper than `addmm` with a broadcast
    bias at batch 8, and there are five of them per step."""

    def __init__(self, policy: GaussianPolicy, model: DynamicsModel) -> None:
        check_fused_architecture(policy, model)
        norm = policy.normaliser
        self.mean, self.std = norm.mean.float(), norm.std.float()
        pol = [m for m in policy.mean_net if isinstance(m, nn.Linear)]
        dyn = [m for m in model.net if isinstance(m, nn.Linear)]
        d = norm.dim
        self.policy_hidden = pol[0].out_features

        def with_bias_row(weight_t: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:  # (in + 1, out)
            return torch.cat([weight_t, bias[None]], 0).contiguous()

        w_model_in = dyn[0].weight.detach().T  # (d + act_dim, hidden)
        self.w_in = with_bias_row(
            torch.cat([pol[0].weight.detach().T, w_model_in[:d]], 1), torch.cat([pol[0].bias.detach(), dyn[0].bias.detach()])
        )
        self.w_action = w_model_in[d:].contiguous()
        self.policy_layers = [with_bias_row(m.weight.detach().T, m.bias.detach()) for m in pol[1:-1]]
        self.policy_last = pol[-1].weight.detach().T.contiguous()
        self.policy_last_bias = pol[-1].bias.detach().clone()
        self.model_hidden = [with_bias_row(m.weight.detach().T, m.bias.detach()) for m in dyn[1:-1]]
        # s'_n = s_n + (Δ_n σ_Δ + μ_Δ) / σ_s (σ_Δ raw, σ_s floored): fold that affine map into the
        # last layer; its extra output column is zero, so the states' column of ones stays one.
        diff = model.diff_normaliser
        scale = (diff.raw_std / norm.std).float()
        w_out = with_bias_row(
            dyn[-1].weight.detach().T * scale, ((dyn[-1].bias.detach().double() * diff.raw_std + diff.mean) / norm.std).float()
        )
        self.w_out = torch.cat([w_out, torch.zeros(len(w_out), 1)], 1).contiguous()
        # The model's clip: normalise, clip to ±100, un-normalise with the raw σ_s; back in these
        # coordinates that is clip(s'_n)·(σ_s raw / σ_s floored), a factor of 1 except on a
        # dimension that never varied (σ_s = 0: factor 0, clip bounds [0, 0]). The column of ones
        # keeps bounds ±100 and factor 1.
        factor = torch.cat([(norm.raw_std / norm.std).float(), torch.ones(1)])
        self.clip_low = torch.where(factor == 0, 0.0, -PREDICTION_CLIP)
        self.clip_high = torch.where(factor == 0, 0.0, PREDICTION_CLIP)
        self.clip_factor = factor if bool(((factor != 0) & (factor != 1)).any()) else None
        self.action_std = policy.log_std.detach().exp()
        self.feature_major = self._feature_major() if compiled.available() else None
        if self.feature_major is None:
            compiled.note_unavailable()

    def _feature_major(self) -> tuple:
        """The same weights transposed for `compiled.imagined_steps` (layer by layer (out, in + 1))."""

        def numpy(x: torch.Tensor) -> np.ndarray:
            return np.ascontiguousarray(x.numpy(), dtype=np.float32)

        def stacked(layers: list[torch.Tensor]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            shapes = np.array([w.T.shape for w in layers], dtype=np.int64).reshape(-1, 2)
            offsets = np.cumsum([0] + [w.numel() for w in layers[:-1]]).astype(np.int64)[: len(layers)]
            flat = np.concatenate([numpy(w.T).ravel() for w in layers]) if layers else np.zeros(0, np.float32)
            return flat, shapes, offsets

        factor = self.clip_factor if self.clip_factor is not None else torch.ones(len(self.clip_low))
        return (
            numpy(self.w_in.T),
            self.policy_hidden,
            *stacked(self.policy_layers),
            numpy(self.policy_last.T),
            numpy(self.w_action.T),
            *stacked(self.model_hidden),
            numpy(self.w_out.T),
            numpy(self.clip_low),
            numpy(self.clip_high),
            numpy(factor),
        )


def _with_ones(rows: int, width: int) -> tuple[torch.Tensor, torch.Tensor]:
    """A (rows, width + 1) buffer whose last column is one, and the view of its first `width`."""
    buffer = torch.ones((rows, width + 1))
    return buffer, buffer[:, :width]


ResetFn = Callable[[int], np.ndarray]  # k -> (k, obs_dim) raw start states, fresh draws


class FreshResets:
    """Imagined (re)starts drawn fresh from the task's reset distribution, as the reference's
    virtual env does (`env.reset()` for every start): a dedicated env of the task, reset in blocks
    of `block` ahead of use; every state is handed out once. Seeded apart from the collection env,
    so drawing starts never moves the real data's stream."""

    def __init__(self, env: gym.Env, seed: int, block: int = 256) -> None:
        self.env, self.block = env, block
        self._seed: int | None = int(np.random.SeedSequence([seed, 4]).generate_state(1)[0])
        self._pool = np.zeros((0, env.observation_space.shape[0]), np.float32)

    def __call__(self, k: int) -> np.ndarray:
        if len(self._pool) < k:
            fresh = [self._reset() for _ in range(max(self.block, k - len(self._pool)))]
            self._pool = np.concatenate([self._pool, np.asarray(fresh, dtype=np.float32)])
        out, self._pool = self._pool[:k], self._pool[k:]
        return out

    def _reset(self) -> np.ndarray:
        obs, _ = self.env.reset(seed=self._seed)
        self._seed = None
        return obs

    def state_dict(self) -> dict[str, Any]:
        return {
            "pool": torch.from_numpy(self._pool.copy()),
            "seed": self._seed,
            "rng": self.env.unwrapped.np_random.bit_generator.state,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._pool = state["pool"].numpy().copy()
        self._seed = state["seed"]
        self.env.unwrapped.np_random.bit_generator.state = state["rng"]


def resampled(states: np.ndarray, rng: np.random.Generator) -> ResetFn:
    """Starts drawn with replacement from a fixed set of states (tests; not the reference's way)."""
    states = np.asarray(states, dtype=np.float32)
    return lambda k: states[rng.integers(len(states), size=k)]


# How many steps run between looks for ended rollouts. A look costs about LOOK_COST steps; an
# end found in a block of B costs the (B - 1) / 2 steps after it on average, redone. With e ends
# per step the cost per step is LOOK_COST / B + e (B - 1) / 2, least at B = sqrt(2 LOOK_COST / e).
# e is estimated as the rollouts go, from a prior of one end in 64 steps (B = 8); once SLBO learns,
# 0.1-0.6% of a rollout's steps end (e = 0.008-0.05 for 8 rollouts, B = 4-11). LOOK_COST is
# measured (benchmarks/bench_imagine.py: walker2d's per-step look against the best fixed block).
LOOK_COST, PRIOR_STEPS_PER_END, MAX_CHECK_EVERY = 0.5, 64, 64


@torch.no_grad()
def imagine_plain(
    policy: GaussianPolicy,
    model: torch.nn.Module,
    resets: ResetFn,
    reward_fn: RewardFn,
    termination_fn: TerminationFn | None,
    n_rollouts: int,
    horizon: int,
    rng: np.random.Generator,
) -> TransitionBatch:
    """The plain twin of `imagine`, and what a new policy or model class plugs into: step by step,
    a = policy(s) + σ·ε with the same noise draws, s' = model(s, a) (which clips its action input
    and its prediction), dones from the task (and from a non-finite prediction, which then stays
    at s), restarts from fresh reset states."""
    starts = resets(n_rollouts)
    obs_dim, act_dim = starts.shape[1], policy.act_dim
    noise = torch.from_numpy(rng.standard_normal((horizon, n_rollouts, act_dim), dtype=np.float32))
    std = policy.log_std.detach().exp()
    s = torch.from_numpy(np.asarray(starts, dtype=np.float32))
    rows: dict[str, list[torch.Tensor]] = {"obs": [], "actions": [], "next_obs": [], "terminals": []}
    for t in range(horizon):
        a = policy(s) + std * noise[t]
        s_next = model(s, a)
        done = torch.zeros(n_rollouts, dtype=torch.bool)
        if termination_fn is not None:
            done = termination_fn(s, a, s_next).bool()
        diverged = ~torch.isfinite(s_next).all(-1)
        if diverged.any():
            s_next = torch.where(diverged[:, None], s, s_next)
            done = done | diverged
        for key, value in zip(rows, (s, a, s_next, done)):
            rows[key].append(value)
        s = s_next
        if done.any():
            s = s.clone()
            s[done] = torch.from_numpy(np.asarray(resets(int(done.sum())), dtype=np.float32))

    def rollout_major(key: str) -> torch.Tensor:  # (horizon, n, ...) -> each rollout's steps consecutive
        x = torch.stack(rows[key]).transpose(0, 1)
        return x.reshape(n_rollouts * horizon, *x.shape[2:]).contiguous()

    obs, actions, next_obs, terminals = (rollout_major(k) for k in rows)
    timeouts = torch.zeros_like(terminals)
    timeouts[horizon - 1 :: horizon] = True
    timeouts &= ~terminals
    rewards = reward_fn(obs, actions, next_obs).float()
    return TransitionBatch(obs, actions, rewards, next_obs.reshape(-1, obs_dim), terminals, timeouts)


@torch.no_grad()
def imagine(
    policy: GaussianPolicy,
    model: DynamicsModel,
    resets: ResetFn,
    reward_fn: RewardFn,
    termination_fn: TerminationFn | None,
    n_rollouts: int,
    horizon: int,
    rng: np.random.Generator,
    check_every: int | None = None,
) -> TransitionBatch:
    """`resets(k)`: k raw start states (e.g. `FreshResets`); `rng` draws the actions' noise.
    `termination_fn` None: the task never terminates early (only non-finite predictions end a rollout).

    A rollout ends where the task says it terminates or where the model's prediction is not finite;
    it restarts from a fresh start state on the next step. Looking for ends after every step
    costs about half a step (the termination test in raw units, the finiteness sum: small
    kernels), so the steps run in blocks and each block is looked at once, its termination test one
    batched call. A block with an end at step t keeps steps up to t, ends and restarts the rollouts
    there exactly as a per-step look would, and runs again from t + 1: rows of a matmul do not
    depend on each other's values, so the result is the per-step one bit for bit, as the tests
    check. Blocks follow how often rollouts end (`LOOK_COST`); a task that never terminates starts
    with the whole horizon. `check_every`: a fixed block length instead (1: after every step)."""
    return _rollouts(_FusedStep(policy, model), resets(n_rollouts), resets, reward_fn, termination_fn, horizon, rng, check_every)


def _rollouts(
    f: _FusedStep,
    starts: np.ndarray,
    resets: ResetFn,
    reward_fn: RewardFn,
    termination_fn: TerminationFn | None,
    horizon: int,
    rng: np.random.Generator,
    check_every: int | None = None,
) -> TransitionBatch:
    """Imagined rollouts through the fused step: blocks of steps, one look for ends per block."""
    r = _Rollouts(f, starts, resets, termination_fn, horizon, rng)
    t = 0
    while t < horizon:
        t_end = min(t + r.block_length(t, check_every), horizon)
        r.run(t, t_end)
        end = r.first_end(t, t_end)
        if end is None:
            t = t_end
        else:
            t = r.restart_ended(*end, t_end) + 1
    return r.batch(reward_fn)


class _Rollouts:
    """The state of one batch of imagined rollouts: normalised states with a column of ones,
    the actions' noise, and scratch buffers made once (at batch 8, creating a view costs as much
    as a small kernel)."""

    def __init__(
        self,
        f: _FusedStep,
        starts: np.ndarray,
        resets: ResetFn,
        termination_fn: TerminationFn | None,
        horizon: int,
        rng: np.random.Generator,
    ) -> None:
        (n, obs_dim), act_dim = starts.shape, f.w_action.shape[0]
        self.f, self.resets, self.termination_fn, self.horizon = f, resets, termination_fn, horizon
        self.n, self.obs_dim, self.act_dim = n, obs_dim, act_dim
        # Sampled action = mean(s) + σ·ε; the policy's last bias goes in with the noise. A step adds
        # the mean in place; the noise is kept for the steps that are redone.
        self.noise = torch.from_numpy(rng.standard_normal((horizon, n, act_dim), dtype=np.float32))
        self.noise.mul_(f.action_std).add_(f.policy_last_bias)
        self.actions = self.noise.clone()
        # Normalised states, plus the column of ones; states[t + 1] follows states[t].
        self.states = torch.empty((horizon + 1, n, obs_dim + 1))
        self.states[0] = self.normalised(starts)
        self.terminals = torch.zeros((horizon, n), dtype=torch.bool)
        self.predicted_at_end: dict[int, tuple[torch.Tensor, torch.Tensor]] = {}  # t -> (ended rows, predictions)
        self.n_ends = 0
        self.state_at, self.action_at = self.states.unbind(0), self.actions.unbind(0)
        self.states_np = self.states.numpy()  # the finiteness sum: numpy's costs half of torch's at this size
        self.actions_np = self.actions.numpy()
        # Each hidden layer's activations go into the first columns of a buffer whose last column
        # is one (the next layer's bias).
        self.z = torch.empty((n, f.w_in.shape[1]))
        self.z_policy, self.z_model = self.z[:, : f.policy_hidden], self.z[:, f.policy_hidden :]
        self.policy_in = [_with_ones(n, w.shape[0] - 1) for w in f.policy_layers]  # inputs of hidden layers 2...
        self.policy_pre = [torch.empty((n, w.shape[1])) for w in f.policy_layers]
        self.policy_out = torch.empty((n, f.policy_last.shape[0]))  # input of the last layer
        self.model_in = [_with_ones(n, w.shape[0] - 1) for w in f.model_hidden + [f.w_out]]
        self.model_pre = [torch.empty((n, w.shape[1])) for w in f.model_hidden]
        self.clipped = torch.empty((n, act_dim))

    def normalised(self, raw: np.ndarray) -> torch.Tensor:  # with the column of ones
        x = (torch.from_numpy(np.asarray(raw, dtype=np.float32)) - self.f.mean) / self.f.std
        return torch.cat([x, torch.ones(len(x), 1)], 1)

    def unnormalised(self, x: torch.Tensor) -> torch.Tensor:  # (..., d + 1) -> (..., d) raw units
        return x[..., : self.obs_dim] * self.f.std + self.f.mean

    def run(self, t0: int, t1: int) -> None:
        """Steps t0..t1-1: one compiled call (`compiled.imagined_steps`) where numba runs, else
        `step` after step."""
        if self.f.feature_major is not None:
            compiled.imagined_steps(self.states_np, self.actions_np, t0, t1, self.f.feature_major)
        else:
            for t in range(t0, t1):
                self.step(t)

    def step(self, t: int) -> None:
        """states[t + 1] from states[t]: the policy's action, then the model's prediction."""
        f = self.f
        s, a, s_next = self.state_at[t], self.action_at[t], self.state_at[t + 1]
        torch.mm(s, f.w_in, out=self.z)
        x = self.policy_out if not f.policy_layers else self.policy_in[0][1]
        torch.tanh(self.z_policy, out=x)
        for i, w in enumerate(f.policy_layers):
            x_next = self.policy_out if i + 1 == len(f.policy_layers) else self.policy_in[i + 1][1]
            torch.tanh(torch.mm(self.policy_in[i][0], w, out=self.policy_pre[i]), out=x_next)
        a.addmm_(self.policy_out, f.policy_last)
        self.z_model.addmm_(torch.clamp(a, -1.0, 1.0, out=self.clipped), f.w_action)
        torch.clamp_min(self.z_model, 0.0, out=self.model_in[0][1])
        for i, w in enumerate(f.model_hidden):
            torch.clamp_min(torch.mm(self.model_in[i][0], w, out=self.model_pre[i]), 0.0, out=self.model_in[i + 1][1])
        torch.addmm(s, self.model_in[-1][0], f.w_out, out=s_next)
        s_next.clamp_(f.clip_low, f.clip_high)
        if f.clip_factor is not None:
            s_next.mul_(f.clip_factor)

    def block_length(self, t: int, check_every: int | None) -> int:
        """Steps to run before the next look for ends (`LOOK_COST`)."""
        if check_every is not None:
            return check_every
        if self.termination_fn is None and self.n_ends == 0:
            return self.horizon
        high = self.horizon if self.termination_fn is None else MAX_CHECK_EVERY
        ends_per_step = (self.n_ends + 1) / (t + PRIOR_STEPS_PER_END)
        return max(1, min(high, round(math.sqrt(2 * LOOK_COST / ends_per_step))))

    def first_end(self, t0: int, t1: int) -> tuple[int, torch.Tensor, torch.Tensor] | None:
        """The first step in [t0, t1) where a rollout ends: (step, ended rows, diverged rows)."""
        ended = diverged = None
        if not math.isfinite(self.states_np[t0 + 1 : t1 + 1].sum()):  # inf or NaN anywhere shows
            ended = diverged = ~torch.isfinite(self.states[t0 + 1 : t1 + 1]).all(-1)
        if self.termination_fn is not None:
            k, n = t1 - t0, self.n
            raw = self.unnormalised(self.states[t0 : t1 + 1])  # (k + 1, n, d): the block's states and next states
            done = self.termination_fn(
                raw[:-1].reshape(k * n, self.obs_dim),
                self.actions[t0:t1].reshape(k * n, self.act_dim),
                raw[1:].reshape(k * n, self.obs_dim),
            ).reshape(k, n)
            ended = done if ended is None else done | ended
        if ended is None:
            return None
        steps_with_end = ended.numpy().any(1)  # numpy: cheaper than torch's reductions at this size
        if not steps_with_end.any():
            return None
        i = int(steps_with_end.argmax())
        return t0 + i, ended[i], (diverged[i] if diverged is not None else torch.zeros_like(ended[i]))

    def restart_ended(self, t: int, done: torch.Tensor, diverged: torch.Tensor, t_end: int) -> int:
        """End the rollouts `done` at step t, restart them from fresh starts, and mark the steps
        after t in the block to be redone. Returns t."""
        s, s_next = self.state_at[t], self.state_at[t + 1]
        # A model that diverges ends its rollout rather than feeding inf/NaN to TRPO; the step
        # stays where it was.
        s_next[diverged] = s[diverged]
        self.terminals[t] = done
        self.predicted_at_end[t] = (done, s_next[done].clone())
        s_next[done] = self.normalised(self.resets(int(done.sum())))
        self.actions[t + 1 : t_end] = self.noise[t + 1 : t_end]  # the steps after the end are redone
        self.n_ends += 1
        return t

    def batch(self, reward_fn: RewardFn) -> TransitionBatch:
        """The transitions in raw units, rollout-major (each rollout's steps consecutive, as TRPO's
        GAE expects); an ended rollout's last next state is the model's prediction, not the restart."""
        obs_dim, horizon = self.obs_dim, self.horizon
        states = self.states[..., :obs_dim]
        next_states = states[1:].clone()
        for t, (rows, predicted) in self.predicted_at_end.items():
            next_states[t][rows] = predicted[:, :obs_dim]

        def raw(x: torch.Tensor) -> torch.Tensor:  # (horizon, n, d) normalised -> rollout-major raw rows
            return (x.transpose(0, 1).reshape(-1, obs_dim) * self.f.std + self.f.mean).contiguous()

        obs, next_obs = raw(states[:-1]), raw(next_states)
        actions = self.actions.transpose(0, 1).reshape(-1, self.act_dim).contiguous()
        terminals = self.terminals.T.reshape(-1).contiguous()
        timeouts = torch.zeros_like(terminals)
        timeouts[horizon - 1 :: horizon] = True
        timeouts &= ~terminals
        # As the real env, the reward function sees the sampled actions unclipped (only the model's
        # input is clipped); HalfCheetah's reward clips inside itself.
        rewards = reward_fn(obs, actions, next_obs).float()
        return TransitionBatch(obs, actions, rewards, next_obs, terminals, timeouts)
