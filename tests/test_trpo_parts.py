"""The shared TRPO pieces, each alone, and TRPO's checkpoint round-trip."""

from __future__ import annotations

import copy
import io
import math

import numpy as np
import pytest
import torch
from torch.func import functional_call

from algos.common import tanh_mlp
from algos.common.gae import gae_advantages
from algos.common.normaliser import RunningNormaliser
from algos.common.policy import GaussianPolicy
from algos.common.trpo_step import (
    TransitionBatch,
    TRPOSettings,
    backtracking_line_search,
    conjugate_gradient,
    flat_params,
    make_fisher_vector_product,
    mean_kl,
    policy_params,
    policy_step,
    trpo_update,
)
from algos.common.value import ValueFitter, ValueFunction
from algos.trpo import TRPO, ModelFreeTRPOSettings
from harness.tasks import get_task

torch.set_num_threads(1)


# --- GAE --------------------------------------------------------------------------------------
def test_gae_time_out_bootstraps_and_terminal_does_not():
    # Pieces: steps 0-1 cut by a time-out, steps 2-3 end at a terminal, step 4 ends the batch.
    rewards = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    values = np.array([0.5, 1.0, 1.5, 2.0, 2.5])
    next_values = np.array([1.0, 4.0, 2.0, 8.0, 6.0])
    terminals = np.array([0, 0, 0, 1, 0], bool)
    ends = np.array([0, 1, 0, 1, 0], bool)
    adv = gae_advantages(rewards, values, next_values, terminals, ends, gamma=0.5, lam=0.5)
    # By hand, gamma * lambda = 0.25:
    # d0 = 1 + .5*1 - .5 = 1;  d1 = 2 + .5*4 - 1 = 3 (time-out: V(s') bootstrapped)
    # d2 = 3 + .5*2 - 1.5 = 2.5;  d3 = 4 - 2 = 2 (terminal: V(s') = 8 ignored);  d4 = 5 + .5*6 - 2.5 = 5.5
    # A4 = 5.5; A3 = 2; A2 = 2.5 + .25*2 = 3; A1 = 3; A0 = 1 + .25*3 = 1.75
    np.testing.assert_allclose(adv, [1.75, 3.0, 3.0, 2.0, 5.5])


# --- conjugate gradient, Fisher-vector products ----------------------------------------------
def test_conjugate_gradient_solves_spd_system():
    g = torch.Generator().manual_seed(0)
    m = torch.randn(8, 8, generator=g, dtype=torch.float64)
    a = m @ m.T + 0.5 * torch.eye(8, dtype=torch.float64)
    b = torch.randn(8, generator=g, dtype=torch.float64)
    x = conjugate_gradient(lambda v: a @ v, b, iters=10)  # n = 8 iterations suffice in exact arithmetic
    torch.testing.assert_close(x, torch.linalg.solve(a, b), rtol=1e-6, atol=1e-8)


def _tiny_policy(obs_dim=3, act_dim=2, seed=0) -> GaussianPolicy:
    torch.manual_seed(seed)
    policy = GaussianPolicy(RunningNormaliser(obs_dim), act_dim, hidden=(4, 5)).double()
    with torch.no_grad():
        policy.log_std.copy_(torch.tensor([-0.3, 0.4], dtype=torch.float64))
        for p in policy.mean_net.parameters():  # larger weights than the 0.01-scaled init
            p.add_(0.3 * torch.randn_like(p))
    return policy


