"""SLBO's parts: dynamics model, multi-step loss, dataset windows, imagined rollouts, the stage loop."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

import algos
from algos.base import AlgorithmError
from algos.common.normaliser import RunningNormaliser
from algos.common.policy import GaussianPolicy
from algos.dataset import OUNoise, TransitionDataset
from algos.dynamics import DynamicsModel, ModelTrainer, criterion_of
from algos.imagination import imagine, resampled
from harness.tasks import get_task


def _model(obs_dim=3, act_dim=2, hidden=(64, 64), seed=0, weight_std=None):
    """A model; `weight_std` redraws its weights N(0, weight_std²) for a model that is not ~0."""
    torch.manual_seed(seed)
    model = DynamicsModel(RunningNormaliser(obs_dim), act_dim, hidden)
    if weight_std is not None:
        with torch.no_grad():
            for p in model.net.parameters():
                p.normal_(0.0, weight_std)
    return model


def test_criteria_on_a_known_error():
    e = torch.tensor([[3.0, 4.0]])
    assert criterion_of(e, "l2").item() == pytest.approx(math.sqrt(12.5))  # ‖e‖ / √d
    assert criterion_of(e, "squared").item() == pytest.approx(12.5)
    assert criterion_of(e, "l1").item() == pytest.approx(3.5)
    # The norm grows linearly with the error, its square quadratically: outliers weigh less in ℓ2.
    assert criterion_of(2 * e, "l2").item() == pytest.approx(2 * criterion_of(e, "l2").item())
    assert criterion_of(2 * e, "squared").item() == pytest.approx(4 * criterion_of(e, "squared").item())


def test_h1_multi_step_loss_is_the_one_step_loss():
    model = _model()
    obs, act, nxt = torch.randn(16, 1, 3), torch.randn(16, 1, 2), torch.randn(16, 1, 3)
    model.diff_normaliser.update((nxt - obs)[:, 0])
    ends = torch.zeros(16, 1, dtype=torch.bool)
    loss = model.multi_step_loss(obs, act, nxt, ends, "l2")
    pred = model.normalised_difference(obs[:, 0], act[:, 0])
    true = model.diff_normaliser(nxt[:, 0] - obs[:, 0])
    torch.testing.assert_close(loss, criterion_of(pred - true, "l2").mean())


def test_multi_step_rollout_resets_to_the_real_state_at_an_episode_end():
    """Planted bugs that fail it: no reset at an episode end; a reset at every step (the one-step
    loss); step 2's error measured from the real state instead of the predicted one."""
    model = _model(weight_std=0.3)  # the freshly initialised model predicts ~μ_Δ from every state
    obs, act, nxt = torch.randn(4, 2, 3), torch.randn(4, 2, 2), torch.randn(4, 2, 3)
    ends = torch.tensor([[True, False]] * 4)
    with_reset = model.multi_step_loss(obs, act, nxt, ends, "squared")
    # With the reset, step 2 starts from the real obs[:, 1]: the same as two independent H=1 losses.
    one = [
        model.multi_step_loss(obs[:, i : i + 1], act[:, i : i + 1], nxt[:, i : i + 1], ends[:, i : i + 1], "squared")
        for i in range(2)
    ]
    torch.testing.assert_close(with_reset, (one[0] + one[1]) / 2)
    without = model.multi_step_loss(obs, act, nxt, torch.zeros_like(ends), "squared")
    assert not torch.isclose(with_reset, without)
    # Without the reset, step 2 starts from the model's own prediction, and its error is the
    # predicted change from there against the real change obs[:, 1] -> nxt[:, 1].
    scale = model.diff_normaliser.raw_std.clamp_min(1e-6).float()
    with torch.no_grad():
        s1 = model(obs[:, 0], act[:, 0])
        s2 = model(s1, act[:, 1])
        e1 = ((s1 - obs[:, 0]) - (nxt[:, 0] - obs[:, 0])) / scale
        e2 = ((s2 - s1) - (nxt[:, 1] - obs[:, 1])) / scale
        torch.testing.assert_close(without, ((e1.pow(2).mean(-1) + e2.pow(2).mean(-1)) / 2).mean())


