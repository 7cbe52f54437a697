"""Fast unit tests of sac-v1 (algos/sac_v1.py), the paper's SAC: its targets on hand-computed
cases, its fixed temperature, and that it shares SAC's machinery (save/restore, acting)."""

from __future__ import annotations

import dataclasses
import io

import numpy as np
import pytest
import torch

import algos
from algos.base import AlgorithmError
from algos.sac_v1 import REWARD_SCALE, SACv1, SACv1Settings, q_target, value_target
from harness.tasks import get_task

torch.set_num_threads(1)

SMALL = dict(
    learning_starts=100,
    batch_size=32,
    buffer_size=10_000,
    q_hidden=[32, 32],
    value_hidden=[32, 32],
    log_every=100,
    reward_scale=5.0,
)


def _agent(seed: int = 0, **overrides) -> SACv1:
    return SACv1(get_task("point"), SACv1Settings(**{**SMALL, **overrides}), seed=seed)


# ------------------------------------------------------------------ targets, by hand
def test_value_target_is_min_q_minus_alpha_log_pi():
    q1, q2 = torch.tensor([3.0, -1.0, 2.0]), torch.tensor([2.5, 0.5, 2.0])
    logp = torch.tensor([-1.0, 0.4, 0.0])
    v = value_target(torch.minimum(q1, q2), logp, alpha=0.2)
    # 2.5 + 0.2 * 1 = 2.7;  -1 - 0.2 * 0.4 = -1.08;  2 - 0 = 2
    torch.testing.assert_close(v, torch.tensor([2.7, -1.08, 2.0]))


def test_q_target_scales_reward_and_bootstraps_at_time_out_not_at_terminal():
    reward, next_v = torch.tensor([1.0, 1.0, -2.0]), torch.tensor([10.0, 10.0, 4.0])
    terminated = torch.tensor([0.0, 1.0, 0.0])  # a time-out is stored as not terminated
    y = q_target(reward, terminated, next_v, reward_scale=5.0, gamma=0.99)
    # time-out: 5 * 1 + 0.99 * 10 = 14.9;  terminal: 5 * 1 = 5;  5 * -2 + 0.99 * 4 = -6.04
    torch.testing.assert_close(y, torch.tensor([14.9, 5.0, -6.04]))


def test_critic_step_regresses_on_those_targets():
    """One critic step's V and Q losses are the squared errors against value_target / q_target
    computed from the networks by hand (the agent's own code path, checked through its gradients)."""
    agent = _agent()
    agent.learn(SMALL["learning_starts"] - 1)  # fill the buffer, no update yet
    b = agent.buffer.sample(16, np.random.default_rng(0))
    eps = torch.randn(32, 2, generator=torch.Generator().manual_seed(1))
    v_before = [p.detach().clone() for p in agent.v.parameters()]

    with torch.no_grad():
        mean, log_std = agent.policy(b.obs)
        u = mean + log_std.exp() * eps[:16]
        a = torch.tanh(u)
        logp = (torch.distributions.Normal(mean, log_std.exp()).log_prob(u) - torch.log1p(-a.pow(2) + 1e-12)).sum(-1)
        q_sa = agent.q(torch.cat([b.obs, a], 1))
        v_y = torch.minimum(q_sa[0], q_sa[1]) - 1.0 * logp
        q_y = 5.0 * b.reward + 0.99 * (1 - b.terminated) * agent.v_target(b.next_obs)[0]
    v_ref = agent.v(b.obs)[0]
    ref = torch.autograd.grad(0.5 * (v_ref - v_y).pow(2).mean(), list(agent.v.parameters()))
    q_ref = agent.q(b.obs_act)
    ref_q = torch.autograd.grad(0.5 * (q_ref - q_y).pow(2).mean(1).sum(), list(agent.q.parameters()))

    agent._critic_step(b, eps, torch.tensor(1.0))
    for p, g in zip([*agent.v.parameters(), *agent.q.parameters()], [*ref, *ref_q]):
        torch.testing.assert_close(p.grad, g, rtol=1e-4, atol=1e-6)
    assert any(not torch.equal(p, q) for p, q in zip(agent.v.parameters(), v_before))  # the step moved V


# ------------------------------------------------------------------ fixed temperature, targets
@pytest.mark.heavy
def test_temperature_stays_fixed_and_v_target_tracks_v():
    """Planted bugs that fail it: a temperature that moves; V' not updated, or its polyak weights
    swapped (V' = 0.005 V'_before + 0.995 V)."""
    agent = _agent()
    agent.learn(300)
    assert agent.log_alpha.item() == 0.0 and not agent.log_alpha.requires_grad
    # V' is a polyak average of V: it moved away from its initial copy, but less than V did.
    fresh = _agent()
    moved = lambda m, m0: sum((p - q).abs().sum().item() for p, q in zip(m.parameters(), m0.parameters()))  # noqa: E731
    assert 0 < moved(agent.v_target, fresh.v_target) < moved(agent.v, fresh.v)
    # ... by exactly tau = 0.005 of the updated V per update
    before = [p.detach().clone() for p in agent.v_target.parameters()]
    agent.learn(1)
    for target, v, old in zip(agent.v_target.parameters(), agent.v.parameters(), before):
        torch.testing.assert_close(target, 0.995 * old + 0.005 * v, rtol=1e-5, atol=1e-7)


def test_reward_scale_per_task_and_explicit():
    cls, defaults = algos.get("sac-v1")
    assert cls is SACv1 and defaults.reward_scale is None and not defaults.autotune_alpha
    assert REWARD_SCALE["halfcheetah"] == REWARD_SCALE["walker2d"] == 5.0 and REWARD_SCALE["humanoid"] == 20.0
    small = dataclasses.replace(defaults, buffer_size=1000, batch_size=32)
    assert SACv1(get_task("humanoid"), small, seed=0).reward_scale == 20.0
    with pytest.raises(AlgorithmError, match="no reward scale"):
        SACv1(get_task("point"), small, seed=0)  # a task outside the table needs an explicit scale
    assert _agent(reward_scale=3.0).reward_scale == 3.0
    with pytest.raises(AlgorithmError, match="sac-v1 has a fixed temperature"):
        SACv1Settings(autotune_alpha=True).validate()


@pytest.mark.heavy
def test_state_dict_round_trip_continues_identically():
    """Resumed against uninterrupted. Planted bug that fails it: a restore that restarts the
    episode in progress (the checkpoint falls 30 steps into a 50-step point episode)."""
    a = _agent()
    a.learn(230)
    buf = io.BytesIO()
    torch.save(a.state_dict(), buf)
    buf.seek(0)
    state = torch.load(buf, weights_only=True)
    b = _agent(seed=123)
    b.load_state_dict(state)  # `a` runs on uninterrupted
    a.learn(120)
    b.learn(120)
    for m, n in [(a.policy, b.policy), (a.q, b.q), (a.v, b.v), (a.v_target, b.v_target)]:
        for x, y in zip(m.parameters(), n.parameters()):
            torch.testing.assert_close(x, y, rtol=0, atol=0)
    np.testing.assert_array_equal(a.buffer.data[: len(a.buffer)], b.buffer.data[: len(b.buffer)])
    assert a.samples == b.samples == 350