def test_fisher_vector_product_equals_hessian_of_mean_kl():
    policy = _tiny_policy()
    obs_n = torch.randn(7, 3, dtype=torch.float64)
    params = policy_params(policy)
    names = [n for n, _ in policy.mean_net.named_parameters()]
    sizes = [p.numel() for p in params]
    theta0 = flat_params(params)
    with torch.no_grad():
        old_mean, old_log_std = policy.mean_normalised(obs_n), policy.log_std.clone()

    def kl_of(theta):
        chunks = list(torch.split(theta, sizes))
        weights = {n: c.view_as(p) for n, c, p in zip(names, chunks[:-1], params[:-1])}
        mean = functional_call(policy.mean_net, weights, (obs_n,))
        return mean_kl(old_mean, old_log_std, mean, chunks[-1])

    hessian = torch.autograd.functional.hessian(kl_of, theta0)
    damping = 0.1
    fvp = make_fisher_vector_product(policy, obs_n, damping)
    fisher = torch.stack([fvp(e) for e in torch.eye(theta0.numel(), dtype=torch.float64)], 1)
    torch.testing.assert_close(fisher, hessian + damping * torch.eye(theta0.numel(), dtype=torch.float64))


def test_hand_written_mlp_derivatives_match_autograd():
    policy = _tiny_policy()
    linears = tanh_mlp.linear_layers(policy.mean_net)
    layout = tanh_mlp.BlockLayout(linears)
    params = list(policy.mean_net.parameters())
    flat = torch.cat([p.detach().reshape(-1) for p in params])
    torch.testing.assert_close(layout.to_params(layout.from_params(flat)), flat)
    blocks = layout.blocks(layout.from_params(flat))
    torch.testing.assert_close(blocks[0], torch.cat([linears[0].weight.T, linears[0].bias[None]]).detach())
    x = torch.randn(6, 3, dtype=torch.float64)
    saved, out = tanh_mlp.forward(blocks, x)
    torch.testing.assert_close(out, policy.mean_net(x).detach())
    u = torch.randn_like(out)
    grad = torch.empty_like(flat)
    tanh_mlp.vjp(blocks, saved, u, layout.blocks(grad))
    expected = torch.autograd.grad((policy.mean_net(x) * u).sum(), params)
    torch.testing.assert_close(layout.to_params(grad), torch.cat([g.reshape(-1) for g in expected]))
    tangent = torch.randn_like(flat)  # in parameters() order
    names = [n for n, _ in policy.mean_net.named_parameters()]
    primals = {n: p.detach() for n, p in policy.mean_net.named_parameters()}
    tangents = dict(zip(names, [t.view_as(p) for t, p in zip(torch.split(tangent, [p.numel() for p in params]), params)]))
    _, jv = torch.func.jvp(lambda p: functional_call(policy.mean_net, p, (x,)), (primals,), (tangents,))
    torch.testing.assert_close(tanh_mlp.jvp(blocks, saved, layout.blocks(layout.from_params(tangent))), jv)