@pytest.mark.heavy
def test_model_learns_a_linear_system():
    rng = np.random.default_rng(0)
    A = np.array([[0.9, 0.1, 0.0], [0.0, 0.95, 0.1], [-0.1, 0.0, 0.9]], np.float32)
    B = np.array([[0.1, 0.0], [0.0, 0.1], [0.05, 0.05]], np.float32)
    data = TransitionDataset(5000, 3, 2)
    s = rng.standard_normal(3).astype(np.float32)
    rows = []
    for t in range(5000):
        a = rng.uniform(-1, 1, 2).astype(np.float32)
        s2 = A @ s + B @ a
        rows.append((s, a, s2, False, t % 100 == 99))
        s = s2 if t % 100 != 99 else rng.standard_normal(3).astype(np.float32)
    obs, act, nxt, term, tout = (np.array(x) for x in zip(*rows))
    data.add(obs, act, nxt, term, tout)
    model = _model()
    model.state_normaliser.update(obs)
    model.diff_normaliser.update(nxt - obs)
    trainer = ModelTrainer(model, criterion="l2")
    for _ in range(1500):
        trainer.step(data.sample_windows(64, 2, rng))
    with torch.no_grad():
        pred = model(torch.from_numpy(obs[:1000]), torch.from_numpy(act[:1000])).numpy()
    # The relative error of the predicted change must be small (an untrained model's is ~1).
    rel = np.linalg.norm(pred - nxt[:1000]) / np.linalg.norm(nxt[:1000] - obs[:1000])
    assert rel < 0.1, rel


def test_dataset_is_fifo_and_windows_stay_in_order():
    data = TransitionDataset(10, 1, 1)
    for start in (0, 6, 12):  # 18 rows into 10 slots: rows 8..17 remain
        x = np.arange(start, start + 6, dtype=np.float32)[:, None]
        data.add(x, x, x + 0.5, np.zeros(6, bool), np.zeros(6, bool))
    assert data.size == 10
    obs = data.windows(np.arange(0, 9), 2)[0][:, :, 0].numpy()
    np.testing.assert_array_equal(obs[:, 0], np.arange(8, 17))
    np.testing.assert_array_equal(obs[:, 1], np.arange(9, 18))
    restored = TransitionDataset(10, 1, 1)
    restored.load_state_dict(data.state_dict())
    np.testing.assert_array_equal(restored.windows(np.arange(9), 2)[0].numpy(), data.windows(np.arange(9), 2)[0].numpy())


def test_ou_noise_is_mean_reverting_and_correlated():
    noise = OUNoise(1, np.random.default_rng(0))
    xs = np.array([noise()[0] for _ in range(20000)])
    assert abs(xs.mean()) < 0.1
    assert np.corrcoef(xs[:-1], xs[1:])[0, 1] > 0.7  # θ = 0.15: lag-1 correlation ≈ 0.85
    assert xs.std() == pytest.approx(0.3 / math.sqrt(1 - 0.85**2), rel=0.15)


@pytest.mark.parametrize("task_name", ["hopper", "halfcheetah"])
def test_imagined_rewards_and_dones_are_the_tasks(task_name):
    task = get_task(task_name)
    torch.manual_seed(0)
    norm = RunningNormaliser(task.obs_dim)
    env = task.make_env()
    starts = np.stack([env.reset(seed=i)[0] for i in range(20)]).astype(np.float32)
    norm.update(starts + np.random.default_rng(1).standard_normal(starts.shape))  # unit-scale statistics
    model = DynamicsModel(norm, task.act_dim, (32, 32))
    model.diff_normaliser.update(np.random.default_rng(0).standard_normal((100, task.obs_dim)) * 0.1)
    policy = GaussianPolicy(norm, task.act_dim)
    batch = imagine(
        policy,
        model,
        resampled(starts, np.random.default_rng(2)),
        task.reward_fn,
        task.termination_fn,
        4,
        50,
        np.random.default_rng(0),
    )
    assert batch.obs.shape == (200, task.obs_dim)
    torch.testing.assert_close(batch.rewards, task.reward_fn(batch.obs, batch.actions, batch.next_obs).float())
    if task.termination_fn is None:
        assert not batch.terminals.any()
    else:
        np.testing.assert_array_equal(
            batch.terminals.numpy(), task.termination_fn(batch.obs, batch.actions, batch.next_obs).numpy()
        )
    with torch.no_grad():
        torch.testing.assert_close(batch.next_obs, model(batch.obs, batch.actions), atol=1e-4, rtol=1e-4)
    # A rollout continues from its own prediction, or restarts from a real reset state after a terminal.
    ends = (batch.terminals | batch.timeouts).numpy()
    for i in range(199):
        if not ends[i]:
            torch.testing.assert_close(batch.obs[i + 1], batch.next_obs[i])
        elif batch.terminals[i]:
            assert (np.abs(starts - batch.obs[i + 1].numpy()).max(1) < 1e-6).any()
    assert batch.timeouts.numpy()[49::50].sum() + batch.terminals.numpy()[49::50].sum() == 4


