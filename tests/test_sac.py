"""Fast unit tests of SAC (algos/sac.py) and its replay buffer (algos/replay.py)."""

from __future__ import annotations

import dataclasses
import io

import gymnasium as gym
import numpy as np
import pytest
import torch

from algos.base import AlgorithmError
from algos.replay import ReplayBuffer, buffer_nbytes
from algos.sac import SAC, SACSettings, TwinQ, squashed_gaussian, td_target
from harness.tasks import get_task

torch.set_num_threads(1)

SMALL = dict(learning_starts=100, batch_size=32, buffer_size=10_000, q_hidden=[32, 32], log_every=100)


class _TerminatingEnv(gym.Env):
    """1-D walk: terminates when x > 0.3 (a true terminal, ~1 in 8 random 5-step episodes); the
    TimeLimit truncates at the horizon."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(1,), dtype=np.float64)
    action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = 0.0
        return np.array([self.x]), {}

    def step(self, action):
        self.x += 0.2 * float(action[0])
        return np.array([self.x]), -abs(self.x), self.x > 0.3, False, {}


@dataclasses.dataclass
class _Task:
    name: str = "walk1d"
    obs_dim: int = 1
    act_dim: int = 1
    horizon: int = 5
    reward_fn: None = None
    termination_fn: None = None

    def make_env(self) -> gym.Env:
        return gym.wrappers.TimeLimit(_TerminatingEnv(), max_episode_steps=self.horizon)


def _agent(task=None, seed: int = 0, **overrides) -> SAC:
    return SAC(task or get_task("point"), SACSettings(**{**SMALL, **overrides}), seed=seed)


# ------------------------------------------------------------------ TD target: time-out vs terminal
def test_td_target_bootstraps_at_time_out_not_at_terminal():
    reward, next_q, next_logp = torch.tensor([1.0, 1.0]), torch.tensor([10.0, 10.0]), torch.tensor([-2.0, -2.0])
    y = td_target(reward, torch.tensor([0.0, 1.0]), next_q, next_logp, alpha=0.5, gamma=0.99)
    assert y[0].item() == pytest.approx(1.0 + 0.99 * (10.0 + 0.5 * 2.0))  # time-out: bootstraps
    assert y[1].item() == pytest.approx(1.0)  # true terminal: reward only


def test_buffer_stores_terminated_only_not_truncated():
    agent = _agent(_Task(), learning_starts=10_000)  # warm-up only: uniform random actions
    agent.learn(400)
    data = agent.buffer.data[: len(agent.buffer)]
    terminated = data[:, agent.buffer._t]
    next_x = data[:, agent.buffer._n]
    # Terminated exactly where the env's terminal condition held on next_obs ...
    np.testing.assert_array_equal(terminated == 1.0, next_x > 0.3)
    assert terminated.sum() > 0
    # Time-outs: the episode ended (the next row starts from a reset, not from this next_obs) but
    # no terminal condition held; they are stored as not terminated, so their targets bootstrap.
    episode_ended = data[1:, 0] != next_x[:-1]
    time_outs = episode_ended & (terminated[:-1] == 0)
    assert time_outs.sum() > 0
    assert np.all(next_x[:-1][time_outs] <= 0.3)


# ------------------------------------------------------------------ tanh-squashed log-probability
def test_squashed_log_prob_matches_change_of_variables():
    g = torch.Generator().manual_seed(0)
    mean = torch.randn(1000, 3, generator=g, dtype=torch.float64) * 2
    log_std = torch.rand(1000, 3, generator=g, dtype=torch.float64) * 3 - 2
    eps = torch.randn(1000, 3, generator=g, dtype=torch.float64)
    action, logp = squashed_gaussian(mean, log_std, eps)
    u = mean + log_std.exp() * eps
    ref = torch.distributions.TransformedDistribution(
        torch.distributions.Normal(mean, log_std.exp()), [torch.distributions.TanhTransform()]
    )
    # Reference on the pre-tanh u (TanhTransform's log|det| is finite there; atanh(action) is not
    # where tanh saturates): log N(u) - log|d tanh/du|.
    ref_logp = (ref.base_dist.log_prob(u) - ref.transforms[0].log_abs_det_jacobian(u, action)).sum(-1)
    torch.testing.assert_close(logp, ref_logp)
    # Where tanh does not saturate, the distribution's own log_prob(action) agrees too.
    ok = action.abs().max(-1).values < 0.99
    ref_ok = torch.distributions.TransformedDistribution(
        torch.distributions.Normal(mean[ok], log_std[ok].exp()), [torch.distributions.TanhTransform()]
    )
    torch.testing.assert_close(logp[ok], ref_ok.log_prob(action[ok]).sum(-1), rtol=1e-6, atol=1e-6)
    assert torch.all(action.abs() <= 1.0)


def test_squashed_density_integrates_to_one_in_1d():
    """Numerical reference: the density exp(log pi(a)) integrates to 1 over (-1, 1)."""
    mean, log_std = torch.tensor(0.7, dtype=torch.float64), torch.tensor(-0.3, dtype=torch.float64)
    a = torch.linspace(-1 + 1e-9, 1 - 1e-9, 200_001, dtype=torch.float64)
    eps = (torch.atanh(a) - mean) / log_std.exp()
    _, logp = squashed_gaussian(mean.expand(len(a), 1), log_std.expand(len(a), 1), eps[:, None])
    assert torch.trapezoid(logp.exp(), a).item() == pytest.approx(1.0, abs=1e-4)


# ------------------------------------------------------------------ temperature
@pytest.mark.parametrize("target_entropy, direction", [(-10.0, -1), (10.0, +1)])
def test_temperature_moves_toward_target_entropy(target_entropy, direction):
    """Planted bugs that fail it: the temperature's gradient of the wrong sign; a temperature step
    skipped on some updates; its learning rate not the policy's 3e-4."""
    # The squashed policy on 2-D actions has entropy <= log(2^2) = 1.39 < 10 and >> -10 at init.
    agent = _agent(target_entropy=target_entropy)
    agent.learn(SMALL["learning_starts"] - 1)
    before = agent.log_alpha.item()
    agent.learn(20)
    assert agent.updates == 20
    change = agent.log_alpha.item() - before
    # A gradient of one sign: each of Adam's first steps is lr (bias-corrected m / sqrt(v) = 1).
    assert change == pytest.approx(direction * 20 * 3e-4, rel=0.01)


