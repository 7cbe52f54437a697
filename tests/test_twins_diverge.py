"""Both sides of every comparison made to differ: a discount apart from the trace parameter,
targets moved away from the online networks, tasks that terminate, options passed through a
constructor checked by what the trained object then does, clips where they clip, and fast kernels
against their plain twins at settings where the two could part.

Each test names the bugs that were planted (one at a time, by hand, then put back) and made it fail."""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import pytest
import torch
from test_sac import _Task as TerminatingTask
from torch.func import functional_call

import algos
import algos.slbo as slbo_module
from algos.common.gae import gae_advantages
from algos.common.normaliser import RunningNormaliser
from algos.common.policy import GaussianPolicy
from algos.common.trpo_step import (
    TransitionBatch,
    TRPOSettings,
    flat_params,
    mean_kl,
    policy_params,
    policy_step,
    trpo_update,
    values_of,
)
from algos.common.value import PlainValueFitter, ValueFunction
from algos.sac import SAC, SACSettings
from algos.sac_v1 import SACv1, SACv1Settings
from harness.tasks import get_task

torch.set_num_threads(1)

SAC_SMALL = dict(learning_starts=100, batch_size=32, buffer_size=10_000, q_hidden=[32, 32], log_every=100)


def _adam_fit(value_fn: ValueFunction, obs_n, targets, lr, epochs, batch_size, seed, drop_last=False) -> None:
    """The reference value fit: autograd and torch.optim.Adam over the same shuffled minibatches."""
    opt = torch.optim.Adam(value_fn.net.parameters(), lr=lr)
    g = torch.Generator().manual_seed(seed)
    n = len(targets)
    for _ in range(epochs):
        perm = torch.randperm(n, generator=g)
        for start in range(0, n, batch_size):
            idx = perm[start : start + batch_size]
            if drop_last and len(idx) < batch_size:
                break
            loss = (value_fn.net(obs_n[idx]).squeeze(-1) - targets[idx]).pow(2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()


# --- GAE: gamma and lambda apart --------------------------------------------------------------
def test_gae_with_the_discount_apart_from_the_trace_parameter():
    """gamma 0.9, lambda 0.5 (the older by-hand case has them equal, where swapping them changes
    nothing). Planted bugs that fail it: lambda in the one-step bootstrap (`rewards + lam *
    not_terminal ...`); gamma squared in the trace (`carry = gamma * gamma ...`)."""
    rewards = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    values = np.array([0.5, 1.0, 1.5, 2.0, 2.5])
    next_values = np.array([1.0, 4.0, 2.0, 8.0, 6.0])
    terminals = np.array([0, 0, 0, 1, 0], bool)
    ends = np.array([0, 1, 0, 1, 0], bool)
    adv = gae_advantages(rewards, values, next_values, terminals, ends, gamma=0.9, lam=0.5)
    # gamma * lambda = 0.45. d0 = 1 + .9 - .5 = 1.4; d1 = 2 + 3.6 - 1 = 4.6 (time-out: bootstrapped);
    # d2 = 3 + 1.8 - 1.5 = 3.3; d3 = 4 - 2 = 2 (terminal); d4 = 5 + 5.4 - 2.5 = 7.9.
    # A4 = 7.9; A3 = 2; A2 = 3.3 + .45 * 2 = 4.2; A1 = 4.6; A0 = 1.4 + .45 * 4.6 = 3.47
    np.testing.assert_allclose(adv, [3.47, 4.6, 4.2, 2.0, 7.9])


def _update_setting(n: int = 230, seed: int = 0):
    torch.manual_seed(seed)
    norm = RunningNormaliser(3)
    policy, value_fn = GaussianPolicy(norm, 2), ValueFunction(norm, (16, 16))
    with torch.no_grad():  # a value function that predicts something, so V(s') matters in GAE
        for p in value_fn.net.parameters():
            p.add_(0.3 * torch.randn_like(p))
    obs = torch.randn(n, 3) * 2 + 1
    norm.update(obs)
    terminals = torch.zeros(n, dtype=torch.bool)
    terminals[[40, 130]] = True
    timeouts = (torch.arange(n) % 70 == 69) & ~terminals
    batch = TransitionBatch(obs, torch.randn(n, 2), torch.randn(n) + 1.0, torch.randn(n, 3) * 2 + 1, terminals, timeouts)
    return policy, value_fn, batch


def test_trpo_update_gives_gae_its_gamma_and_lambda_and_the_fit_its_options():
    """gamma 0.9 apart from lambda 0.6; a fit of 3 epochs of 50 on 230 samples that drops its last
    partial minibatch. value_loss_before is the mean squared GAE advantage (targets = A + V), and
    the fitted value function is autograd + Adam over exactly those minibatches. Planted bugs that
    fail it: gamma and lambda passed to GAE in each other's place; `value_drop_last` not passed on;
    epochs and minibatch size passed in each other's place."""
    policy, value_fn, batch = _update_setting()
    twin = copy.deepcopy(value_fn)
    config = TRPOSettings(gamma=0.9, gae_lambda=0.6, value_epochs=3, value_batch_size=50, value_drop_last=True)
    obs_n = policy.normaliser(batch.obs)
    with torch.no_grad():
        values = values_of(value_fn, obs_n, "fast").numpy()
        next_values = values_of(value_fn, policy.normaliser(batch.next_obs), "fast").numpy()
    ends = (batch.terminals | batch.timeouts).numpy()
    adv = gae_advantages(batch.rewards.numpy(), values, next_values, batch.terminals.numpy(), ends, 0.9, 0.6)
    fitter = PlainValueFitter(value_fn, lr=0.01)
    d = trpo_update(policy, value_fn, fitter, batch, config, 0.0, torch.Generator().manual_seed(4))
    assert d["value_loss_before"] == pytest.approx(float(np.mean(adv**2)), rel=1e-4)
    assert fitter.steps == 3 * 4  # 230 // 50 minibatches an epoch
    _adam_fit(twin, obs_n, torch.from_numpy(adv + values).float(), 0.01, 3, 50, seed=4, drop_last=True)
    for a, b in zip(value_fn.parameters(), twin.parameters()):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


def _small_algo(name: str, kernels: str, **overrides):
    cls, settings = algos.get(name)
    small = dict(value_hidden=[16, 16], kernels=kernels, **overrides)
    if name == "slbo":
        small |= dict(
            samples_per_stage=500,
            n_inner=1,
            n_model=2,
            n_policy=1,
            imagined_rollouts=3,
            imagined_horizon=20,
            model_hidden=[32, 32],
            total_samples=2000,
        )
    else:
        small |= dict(samples_per_update=250, n_envs=1, total_samples=2000)
    return cls(get_task("point"), dataclasses.replace(settings, **small), seed=0)


@pytest.mark.parametrize("name", ["trpo", "slbo"])
@pytest.mark.parametrize("kernels", ["fast", "plain"])
def test_the_value_learning_rate_reaches_the_fit_the_algorithm_runs(name, kernels):
    """value_lr 0.01 (not the default 1e-3): the value fitter an algorithm builds fits as autograd
    + Adam at that rate does, with either kernels. Planted bugs that fail it: `make_value_fitter`
    building the compiled fitter at its default rate; TRPO building its fitter with 1e-3."""
    algo = _small_algo(name, kernels, value_lr=0.01)
    twin = copy.deepcopy(algo.value_fn)
    g = torch.Generator().manual_seed(0)
    obs_n, targets = torch.randn(200, 2, generator=g), torch.randn(200, generator=g) * 3
    algo.value_fitter.fit(obs_n, targets, 2, 64, torch.Generator().manual_seed(1))
    _adam_fit(twin, obs_n, targets, 0.01, 2, 64, seed=1)
    for a, b in zip(algo.value_fn.parameters(), twin.parameters()):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


# --- the policy step: damping, CG iterations, backtracks taken from the settings ---------------
def _krylov_solution(a: torch.Tensor, b: torch.Tensor, k: int) -> torch.Tensor:
    """What k conjugate-gradient iterations from 0 give in exact arithmetic: the minimiser of the
    A-norm error over the Krylov space span{b, Ab, ..., A^(k-1) b}."""
    basis = [b]
    for _ in range(k - 1):
        basis.append(a @ basis[-1])
    kk = torch.stack(basis, 1)
    return kk @ torch.linalg.solve(kk.T @ a @ kk, kk.T @ b)


@pytest.mark.parametrize("kernels", ["fast", "plain"])
@pytest.mark.parametrize("cg_iters", [2, 10])
def test_policy_step_uses_its_damping_and_cg_iterations(kernels, cg_iters):
    """Damping 0.7 (not the default 0.1), with 2 CG iterations (a Krylov solution, not F^-1 g) and
    with 10 (the exact solve of 8 parameters), for either kernels: the step is sqrt(2 max_kl /
    xᵀFx) x. Planted bugs that fail it: the fast Fisher product built with damping 0.1 whatever
    the settings; the plain one likewise; `cg_iters` not passed to conjugate_gradient."""
    torch.manual_seed(0)
    policy = GaussianPolicy(RunningNormaliser(1), 1, hidden=(2,)).double()
    with torch.no_grad():
        for p in policy.mean_net.parameters():
            p.add_(0.5 * torch.randn_like(p))
    g = torch.Generator().manual_seed(1)
    obs_n = torch.randn(64, 1, generator=g, dtype=torch.float64)
    actions = torch.randn(64, 1, generator=g, dtype=torch.float64)
    adv = actions[:, 0] + 0.3 * torch.randn(64, generator=g, dtype=torch.float64)
    config = TRPOSettings(max_kl=1e-4, cg_damping=0.7, cg_iters=cg_iters, kernels=kernels)
    params = policy_params(policy)
    names = [n for n, _ in policy.mean_net.named_parameters()]
    sizes = [p.numel() for p in params]
    theta0 = flat_params(params).clone()
    with torch.no_grad():
        old_mean, old_log_std = policy.mean_normalised(obs_n), policy.log_std.clone()
    old_log_prob = policy.log_prob(old_mean, actions, old_log_std).detach()

    def at(theta):
        chunks = list(torch.split(theta, sizes))
        weights = {n: c.view_as(p) for n, c, p in zip(names, chunks[:-1], params[:-1])}
        return functional_call(policy.mean_net, weights, (obs_n,)), chunks[-1]

    fisher = torch.autograd.functional.hessian(lambda t: mean_kl(old_mean, old_log_std, *at(t)), theta0)
    fisher = fisher + 0.7 * torch.eye(8, dtype=torch.float64)
    grad = torch.autograd.functional.jacobian(
        lambda t: (torch.exp(policy.log_prob(at(t)[0], actions, at(t)[1]) - old_log_prob) * adv).mean(), theta0
    )
    x = _krylov_solution(fisher, grad, min(cg_iters, 8))
    expected = math.sqrt(2 * config.max_kl / x.dot(fisher @ x).item()) * x
    d = policy_step(policy, obs_n, actions, adv, config)
    assert d["step_accepted"] == 1.0 and d["backtracks"] == 0.0
    torch.testing.assert_close(flat_params(policy_params(policy)) - theta0, expected, rtol=1e-4, atol=1e-7)


def test_a_rejected_step_tries_max_backtracks_halvings():
    """max_backtracks 3 where no trial can pass (accept_kl_ratio 0): 3 trials, then the old policy.
    Planted bug that fails it: the line search given 10 halvings whatever the settings."""
    torch.manual_seed(0)
    policy = GaussianPolicy(RunningNormaliser(3), 2)
    g = torch.Generator().manual_seed(0)
    obs_n, actions = torch.randn(256, 3, generator=g), torch.randn(256, 2, generator=g)
    before = flat_params(policy_params(policy)).clone()
    d = policy_step(policy, obs_n, actions, actions[:, 0], TRPOSettings(accept_kl_ratio=0.0, max_backtracks=3))
    assert d["backtracks"] == 3 and d["step_accepted"] == 0.0
    assert torch.equal(flat_params(policy_params(policy)), before)


# --- SAC: targets moved off the online networks, on a task that terminates ----------------------
def _moved(module: torch.nn.Module, seed: int = 0) -> None:
    """Targets apart from the online copy, as after many polyak steps."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.add_(0.3 * torch.randn(p.shape, generator=gen))


def _squashed(policy, obs, eps):
    """The squashed Gaussian sample and its log-density, by the change of variables (a plain twin
    of `squashed_gaussian`)."""
    mean, log_std = policy(obs)
    u = mean + log_std.exp() * eps
    a = torch.tanh(u)
    logp = (torch.distributions.Normal(mean, log_std.exp()).log_prob(u) - torch.log1p(-a.pow(2) + 1e-12)).sum(-1)
    return a, logp


def test_sac_v1_critic_step_bootstraps_from_the_moved_target_value_and_stops_at_terminals():
    """V' moved off V, a batch with true terminals (the terminating 1-D walk), reward_scale 3 and
    gamma 0.9 (neither the defaults): the Q gradients are those of 0.5 (Q - y)², y = 3 r + 0.9 (1 -
    terminated) V'(s'). Planted bugs that fail it: the online V in the target; terminals
    bootstrapped; the reward scale 5 whatever the settings; gamma 0.99 whatever the settings."""
    agent = SACv1(
        TerminatingTask(),
        SACv1Settings(**{**SAC_SMALL, "learning_starts": 10_000}, value_hidden=[32, 32], reward_scale=3.0, gamma=0.9),
        seed=0,
    )
    agent.learn(300)
    _moved(agent.v_target)
    b = agent.buffer.sample(64, np.random.default_rng(0))
    assert 0 < b.terminated.sum() < 64
    eps = torch.randn(128, 1, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        y = 3.0 * b.reward + 0.9 * (1 - b.terminated) * agent.v_target(b.next_obs)[0]
    ref = torch.autograd.grad(0.5 * (agent.q(b.obs_act) - y).pow(2).mean(1).sum(), list(agent.q.parameters()))
    agent._critic_step(b, eps, torch.tensor(1.0))
    for p, g in zip(agent.q.parameters(), ref):
        torch.testing.assert_close(p.grad, g, rtol=1e-4, atol=1e-6)


def test_sac_simultaneous_losses_use_the_moved_target_qs_terminals_and_the_temperature_sign():
    """update_order=simultaneous, with the target Qs moved off the online ones, a batch with true
    terminals, gamma 0.9 and alpha 0.7: the Q gradients are those of the soft TD target of the
    *target* Qs masked at terminals, the policy's those of alpha log pi - min Q through the online
    Qs, and the temperature's is entropy - target. Planted bugs that fail it: the online Qs in the
    target; terminals bootstrapped; the temperature's gradient of the wrong sign (each only in
    `_losses`, the simultaneous order's path)."""
    agent = SAC(
        TerminatingTask(), SACSettings(**{**SAC_SMALL, "learning_starts": 10_000}, gamma=0.9, update_order="simultaneous"), seed=0
    )
    agent.learn(300)
    _moved(agent.q_target)
    with torch.no_grad():
        agent.log_alpha.fill_(math.log(0.7))
    b = agent.buffer.sample(64, np.random.default_rng(0))
    assert 0 < b.terminated.sum() < 64
    eps = torch.randn(128, 1, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        a_next, logp_next = _squashed(agent.policy, b.next_obs, eps[64:])
        twins = agent.q_target(torch.cat([b.next_obs, a_next], 1))
        y = b.reward + 0.9 * (1 - b.terminated) * (torch.minimum(twins[0], twins[1]) - 0.7 * logp_next)
    q_ref = torch.autograd.grad(0.5 * (agent.q(b.obs_act) - y).pow(2).mean(1).sum(), list(agent.q.parameters()))
    frozen = copy.deepcopy(agent.q).requires_grad_(False)
    a_pi, logp_pi = _squashed(agent.policy, b.obs, eps[:64])
    policy_loss = (0.7 * logp_pi - frozen(torch.cat([b.obs, a_pi], 1)).min(0).values).mean()
    pi_ref = torch.autograd.grad(policy_loss, list(agent.policy.parameters()))
    alpha_ref = -logp_pi.detach().mean() - agent.target_entropy

    loss, _ = agent._losses(b.obs_act, b.obs, b.next_obs, b.reward, b.terminated, eps)
    loss.backward()
    for p, g in zip([*agent.q.parameters(), *agent.policy.parameters()], [*q_ref, *pi_ref]):
        torch.testing.assert_close(p.grad, g, rtol=1e-4, atol=1e-6)
    assert agent.log_alpha.grad.item() == pytest.approx(alpha_ref.item(), rel=1e-4)


def test_sac_tau_and_gradient_steps_are_what_the_agent_does():
    """tau 0.1 (not 0.005): after one update Q' = 0.9 Q'_before + 0.1 Q. gradient_steps 3: three
    updates per env step. Planted bugs that fail it: the polyak rate 0.005 whatever the settings;
    one gradient step per env step whatever the settings."""
    agent = SAC(get_task("point"), SACSettings(**SAC_SMALL, tau=0.1), seed=0)
    agent.learn(SAC_SMALL["learning_starts"] - 1)
    _moved(agent.q_target)
    before = [p.detach().clone() for p in agent.q_target.parameters()]
    agent.learn(1)
    assert agent.updates == 1
    for target, q, old in zip(agent.q_target.parameters(), agent.q.parameters(), before):
        torch.testing.assert_close(target, 0.9 * old + 0.1 * q, rtol=1e-5, atol=1e-6)
    agent = SAC(get_task("point"), SACSettings(**SAC_SMALL, gradient_steps=3), seed=0)
    agent.learn(SAC_SMALL["learning_starts"] + 4)
    assert agent.updates == 3 * 5


@pytest.mark.parametrize("low, high, clipped_to", [(-1.5, -1.0, -1.0), (0.5, 2.0, 0.5)])
def test_sac_policy_log_std_is_clipped_where_it_clips(low, high, clipped_to):
    """The initial policy's log-std is near 0: outside [-1.5, -1.0] (clipped to the top) and
    [0.5, 2.0] (to the bottom). Planted bugs that fail it: no clamp; the policy built with the
    bounds in each other's place."""
    agent = SAC(get_task("point"), SACSettings(**SAC_SMALL, log_std_min=low, log_std_max=high), seed=0)
    with torch.no_grad():
        _, log_std = agent.policy(torch.randn(50, 2))
    assert torch.all(log_std == clipped_to)


# --- SLBO: the model's options, checked by what its trainer does --------------------------------
def test_slbo_model_trainer_steps_with_its_rate_decay_clip_and_loss():
    """model_lr 3e-3, model_weight_decay 1e-2, model_grad_clip 0.05 and the l1 loss (none of them
    the defaults), where the clip clips (the raw gradient norm is far above 0.05): the trainer's
    loss is the l1 multi-step loss, the gradient its optimiser steps on has norm 0.05, and its step
    is torch's Adam at that rate and decay on the clipped gradient. Planted bugs that fail it: the
    clip at 2.0 whatever the settings; SLBO building its trainer without the model_loss setting."""
    algo = _small_algo("slbo", "fast", model_lr=3e-3, model_weight_decay=1e-2, model_grad_clip=0.05, model_loss="l1")
    g = torch.Generator().manual_seed(0)
    obs = torch.randn(16, 2, 2, generator=g)
    actions = torch.randn(16, 2, 2, generator=g)
    next_obs = obs + 0.1 * torch.randn(16, 2, 2, generator=g)
    ends = torch.zeros(16, 2, dtype=torch.bool)
    algo.normaliser.update(obs.reshape(-1, 2))
    algo.model.diff_normaliser.update((next_obs - obs).reshape(-1, 2))
    _moved(algo.model.net)
    windows = (obs, actions, next_obs, ends)
    trainer = algo.model_trainer
    assert trainer.loss(windows) == pytest.approx(algo.model.multi_step_loss(*windows, criterion="l1").item(), rel=1e-6)

    ref = copy.deepcopy(algo.model)
    loss = ref.multi_step_loss(*windows, criterion="l1")
    loss.backward()
    raw = torch.nn.utils.clip_grad_norm_(ref.net.parameters(), 0.05).item()
    assert raw > 1.0  # the clip binds
    torch.optim.Adam(ref.net.parameters(), lr=3e-3, weight_decay=1e-2).step()

    seen = []
    real_step = trainer.optimiser.step
    trainer.optimiser.step = lambda: (
        seen.append(torch.cat([p.grad.reshape(-1) for p in algo.model.net.parameters()]).norm().item()),
        real_step(),
    )[1]
    trainer.step(windows)
    assert seen == [pytest.approx(0.05, rel=1e-4)]
    for a, b in zip(algo.model.net.parameters(), ref.net.parameters()):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)


