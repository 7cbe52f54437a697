"""Imagined rollouts: the policy and the learned model stepped together, batched.

`n_rollouts` rollouts of `horizon` steps start from real reset states; rewards and dones come from
the task's batched functions of (obs, action, next_obs); a rollout that terminates restarts from a
fresh real reset state. The result is a `TransitionBatch` of n_rollouts × horizon samples laid
out rollout by rollout, each rollout's last step a time-out, for the same TRPO update as real data.

Speed: 3.2M imagined steps per SLBO stage are 400,000 sequential steps of batch 8, so each step's
cost is its number of kernel launches. Policy and model share one state normaliser, so a rollout
stays in normalised coordinates: the policy's first layer and the model's state half of its first
layer are one matmul, the model's last layer has its output de-normalisation and the
re-normalisation of the next state folded into its weights, the action noise is drawn for the
whole rollout at once, and states are written in place into one (horizon + 1) buffer. States
return to raw units once, at the end, for the rewards, dones and TRPO.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from algos.base import RewardFn, TerminationFn
from algos.common.policy import GaussianPolicy
from algos.common.trpo_step import TransitionBatch
from algos.dynamics import DynamicsModel


class _FusedStep:
    """Frozen weights of policy + model arranged for one normalised imagined step."""

    def __init__(self, policy: GaussianPolicy, model: DynamicsModel) -> None:
        if model.state_normaliser is not policy.normaliser:
            raise ValueError("imagine: the policy and the model must share one state normaliser")
        norm = policy.normaliser
        self.mean, self.std = norm.mean.float(), norm.std.float()
        pol = [m for m in policy.mean_net if isinstance(m, nn.Linear)]
        dyn = [m for m in model.net if isinstance(m, nn.Linear)]
        d = norm.dim
        self.policy_hidden = pol[0].out_features
        w_model_in = dyn[0].weight.detach().T  # (d + act_dim, hidden)
        self.w_in = torch.cat([pol[0].weight.detach().T, w_model_in[:d]], 1).contiguous()
        self.b_in = torch.cat([pol[0].bias.detach(), dyn[0].bias.detach()])
        self.w_action = w_model_in[d:].contiguous()
        self.policy_layers = [(m.weight.detach().T.contiguous(), m.bias.detach().clone()) for m in pol[1:]]
        self.model_hidden = [(m.weight.detach().T.contiguous(), m.bias.detach().clone()) for m in dyn[1:-1]]
        # s'_n = s_n + (Δ_n σ_Δ + μ_Δ) / σ_s: fold that affine map into the last layer.
        diff = model.diff_normaliser
        scale = (diff.std / norm.std).float()
        self.w_out = (dyn[-1].weight.detach().T * scale).contiguous()
        self.b_out = ((dyn[-1].bias.detach().double() * diff.std + diff.mean) / norm.std).float()
        self.action_std = policy.log_std.detach().exp()


@torch.no_grad()
def imagine(policy: GaussianPolicy, model: DynamicsModel, reset_states: np.ndarray, reward_fn: RewardFn,
            termination_fn: TerminationFn | None, n_rollouts: int, horizon: int,
            rng: np.random.Generator) -> TransitionBatch:
    """`termination_fn` None: the task never terminates early (only non-finite predictions end a rollout)."""
    f = _FusedStep(policy, model)
    obs_dim, act_dim = reset_states.shape[1], policy.act_dim
    resets = (torch.from_numpy(np.asarray(reset_states, dtype=np.float32)) - f.mean) / f.std

    def draw_resets(k: int) -> torch.Tensor:
        return resets[torch.from_numpy(rng.integers(len(resets), size=k))]

    # Sampled action = mean(s) + σ·ε; the policy's last bias goes in with the noise.
    w_last, b_last = f.policy_layers[-1]
    actions = torch.from_numpy(rng.standard_normal((horizon, n_rollouts, act_dim), dtype=np.float32))
    actions.mul_(f.action_std).add_(b_last)
    states = torch.empty((horizon + 1, n_rollouts, obs_dim))  # normalised; states[t + 1] follows states[t]
    states[0] = draw_resets(n_rollouts)
    terminals = torch.zeros((horizon, n_rollouts), dtype=torch.bool)
    predicted_at_end: dict[int, tuple[torch.Tensor, torch.Tensor]] = {}  # t -> (ended rows, their predictions)
    # Per-step views and scratch buffers made once: at batch 8, creating a view costs as much as a
    # small kernel.
    state_at, action_at = states.unbind(0), actions.unbind(0)
    z = torch.empty((n_rollouts, f.w_in.shape[1]))
    z_policy, z_model = z[:, : f.policy_hidden], z[:, f.policy_hidden :]
    policy_h = [torch.empty((n_rollouts, w.shape[1])) for w, _ in f.policy_layers[:-1]]
    model_h = [torch.empty((n_rollouts, w.shape[1])) for w, _ in f.model_hidden]
    first_h = torch.empty((n_rollouts, f.w_action.shape[1]))
    clipped = torch.empty((n_rollouts, act_dim))
    for t in range(horizon):
        s, a, s_next = state_at[t], action_at[t], state_at[t + 1]
        torch.addmm(f.b_in, s, f.w_in, out=z)
        x = z_policy.tanh_()
        for (w, b), out in zip(f.policy_layers[:-1], policy_h):
            x = torch.addmm(b, x, w, out=out).tanh_()
        a.addmm_(x, w_last)
        x = torch.addmm(z_model, torch.clamp(a, -1.0, 1.0, out=clipped), f.w_action, out=first_h).relu_()
        for (w, b), out in zip(f.model_hidden, model_h):
            x = torch.addmm(b, x, w, out=out).relu_()
        torch.addmm(f.b_out, x, f.w_out, out=s_next).add_(s)
        done = None
        if termination_fn is not None:
            done = termination_fn(s * f.std + f.mean, a, s_next * f.std + f.mean)
        if not math.isfinite(s_next.sum().item()):  # one cheap reduction; inf or NaN anywhere shows
            # A model that diverges ends its rollout rather than feeding inf/NaN to TRPO.
            diverged = ~torch.isfinite(s_next).all(-1)
            s_next[diverged] = s[diverged]
            done = diverged if done is None else done | diverged
        if done is not None and done.any():
            terminals[t] = done
            predicted_at_end[t] = (done, s_next[done].clone())
            s_next[done] = draw_resets(int(done.sum()))
    next_states = states[1:].clone()
    for t, (rows, predicted) in predicted_at_end.items():
        next_states[t][rows] = predicted

    def raw(x: torch.Tensor) -> torch.Tensor:  # (horizon, n, d) normalised -> rollout-major raw rows
        return (x.transpose(0, 1).reshape(-1, obs_dim) * f.std + f.mean).contiguous()

    # Rollout-major order: each rollout's steps are consecutive, as TRPO's GAE expects.
    obs, next_obs = raw(states[:-1]), raw(next_states)
    actions = actions.transpose(0, 1).reshape(-1, act_dim).contiguous()
    terminals = terminals.T.reshape(-1).contiguous()
    timeouts = torch.zeros_like(terminals)
    timeouts[horizon - 1 :: horizon] = True
    timeouts &= ~terminals
    # The real env receives clipped actions (as in collection), so the rewards see them too.
    rewards = reward_fn(obs, actions.clamp(-1.0, 1.0), next_obs).float()
    return TransitionBatch(obs, actions, rewards, next_obs, terminals, timeouts)