# ------------------------------------------------------------------ save / restore
def _params(agent: SAC) -> list[torch.Tensor]:
    return [p.detach().clone() for m in (agent.policy, agent.q, agent.q_target) for p in m.parameters()] + [
        agent.log_alpha.detach().clone()
    ]


@pytest.mark.heavy
def test_state_dict_round_trip_continues_identically():
    """Resumed against uninterrupted. Planted bug that fails it: a restore that restarts the
    episode in progress (the checkpoint falls 30 steps into a 50-step point episode)."""
    a = _agent()
    a.learn(230)
    buf = io.BytesIO()
    torch.save(a.state_dict(), buf)  # the state is plain tensors / numbers / dicts
    buf.seek(0)
    state = torch.load(buf, weights_only=True)

    b = _agent(seed=123)  # a different seed: everything must come from the state
    b.load_state_dict(state)  # `a` runs on uninterrupted
    for x, y in zip(_params(a), _params(b)):
        torch.testing.assert_close(x, y, rtol=0, atol=0)
    a.pop_diagnostics(), b.pop_diagnostics()
    a.learn(170)
    b.learn(170)
    for x, y in zip(_params(a), _params(b)):
        torch.testing.assert_close(x, y, rtol=0, atol=0)
    np.testing.assert_array_equal(a.buffer.data[: len(a.buffer)], b.buffer.data[: len(b.buffer)])
    drop = lambda rows: [{k: v for k, v in r.items() if k != "steps_per_s"} for r in rows]  # noqa: E731
    assert drop(a.pop_diagnostics()) == drop(b.pop_diagnostics())
    assert a.samples == b.samples == 400 and a.updates == b.updates
    np.testing.assert_array_equal(a.act(np.ones(2), deterministic=False), b.act(np.ones(2), deterministic=False))