def test_slbo_imagines_its_rollouts_of_its_horizon(monkeypatch):
    """3 rollouts of 20 steps (the product, 60, is also 20 rollouts of 3): the TRPO batch has a
    time-out at the end of every 20 steps and nowhere else on the never-terminating point task.
    Planted bug that fails it: the rollouts and the horizon passed in each other's place."""
    algo = _small_algo("slbo", "fast")
    batches = []
    real = slbo_module.trpo_update
    monkeypatch.setattr(
        slbo_module, "trpo_update", lambda policy, v, f, batch, *a: (batches.append(batch), real(policy, v, f, batch, *a))[1]
    )
    (update,) = algo.improve_policy(1, 0.0)
    (batch,) = batches
    assert batch.obs.shape[0] == 60
    assert torch.nonzero(batch.timeouts | batch.terminals).flatten().tolist() == [19, 39, 59]
    assert update["imagined_return"] == pytest.approx(batch.rewards.sum().item() / 3)


def test_trpo_update_without_advantage_standardisation_steps_on_the_raw_advantages():
    """normalise_advantages off, on rewards around 3 (advantages far from mean 0, so that
    standardising moves the step's direction, not only its length): the policy step is the one on
    the raw GAE advantages. Planted bug that fails it: advantages standardised whatever the setting."""
    policy, value_fn, batch = _update_setting()
    batch = batch._replace(rewards=batch.rewards + 2.0)
    twin_policy, twin_value = copy.deepcopy((policy, value_fn))
    config = TRPOSettings(normalise_advantages=False)
    obs_n = twin_policy.normaliser(batch.obs)
    with torch.no_grad():
        values = values_of(twin_value, obs_n, "fast").numpy()
        next_values = values_of(twin_value, twin_policy.normaliser(batch.next_obs), "fast").numpy()
    ends = (batch.terminals | batch.timeouts).numpy()
    adv = gae_advantages(batch.rewards.numpy(), values, next_values, batch.terminals.numpy(), ends)
    assert abs(adv.mean()) > adv.std()
    d = trpo_update(policy, value_fn, PlainValueFitter(value_fn), batch, config, 0.0, torch.Generator().manual_seed(0))
    policy_step(twin_policy, obs_n, batch.actions, torch.from_numpy(adv).float(), config)
    assert d["step_accepted"] == 1.0
    for a, b in zip(policy_params(policy), policy_params(twin_policy)):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)


def test_slbo_model_normaliser_learns_the_state_differences_of_the_stage():
    """After a stage, the model's normaliser holds the mean and variance of the stage's s' - s
    (and the shared state normaliser those of s). Planted bug that fails it: the model's
    normaliser fed the next states instead of the differences (no fast test saw it before)."""
    algo = _small_algo("slbo", "fast")
    algo.learn(499)
    stage = algo._stage  # the lists the stage's last step joins
    algo.learn(1)
    assert algo.stages_done == 1
    obs, next_obs = np.asarray(stage["obs"], np.float64), np.asarray(stage["next_obs"], np.float64)
    diff = algo.model.diff_normaliser
    np.testing.assert_allclose(diff.mean.numpy(), (next_obs - obs).mean(0), rtol=1e-4, atol=1e-7)
    np.testing.assert_allclose(diff.var.numpy(), (next_obs - obs).var(0), rtol=1e-4, atol=1e-9)
    np.testing.assert_allclose(algo.normaliser.mean.numpy(), obs.mean(0), rtol=1e-4, atol=1e-7)