# --- the policy step and its line search -----------------------------------------------------
def _random_batch(n=512, obs_dim=5, act_dim=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    policy = GaussianPolicy(RunningNormaliser(obs_dim), act_dim)
    obs_n = torch.randn(n, obs_dim, generator=g)
    actions = torch.randn(n, act_dim, generator=g)
    # advantages correlated with the action, so the surrogate can improve
    adv = actions[:, 0] + 0.5 * torch.randn(n, generator=g)
    return policy, obs_n, actions, (adv - adv.mean()) / adv.std()


def _kl_between(policy, old_policy, obs_n):
    with torch.no_grad():
        return mean_kl(
            old_policy.mean_normalised(obs_n), old_policy.log_std, policy.mean_normalised(obs_n), policy.log_std
        ).item()


def test_accepted_step_respects_trust_region_and_improves_surrogate():
    """The full step (no backtracking) lands near the trust region's edge: KL 0.0093 of 0.01 (the
    damping keeps it inside). Planted bugs that fail it: a quarter of the KL limit (KL ~0.0023); a
    step past the edge (KL > 1.5 max_kl accepted)."""
    policy, obs_n, actions, adv = _random_batch()
    old = copy.deepcopy(policy)
    config = TRPOSettings(max_kl=0.01)
    d = policy_step(policy, obs_n, actions, adv, config)
    assert d["step_accepted"] == 1.0 and d["backtracks"] == 0.0
    kl = _kl_between(policy, old, obs_n)
    assert 0.8 * config.max_kl < kl <= config.max_kl
    # the surrogate's gain is what its linear model promised, to first order
    assert d["surrogate_improvement"] == pytest.approx(d["expected_improvement"], rel=0.1)
    assert kl == pytest.approx(d["kl"], rel=1e-4)
    assert d["surrogate_improvement"] >= 0
    assert not torch.equal(flat_params(policy_params(policy)), flat_params(policy_params(old)))


def test_policy_step_is_the_natural_gradient_step_to_the_trust_region_boundary():
    """The accepted step (no backtracking) is sqrt(2 max_kl / xᵀFx) x with x = F⁻¹g: F the damped
    Fisher matrix (the Hessian of the mean KL, by brute force) and g the surrogate's gradient. 8
    parameters, so the default 10 CG iterations solve the system. Planted bugs that fail it: one CG
    iteration (the plain gradient's direction); a quarter of the KL limit (half the step)."""
    torch.manual_seed(0)
    policy = GaussianPolicy(RunningNormaliser(1), 1, hidden=(2,)).double()
    with torch.no_grad():
        for p in policy.mean_net.parameters():
            p.add_(0.5 * torch.randn_like(p))
    g = torch.Generator().manual_seed(1)
    obs_n = torch.randn(64, 1, generator=g, dtype=torch.float64)
    actions = torch.randn(64, 1, generator=g, dtype=torch.float64)
    adv = actions[:, 0] + 0.3 * torch.randn(64, generator=g, dtype=torch.float64)
    config = TRPOSettings(max_kl=1e-4)
    params = policy_params(policy)
    names = [n for n, _ in policy.mean_net.named_parameters()]
    sizes = [p.numel() for p in params]
    theta0 = flat_params(params).detach().clone()
    assert theta0.numel() == 8 <= config.cg_iters
    with torch.no_grad():
        old_mean, old_log_std = policy.mean_normalised(obs_n), policy.log_std.clone()
    old_log_prob = policy.log_prob(old_mean, actions, old_log_std).detach()

    def at(theta):
        chunks = list(torch.split(theta, sizes))
        weights = {n: c.view_as(p) for n, c, p in zip(names, chunks[:-1], params[:-1])}
        return functional_call(policy.mean_net, weights, (obs_n,)), chunks[-1]

    fisher = torch.autograd.functional.hessian(lambda t: mean_kl(old_mean, old_log_std, *at(t)), theta0)
    fisher = fisher + config.cg_damping * torch.eye(8, dtype=torch.float64)
    grad = torch.autograd.functional.jacobian(
        lambda t: (torch.exp(policy.log_prob(*at(t)[:1], actions, at(t)[1]) - old_log_prob) * adv).mean(), theta0
    )
    x = torch.linalg.solve(fisher, grad)
    expected_step = math.sqrt(2 * config.max_kl / x.dot(fisher @ x).item()) * x

    d = policy_step(policy, obs_n, actions, adv, config)
    assert d["step_accepted"] == 1.0 and d["backtracks"] == 0.0
    torch.testing.assert_close(flat_params(policy_params(policy)) - theta0, expected_step, rtol=1e-4, atol=1e-7)
    # max_kl bounds the damped quadratic model; the undamped one predicts the KL the step reached
    hessian = fisher - config.cg_damping * torch.eye(8, dtype=torch.float64)
    assert d["kl"] == pytest.approx(0.5 * expected_step.dot(hessian @ expected_step).item(), rel=0.02)


@pytest.mark.parametrize("case", ["no_trial_passes", "no_ascent_direction"])
def test_rejected_step_leaves_parameters_unchanged(case):
    policy, obs_n, actions, adv = _random_batch()
    before = flat_params(policy_params(policy)).clone()
    if case == "no_trial_passes":  # every trial has KL > 0 = accept_kl_ratio * max_kl
        d = policy_step(policy, obs_n, actions, adv, TRPOSettings(accept_kl_ratio=0.0))
        assert d["backtracks"] == 10
    else:  # a surrogate that cannot improve: zero advantages, no entropy bonus
        d = policy_step(policy, obs_n, actions, torch.zeros_like(adv), TRPOSettings())
    assert d["step_accepted"] == 0.0
    assert torch.equal(flat_params(policy_params(policy)), before)


def test_line_search_restores_parameters_when_surrogate_only_decreases():
    p = torch.nn.Parameter(torch.tensor([1.0, 2.0]))
    old = p.detach().clone()
    result = backtracking_line_search(
        [p], old, torch.tensor([0.5, -0.5]), evaluate=lambda: (-1.0, 0.0), old_surrogate=0.0, max_kl=0.01
    )
    assert not result.accepted and result.backtracks == 10
    assert torch.equal(p.detach(), old)


# (mu, sigma) -> the reference's limited entropy (LimitedEntNormal, L = 2), evaluated with Python's
# math.erf. By hand at (0, 1): hi = -lo = sqrt 2, erf(sqrt 2) = 0.954500, sqrt 2 e^-2 = 0.191393:
# 0.5 * 0.918939 * 1.909000 + 0.5 * 2 * 0.191393 = 1.068520.
LIMITED_ENTROPY_CASES = {
    (0.0, 1.0): 1.0685195804601495,
    (0.0, 3.0): 1.376189000285158,
    (1.5, 0.5): 0.40440933955190683,
    (-0.7, 2.0): 1.4316642656525966,
    (3.0, 1.0): -0.06864022046804089,
    (0.0, 0.05): -2.076793740349318,
}


@pytest.mark.parametrize("mu, sigma", list(LIMITED_ENTROPY_CASES))
def test_limited_entropy_is_the_reference_formula(mu, sigma):
    from algos.common.policy import limited_entropy

    got = limited_entropy(torch.tensor([[mu]], dtype=torch.float64), torch.tensor([math.log(sigma)], dtype=torch.float64))
    assert got.item() == pytest.approx(LIMITED_ENTROPY_CASES[mu, sigma], abs=1e-12)


def test_limited_entropy_pulls_a_wide_policy_back():
    policy = GaussianPolicy(RunningNormaliser(2), 1)
    mean = torch.zeros(5, 1)

    def slope(sigma: float) -> float:  # d entropy / d log sigma at mu = 0
        with torch.no_grad():
            policy.log_std.fill_(math.log(sigma))
        (grad,) = torch.autograd.grad(policy.entropy("limited", mean), [policy.log_std])
        return grad.item()

    # Hand-computed from the formula: 1.33 at sigma = 1, -0.57 at sigma = 3 (float32: 0.01).
    assert slope(1.0) == pytest.approx(1.33, abs=0.01)
    assert slope(3.0) == pytest.approx(-0.57, abs=0.01)
    # Depends on the mean: a mean at the limit halves the mass inside [-2, 2].
    with torch.no_grad():
        policy.log_std.fill_(0.0)
    assert policy.entropy("limited", torch.full((5, 1), 2.0)).item() < policy.entropy("limited", mean).item()
    with pytest.raises(ValueError, match="mean"):
        policy.entropy("limited")


# --- value fit, normaliser ------------------------------------------------------------------
def test_value_fitter_matches_autograd_and_torch_adam():
    torch.manual_seed(0)
    value_fn = ValueFunction(RunningNormaliser(4), hidden=(16, 16))
    reference = copy.deepcopy(value_fn)
    obs_n, targets = torch.randn(200, 4), torch.randn(200)
    ValueFitter(value_fn).fit(obs_n, targets, epochs=3, batch_size=64, generator=torch.Generator().manual_seed(1))
    opt = torch.optim.Adam(reference.net.parameters(), lr=1e-3)
    g = torch.Generator().manual_seed(1)
    for _ in range(3):
        perm = torch.randperm(200, generator=g)
        for start in range(0, 200, 64):
            idx = perm[start : start + 64]
            loss = (reference.net(obs_n[idx]).squeeze(-1) - targets[idx]).pow(2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
    for a, b in zip(value_fn.parameters(), reference.parameters()):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)


def test_normaliser_merge_equals_statistics_of_concatenated_data():
    rng = np.random.default_rng(0)
    chunks = [rng.normal(loc, scale, size=(n, 3)) for loc, scale, n in ((5.0, 2.0, 10), (-3.0, 0.1, 1), (100.0, 30.0, 257))]
    norm = RunningNormaliser(3)
    x0 = torch.ones(2, 3)
    torch.testing.assert_close(norm(x0), x0)  # identity before any data
    for c in chunks:
        norm.update(c)
    data = np.concatenate(chunks)
    np.testing.assert_allclose(norm.mean.numpy(), data.mean(0), rtol=1e-12)
    np.testing.assert_allclose(norm.var.numpy(), data.var(0), rtol=1e-10)
    assert norm.count.item() == len(data)
    x = torch.as_tensor(data[:4], dtype=torch.float32)
    expected = (data[:4] - data.mean(0)) / data.std(0)
    np.testing.assert_allclose(norm(x).numpy(), expected, rtol=1e-4, atol=1e-5)
    before = {k: v.clone() for k, v in norm.state_dict().items()}
    norm(x)  # forward never updates
    assert all(torch.equal(before[k], v) for k, v in norm.state_dict().items())
    assert set(before) == {"count", "mean", "var"}


def test_trpo_update_diagnostics_and_shared_normaliser():
    """The update reads the shared normaliser (GAE's values and the policy step on normalised
    observations) and never updates it. Planted bugs that fail it: the policy step fed raw
    observations; the normaliser updated with the batch; a value fit that does not fit."""
    torch.manual_seed(0)
    norm = RunningNormaliser(4)
    policy, value_fn = GaussianPolicy(norm, 2), ValueFunction(norm)
    n = 300
    obs = torch.randn(n, 4) * 3 + 1
    norm.update(obs)
    batch = TransitionBatch(
        obs,
        torch.randn(n, 2),
        torch.randn(n),
        torch.randn(n, 4),
        torch.zeros(n, dtype=torch.bool),
        torch.arange(n) % 100 == 99,
    )
    twin_policy, twin_value = copy.deepcopy((policy, value_fn))  # one normaliser shared, as here
    before = {k: v.clone() for k, v in norm.state_dict().items()}
    config = TRPOSettings()
    d = trpo_update(policy, value_fn, ValueFitter(value_fn), batch, config, 0.01, torch.Generator().manual_seed(0))
    for key in ("kl", "entropy", "surrogate_improvement", "step_accepted", "backtracks", "value_loss", "value_loss_before"):
        assert math.isfinite(d[key]), key
    assert d["value_loss"] < 0.9 * d["value_loss_before"]
    assert all(torch.equal(before[k], v) for k, v in norm.state_dict().items())  # read, never updated
    # The same policy step by hand: values of the normalised s and s', GAE, standardised advantages.
    with torch.no_grad():
        values, next_values = twin_value(batch.obs).numpy(), twin_value(batch.next_obs).numpy()
    ends = batch.terminals.numpy() | batch.timeouts.numpy()
    adv = torch.from_numpy(
        gae_advantages(batch.rewards.numpy(), values, next_values, batch.terminals.numpy(), ends, config.gamma, config.gae_lambda)
    ).float()
    policy_step(
        twin_policy, twin_policy.normaliser(batch.obs), batch.actions, (adv - adv.mean()) / (adv.std() + 1e-8), config, 0.01
    )
    assert d["step_accepted"] == 1.0
    for a, b in zip(policy_params(policy), policy_params(twin_policy)):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)