@pytest.mark.heavy
def test_same_seed_same_result_and_act_does_not_touch_training_rng():
    a, b = _agent(seed=7), _agent(seed=7)
    a.learn(150)
    b.learn(150)
    for _ in range(5):  # stochastic acting (evaluation) between learn calls uses its own RNG
        b.act(np.zeros(2), deterministic=False)
    a.learn(100)
    b.learn(100)
    for x, y in zip(_params(a), _params(b)):
        torch.testing.assert_close(x, y, rtol=0, atol=0)


# ------------------------------------------------------------------ interface
def test_learn_consumes_exactly_n_steps_and_act_shapes():
    agent = _agent()
    agent.learn(37)
    agent.learn(163)
    assert agent.samples == 200 and len(agent.buffer) == 200
    assert agent.updates == 200 - SMALL["learning_starts"] + 1
    rows = agent.pop_diagnostics()
    assert [r["samples"] for r in rows] == [100, 200]
    assert {"q_loss", "policy_loss", "alpha", "entropy"} <= set(rows[-1])
    one = agent.act(np.zeros(2), deterministic=True)
    many = agent.act(np.zeros((4, 2)), deterministic=False)
    assert one.shape == (2,) and many.shape == (4, 2)
    assert one.dtype == many.dtype == np.float32
    assert np.all(np.abs(many) <= 1.0)
    np.testing.assert_array_equal(one, agent.act(np.zeros(2), deterministic=True))


def test_fused_twin_q_pass_gives_the_two_pass_gradients():
    """One pass over [stored; policy] rows == Q-loss grads from the stored rows only, plus the
    policy-action gradient through detached Q weights."""
    torch.manual_seed(0)
    q = TwinQ(3, 2, [16, 16])
    x_buf = torch.randn(8, 5)
    a_pi = torch.randn(8, 2, requires_grad=True)
    obs = torch.randn(8, 3)
    y = torch.randn(8)

    out = q(torch.cat([x_buf, torch.cat([obs, a_pi], 1)]), weight_grad_rows=8)
    loss = (out[:, :8] - y).pow(2).mean() - out[:, 8:].min(0).values.mean()
    grads = torch.autograd.grad(loss, [*q.parameters(), a_pi])

    ref_q = (q(x_buf) - y).pow(2).mean()
    ref_w = torch.autograd.grad(ref_q, list(q.parameters()))
    detached = TwinQ(3, 2, [16, 16])
    detached.load_state_dict(q.state_dict())
    detached.requires_grad_(False)
    ref_a = torch.autograd.grad(-detached(torch.cat([obs, a_pi], 1)).min(0).values.mean(), a_pi)
    for g, r in zip(grads, [*ref_w, *ref_a]):
        torch.testing.assert_close(g, r)


# ------------------------------------------------------------------ replay buffer
def test_replay_buffer_wraps_around():
    buf = ReplayBuffer(capacity=5, obs_dim=2, act_dim=1)
    for i in range(7):
        buf.add(np.full(2, i), np.full(1, -i), float(i), i % 2 == 0, np.full(2, i + 0.5))
    assert len(buf) == 5 and buf.pos == 2
    np.testing.assert_array_equal(buf.data[:, 0], [5, 6, 2, 3, 4])  # the two oldest were overwritten
    np.testing.assert_array_equal(buf.data[:, buf._r], [5, 6, 2, 3, 4])
    np.testing.assert_array_equal(buf.data[:, buf._t], [0, 1, 1, 0, 1])
    np.testing.assert_array_equal(buf.data[:, buf._n], [5.5, 6.5, 2.5, 3.5, 4.5])
    batch = buf.sample(100, np.random.default_rng(0))
    assert set(batch.obs[:, 0].tolist()) == {2.0, 3.0, 4.0, 5.0, 6.0}
    torch.testing.assert_close(batch.next_obs[:, 0], batch.obs[:, 0] + 0.5)
    torch.testing.assert_close(batch.action[:, 0], -batch.obs[:, 0])
    torch.testing.assert_close(batch.obs_act, torch.cat([batch.obs, batch.action], 1))

    restored = ReplayBuffer(capacity=5, obs_dim=2, act_dim=1)
    restored.load_state_dict(buf.state_dict())
    np.testing.assert_array_equal(restored.data, buf.data)
    assert (restored.pos, restored.size) == (buf.pos, buf.size)