@pytest.mark.filterwarnings("error")  # e.g. a scratch buffer of the wrong shape that torch resizes
@pytest.mark.parametrize("policy_hidden", [(32, 32), (16, 8, 4), (8,)])
def test_imagined_actions_are_the_policys(policy_hidden):
    task = get_task("halfcheetah")
    torch.manual_seed(0)
    norm = RunningNormaliser(task.obs_dim)
    starts = np.random.default_rng(0).standard_normal((6, task.obs_dim)).astype(np.float32)
    norm.update(starts)
    model = DynamicsModel(norm, task.act_dim, (16, 16))
    policy = GaussianPolicy(norm, task.act_dim, policy_hidden)
    with torch.no_grad():
        for p in policy.mean_net.parameters():  # larger weights than the 0.01-scaled init
            p.add_(0.5 * torch.randn_like(p))
        policy.log_std.fill_(-3.0)
    batch = imagine(
        policy, model, resampled(starts, np.random.default_rng(2)), task.reward_fn, None, 2, 20, np.random.default_rng(1)
    )
    with torch.no_grad():
        noise = (batch.actions - policy(batch.obs)) / policy.log_std.exp()
    assert noise.abs().max() < 6 and abs(noise.std().item() - 1.0) < 0.15  # a = mean(s) + σ ε, ε ~ N(0, 1)


def test_a_diverging_model_ends_its_rollouts_with_finite_data():
    task = get_task("halfcheetah")
    norm = RunningNormaliser(task.obs_dim)
    starts = np.zeros((5, task.obs_dim), np.float32)
    model = DynamicsModel(norm, task.act_dim, (8,))
    policy = GaussianPolicy(norm, task.act_dim)
    with torch.no_grad():
        model.net[-1].bias[:3] = float("nan")  # every prediction is non-finite (an inf would be clipped)
    batch = imagine(
        policy,
        model,
        resampled(starts, np.random.default_rng(2)),
        task.reward_fn,
        task.termination_fn,
        2,
        10,
        np.random.default_rng(0),
    )
    assert batch.terminals.all() and torch.isfinite(batch.next_obs).all()
    torch.testing.assert_close(batch.next_obs, batch.obs)  # a diverged step stays where it was


@pytest.mark.parametrize("task_name", ["halfcheetah", "hopper"])
@pytest.mark.parametrize("blow_up", [False, True])
@pytest.mark.heavy
def test_looking_for_ends_in_blocks_gives_the_per_step_result(task_name, blow_up):
    # Imagined steps run in blocks, each looked at once for terminations and non-finite
    # predictions; a block with an end is redone from the step after it. Looking after every step
    # (check_every=1) is the plain way: the batches must be equal bit for bit.
    task = get_task(task_name)
    torch.manual_seed(0)
    norm = RunningNormaliser(task.obs_dim)
    starts = np.random.default_rng(0).standard_normal((6, task.obs_dim)).astype(np.float32)
    if task_name == "hopper":
        starts[:, 1] += 1.25  # healthy heights, so rollouts run a while before they fall
    model = DynamicsModel(norm, task.act_dim, (16,))
    policy = GaussianPolicy(norm, task.act_dim)
    with torch.no_grad():
        if blow_up:  # from a reset state the prediction is finite (then clipped to ±100); from a
            # clipped one the hidden layer overflows to inf and the output is inf - inf = NaN: every
            # rollout diverges at its second step, restarts, and so on
            model.net[0].weight.normal_().mul_(1e36)
            model.net[-1].weight.normal_()
        else:
            model.net[-1].weight.normal_(0.0, 0.02)  # states drift: some rollouts end, not all
    batches = [
        imagine(
            policy,
            model,
            resampled(starts, np.random.default_rng(2)),
            task.reward_fn,
            task.termination_fn,
            3,
            100,
            np.random.default_rng(3),
            check_every=k,
        )
        for k in (1, None, 7, 100)
    ]
    per_step = batches[0]
    assert per_step.terminals.any() == (blow_up or task.termination_fn is not None)
    if not blow_up:  # (hopper's test fails every clipped prediction: a blow-up ends every step)
        assert not per_step.terminals.all()
    for batch in batches[1:]:
        for got, want in zip(batch, per_step):
            torch.testing.assert_close(got, want, rtol=0, atol=0)