# --- TRPO: seeding, acting, checkpoints -----------------------------------------------------
def _small_trpo(seed: int) -> TRPO:
    return TRPO(get_task("point"), ModelFreeTRPOSettings(samples_per_update=500, n_envs=2), seed=seed)


def _params(algo: TRPO) -> torch.Tensor:
    return torch.cat([p.detach().reshape(-1) for p in (*algo.policy.parameters(), *algo.value_fn.parameters())])


def test_trpo_state_dict_round_trip_continues_identically():
    a = _small_trpo(seed=0)
    a.learn(1250)  # 1250 = 25 point episodes: an episode boundary, with a partial batch of 250
    buffer = io.BytesIO()
    torch.save(a.state_dict(), buffer)  # the checkpoint must serialise
    buffer.seek(0)
    b = _small_trpo(seed=123)
    b.load_state_dict(torch.load(buffer))
    a.pop_diagnostics()
    a.learn(1100)
    b.learn(1100)
    assert torch.equal(_params(a), _params(b))
    strip = lambda rows: [{k: v for k, v in r.items() if "seconds" not in k} for r in rows]  # noqa: E731  (timings)
    assert strip(a.pop_diagnostics()) == strip(b.pop_diagnostics())
    obs = np.array([0.3, -0.2], np.float32)
    assert np.array_equal(a.act(obs, deterministic=False), b.act(obs, deterministic=False))