def test_partial_buffer_saves_only_the_filled_part():
    buf = ReplayBuffer(capacity=1000, obs_dim=3, act_dim=2)
    for i in range(10):
        buf.add(np.zeros(3), np.zeros(2), 0.0, False, np.zeros(3))
    assert buf.state_dict()["data"].shape == (10, buf.row_dim)


def test_buffer_size_on_humanoid():
    # (2 * 53 + 17 + 2) float32 per transition: 500 bytes, so 1M transitions are 500 MB.
    assert buffer_nbytes(1_000_000, 53, 17) == 500_000_000
    assert ReplayBuffer(10, 53, 17).nbytes == 10 * 500


# ------------------------------------------------------------------ update order
def test_actor_step_uses_the_updated_qs_and_leaves_their_weights_alone():
    """critic-then-actor: the policy gradient equals plain autograd through a detached copy of the
    Qs *after* the critic step, and the actor step writes no gradient into the Q weights."""
    agent = _agent()
    agent.learn(SMALL["learning_starts"] - 1)
    b = agent.buffer.sample(16, np.random.default_rng(0))
    eps = torch.randn(32, 2, generator=torch.Generator().manual_seed(1))
    alpha = agent.log_alpha.detach().exp()
    agent._critic_step(b, eps, alpha)
    q_grads = [p.grad.clone() for p in agent.q.parameters()]
    updated_q = TwinQ(2, 2, SMALL["q_hidden"])
    updated_q.load_state_dict(agent.q.state_dict())
    updated_q.requires_grad_(False)
    policy_before = [p.detach().clone() for p in agent.policy.parameters()]

    # Plain reference: the same loss, autograd to the policy only.
    mean, log_std = agent.policy(b.obs)
    a, logp = squashed_gaussian(mean, log_std, eps[:16])
    ref_loss = (alpha * logp - updated_q(torch.cat([b.obs, a], 1)).min(0).values).mean()
    ref = torch.autograd.grad(ref_loss, list(agent.policy.parameters()))

    agent._actor_step(b.obs, eps[:16], alpha)
    # Adam's first step is lr * sign(grad) (bias-corrected m / sqrt(v)), so compare the gradients.
    for p, g in zip(agent.policy.parameters(), ref):
        torch.testing.assert_close(p.grad, g)
    for p, g in zip(agent.q.parameters(), q_grads):
        assert torch.equal(p.grad, g)  # untouched by the actor step
    assert all(not torch.equal(p, q) for p, q in zip(agent.policy.parameters(), policy_before))