def test_variants_have_the_papers_settings():
    _, slbo = algos.get("slbo")
    _, mse = algos.get("slbo-mse")
    _, mb = algos.get("mb-trpo")
    assert (slbo.n_inner, slbo.n_model, slbo.n_policy, slbo.model_loss, slbo.multi_step) == (20, 100, 40, "l2", 2)
    assert mse.model_loss == "squared" and mse.n_inner == 20
    assert (mb.n_inner, mb.n_model, mb.n_policy) == (1, 2000, 200)
    assert slbo.entropy_coef == 0.005 and slbo.samples_per_stage == 10_000
    assert (slbo.entropy_kind, slbo.entropy_off, slbo.entropy_off_stage) == ("limited", "stage", 50)


def test_refuses_a_task_without_reward_function():
    cls, settings = algos.get("slbo")
    with pytest.raises(AlgorithmError, match="needs a reward function"):
        cls(get_task("cheetah-run"), settings, seed=0)


def _small(settings, **kw):
    return dataclasses.replace(
        settings,
        samples_per_stage=500,
        n_inner=2,
        n_model=20,
        n_policy=3,
        imagined_rollouts=4,
        imagined_horizon=50,
        model_hidden=[64, 64],
        total_samples=1000,
        **kw,
    )


@pytest.mark.heavy
def test_state_dict_round_trip_continues_identically():
    cls, settings = algos.get("slbo")
    task = get_task("point")
    a = cls(task, _small(settings), seed=1)
    a.learn(500)  # one stage, ending on an episode boundary (horizon 50)
    b = cls(task, _small(settings), seed=99)
    b.load_state_dict(a.state_dict())
    a.learn(500)
    b.learn(500)
    obs = np.random.default_rng(0).standard_normal((5, 2)).astype(np.float32)
    np.testing.assert_array_equal(a.act(obs, True), b.act(obs, True))


@pytest.mark.heavy
def test_one_learn_call_over_several_stages_equals_one_call_per_stage():
    # (A bug once ran only the first stage of a learn() call longer than a stage, e.g. with
    # `--eval-every` above the stage size.)
    cls, settings = algos.get("slbo")
    task = get_task("point")
    a, b = cls(task, _small(settings), seed=3), cls(task, _small(settings), seed=3)
    a.learn(1300)
    for n in (500, 500, 300):
        b.learn(n)
    assert a.stages_done == b.stages_done == 2 and a.samples == b.samples == 1300
    obs = np.random.default_rng(0).standard_normal((5, 2)).astype(np.float32)
    np.testing.assert_array_equal(a.act(obs, True), b.act(obs, True))
    a.learn(200)
    b.learn(200)
    assert a.stages_done == b.stages_done == 3
    np.testing.assert_array_equal(a.act(obs, True), b.act(obs, True))


@pytest.mark.heavy
def test_slbo_learns_point():
    """Planted bugs that fail it: random play (-40); a policy at its first stage's level (seed 0: -19)."""
    cls, settings = algos.get("slbo")
    task = get_task("point")
    s = dataclasses.replace(
        settings,
        samples_per_stage=1000,
        n_inner=5,
        n_model=50,
        n_policy=10,
        imagined_rollouts=8,
        imagined_horizon=50,
        model_hidden=[64, 64],
        total_samples=5000,
    )
    algo = cls(task, s, seed=0)
    algo.learn(5000)
    from harness.record.evaluation import evaluate

    returns = evaluate(algo, task, seed=0, episodes=10, deterministic=True)
    # Today's code, seeds 0, 1: -2.7, -3.2 after 5 stages; seed 1 after 4: -4.6; random play -40.
    assert returns.mean() > -4.0, returns.mean()


def test_stage_diagnostics_say_how_often_real_and_imagined_episodes_end():
    cls, settings = algos.get("slbo")
    agent = cls(get_task("hopper"), _small(settings), seed=0)
    agent.learn(500)
    rows = agent.pop_diagnostics()
    assert rows and all(0.0 <= r["imagined_terminals"] <= 1.0 for r in rows)
    # The initial policy's near-unit-std torques topple the hopper within a few dozen steps
    # (rllab's hopper ends below height 0.7 or past 0.2 rad), so 500 real steps hold terminals.
    assert all(r["real_terminals"] == rows[0]["real_terminals"] > 0 for r in rows)