def test_acting_does_not_move_the_learning_stream_and_seed_reproduces():
    a, b = _small_trpo(seed=0), _small_trpo(seed=0)
    a.learn(700)
    b.learn(700)
    obs = np.zeros((5, 2), np.float32)
    sampled = a.act(obs, deterministic=False)
    assert sampled.shape == (5, 2) and sampled.dtype == np.float32  # unclipped: the env bounds the torque
    assert np.array_equal(a.act(obs[0], True), b.act(obs[0], True))
    a.learn(600)
    b.learn(600)
    assert torch.equal(_params(a), _params(b))
    assert a.samples == b.samples == 1300
    assert not torch.equal(_params(a), _params(_small_trpo(seed=1)))


def test_entropy_bonus_switches_off_after_budget_fraction():
    settings = ModelFreeTRPOSettings(entropy_coef=0.005, total_samples=1000, samples_per_update=100, n_envs=1)
    algo = TRPO(get_task("point"), settings, seed=0)
    algo.learn(1000)
    coefs = [row["entropy_coef"] for row in algo.pop_diagnostics()]
    assert coefs == [0.005] * 4 + [0.0] * 6  # updates at 100..400 are before 500 = half the budget


# --- the reference's batch layout: n_envs columns from fresh resets ---------------------------
def _columns_trpo(task: str, layout: str, seed: int = 0) -> TRPO:
    return TRPO(get_task(task), ModelFreeTRPOSettings(batch_layout=layout), seed=seed)