def test_critic_step_regresses_on_the_soft_td_target_of_the_target_qs():
    """One critic step's Q gradients equal autograd of 0.5 (Q - y)² against y computed by hand:
    the min of the two *target* Qs at the policy's next action, minus alpha log pi, masked at true
    terminals. On the terminating 1-D walk, so the batch holds terminals. Planted bugs that fail
    it: terminals bootstrapped; the online Qs in the target; the max of the twins."""
    agent = _agent(_Task(), learning_starts=10_000)
    agent.learn(300)
    with torch.no_grad():  # targets apart from the online Qs, as after many polyak steps
        for p in agent.q_target.parameters():
            p.add_(0.3 * torch.randn_like(p))
    b = agent.buffer.sample(64, np.random.default_rng(0))
    assert 0 < b.terminated.sum() < 64
    eps = torch.randn(128, 1, generator=torch.Generator().manual_seed(1))
    alpha = torch.tensor(0.7)
    with torch.no_grad():
        mean, log_std = agent.policy(b.next_obs)
        u = mean + log_std.exp() * eps[64:]
        a = torch.tanh(u)
        logp = (torch.distributions.Normal(mean, log_std.exp()).log_prob(u) - torch.log1p(-a.pow(2) + 1e-12)).sum(-1)
        twins = agent.q_target(torch.cat([b.next_obs, a], 1))
        y = b.reward + 0.99 * (1 - b.terminated) * (torch.minimum(twins[0], twins[1]) - 0.7 * logp)
    ref = torch.autograd.grad(0.5 * (agent.q(b.obs_act) - y).pow(2).mean(1).sum(), list(agent.q.parameters()))
    agent._critic_step(b, eps, alpha)
    for p, g in zip(agent.q.parameters(), ref):
        torch.testing.assert_close(p.grad, g, rtol=1e-4, atol=1e-6)


def test_targets_are_polyak_averages_of_the_updated_qs():
    """After one update: Q' = (1 - tau) Q'_before + tau Q_after, tau = 0.005. Planted bugs that fail
    it: the weights swapped (tau and 1 - tau); the Qs before their step averaged in; no update."""
    agent = _agent()
    agent.learn(SMALL["learning_starts"] - 1)
    with torch.no_grad():
        for p in agent.q_target.parameters():
            p.add_(0.3 * torch.randn_like(p))
    before = [p.detach().clone() for p in agent.q_target.parameters()]
    agent.learn(1)
    assert agent.updates == 1
    for target, q, old in zip(agent.q_target.parameters(), agent.q.parameters(), before):
        torch.testing.assert_close(target, 0.995 * old + 0.005 * q, rtol=1e-5, atol=1e-7)


def test_both_update_orders_make_the_same_critic_step():
    """The Q update does not depend on the order (it reads the pre-update policy either way); the
    orders differ only in which Qs the policy step sees."""
    a, b = _agent(), _agent(update_order="simultaneous")
    a.learn(SMALL["learning_starts"])  # the first update: both from the same nets, batch and noise
    b.learn(SMALL["learning_starts"])
    assert a.updates == b.updates == 1
    for x, y in zip(a.q.parameters(), b.q.parameters()):
        torch.testing.assert_close(x, y)  # later steps drift apart with the policies
    assert any(not torch.allclose(x, y) for x, y in zip(a.policy.parameters(), b.policy.parameters()))


def test_settings_refuse_unknown_activation_and_order():
    """The harness's one-line error (AlgorithmError) naming what is accepted. Planted bug that fails
    it: a bad value reaching the network builder (a KeyError there)."""
    with pytest.raises(AlgorithmError, match="policy_activation must be one of .*'tanh'.*, not 'gelu'"):
        _agent(policy_activation="gelu")
    with pytest.raises(AlgorithmError, match="update_order must be one of .*simultaneous.*, not 'actor-first'"):
        _agent(update_order="actor-first")
    assert isinstance(_agent().policy.net[1], torch.nn.Tanh)  # the paper's tanh policy by default


@pytest.mark.heavy
def test_random_steps_can_outlast_the_start_of_learning():
    # the SAC authors' warm-up: updates from learning_starts (100) on, uniform actions until random_steps
    for random_steps, first_policy_action in ((150, 150), (None, SMALL["learning_starts"])):
        agent = _agent(random_steps=random_steps)
        acted_at = []
        sample = agent.policy.sample
        agent.policy.sample = lambda x, gen: (acted_at.append(agent.samples), sample(x, gen))[1]
        agent.learn(200)
        assert agent.updates == 200 - SMALL["learning_starts"] + 1
        assert acted_at[0] == first_policy_action and len(acted_at) == 200 - first_policy_action