def test_columns_start_from_resets_and_end_in_time_outs():
    algo = _columns_trpo("walker2d", "columns")
    algo.learn(3999)  # the whole batch but its last step: nothing updated yet
    buf, n = algo._buf, algo._n
    assert n == 3999
    starts = np.flatnonzero(buf["terminals"][:n] | buf["timeouts"][:n]) + 1  # where a new episode begins
    assert set(range(500, 3501, 500)) <= set(starts)  # every column boundary starts one
    assert all(buf["timeouts"][i - 1] or buf["terminals"][i - 1] for i in range(500, 3501, 500))
    # walker2d falls over within 500 steps under the initial policy: episodes end inside columns
    assert buf["terminals"][:n].sum() > 8
    # a column's first state is a fresh reset, not the previous column's next state
    assert not any(np.array_equal(buf["obs"][i], buf["next_obs"][i - 1]) for i in range(500, 3501, 500))
    # a cut episode is not a finished one: only terminals and true time-outs are reported
    algo.learn(1)
    row = algo.pop_diagnostics()[-1]
    assert row["episodes"] == int(buf["terminals"][:4000].sum())


@pytest.mark.heavy
def test_columns_and_continuous_are_the_same_without_early_termination():
    # halfcheetah never terminates: its 500-step episodes fill the columns exactly (results of
    # version 1 stand there, `TRPO.result_version`)
    a, b = _columns_trpo("halfcheetah", "columns"), _columns_trpo("halfcheetah", "continuous")
    a.learn(8000)
    b.learn(8000)
    assert torch.equal(_params(a), _params(b))
    a2, b2 = _columns_trpo("walker2d", "columns"), _columns_trpo("walker2d", "continuous")
    a2.learn(4000)
    b2.learn(4000)
    assert not torch.equal(_params(a2), _params(b2))


@pytest.mark.heavy
def test_columns_checkpoint_mid_column_continues_identically():
    a = _columns_trpo("walker2d", "columns")
    a.learn(1234)
    buffer = io.BytesIO()
    torch.save(a.state_dict(), buffer)
    buffer.seek(0)
    b = _columns_trpo("walker2d", "columns", seed=5)
    b.load_state_dict(torch.load(buffer))
    a.learn(3000)
    b.learn(3000)
    assert torch.equal(_params(a), _params(b))


@pytest.mark.parametrize("bad", [{"n_envs": 3}, {"n_envs": 0}, {"batch_layout": "lockstep"}])
def test_bad_batch_layout_is_refused(bad):
    from algos.base import AlgorithmError

    with pytest.raises(AlgorithmError, match="n_envs|batch_layout"):
        TRPO(get_task("point"), ModelFreeTRPOSettings(**bad), seed=0)


def test_continuous_layout_takes_any_batch_size():
    """250 is no multiple of n_envs (8). Planted bugs that fail it: a batch rounded to whole columns
    or episodes; the samples past the batch dropped instead of starting the next one."""
    algo = TRPO(get_task("point"), ModelFreeTRPOSettings(batch_layout="continuous", samples_per_update=250), seed=0)
    algo.learn(300)
    (row,) = algo.pop_diagnostics()
    assert row["samples"] == 250 and row["episodes"] == 5  # one update on exactly 5 episodes of 50 steps
    assert algo._n == 50 and algo.samples == 300  # the next batch has begun


# --- normaliser_update=stage: the reference's MF normaliser ----------------------------------
def _stage_trpo(seed: int = 0) -> TRPO:
    return TRPO(
        get_task("walker2d"),
        ModelFreeTRPOSettings(normaliser_update="stage", samples_per_update=400, n_envs=2, stage_updates=2, stage_collect=300),
        seed=seed,
    )


def test_stage_normaliser_learns_only_from_the_stage_collection():
    algo = _stage_trpo()
    algo.learn(299)
    assert algo.normaliser.count.item() == 0 and not algo.pop_diagnostics()  # collecting: nothing learned yet
    algo.learn(1)
    assert algo.normaliser.count.item() == 300  # the collection's states, once
    mean = algo.normaliser.mean.clone()
    algo.learn(800)  # the stage's two updates: the normaliser does not move
    assert len(algo.pop_diagnostics()) == 2 and torch.equal(algo.normaliser.mean, mean)
    algo.learn(300)  # the next stage's collection, counted as samples
    assert algo.normaliser.count.item() == 600 and algo.samples == 1400


def test_stage_normaliser_checkpoint_mid_collection_continues_identically():
    a = _stage_trpo()
    a.learn(1250)  # inside the second stage's collection
    buffer = io.BytesIO()
    torch.save(a.state_dict(), buffer)
    buffer.seek(0)
    b = _stage_trpo(seed=9)
    b.load_state_dict(torch.load(buffer))
    a.learn(1000)
    b.learn(1000)
    assert torch.equal(_params(a), _params(b)) and torch.equal(a.normaliser.mean, b.normaliser.mean)
