"""Every fast kernel against its plain-PyTorch twin on the same inputs (`kernels=fast|plain`),
and the fast paths refusing architectures they do not support."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest
import torch
from torch import nn

from algos.common import compiled
from algos.common.normaliser import RunningNormaliser
from algos.common.policy import GaussianPolicy, NumpyActor, TorchActor
from algos.common.trpo_step import TRPOSettings, policy_params, policy_step
from algos.common.value import CompiledValueFitter, PlainValueFitter, ValueFitter, ValueFunction, make_value_fitter
from algos.dynamics import DynamicsModel
from algos.imagination import imagine, imagine_plain, resampled
from harness.tasks import get_task


def _setting(task_name: str, seed: int = 0):
    """A policy and a model with weights away from their ~0 initialisation, on real-looking statistics."""
    task = get_task(task_name)
    env = task.make_env()
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    rows = []
    for _ in range(600):
        nxt, _, term, trunc, _ = env.step(rng.uniform(-1, 1, task.act_dim))
        rows.append((obs, nxt))
        obs = env.reset()[0] if term or trunc else nxt
    o, n = (np.array(x, np.float32) for x in zip(*rows))
    torch.manual_seed(seed)
    norm = RunningNormaliser(task.obs_dim)
    norm.update(o)
    model = DynamicsModel(norm, task.act_dim, (32, 32))
    model.diff_normaliser.update(n - o)
    policy = GaussianPolicy(norm, task.act_dim)
    with torch.no_grad():
        for p in model.net.parameters():
            p.normal_(0.0, 0.05)
        for p in policy.mean_net.parameters():
            p.add_(0.3 * torch.randn_like(p))
        policy.log_std.fill_(-0.5)
    return task, policy, model, o


@pytest.mark.parametrize("task_name", ["halfcheetah", "hopper"])
def test_fused_imagined_step_equals_policy_and_model_step_by_step(task_name):
    task, policy, model, starts = _setting(task_name)
    args = (task.reward_fn, task.termination_fn, 4, 40)
    fast = imagine(policy, model, resampled(starts, np.random.default_rng(5)), *args, np.random.default_rng(6))
    plain = imagine_plain(policy, model, resampled(starts, np.random.default_rng(5)), *args, np.random.default_rng(6))
    if task.termination_fn is not None:
        assert plain.terminals.any()  # the restarts are exercised
    for name, got, want in zip(fast._fields, fast, plain):
        if got.dtype == torch.bool:
            assert torch.equal(got, want), name
        else:  # float32 in normalised vs raw coordinates
            torch.testing.assert_close(got, want, atol=2e-4, rtol=2e-4, msg=name)


def test_hand_written_policy_step_equals_autograd_policy_step():
    task, policy, _, obs = _setting("halfcheetah")
    obs_n = policy.normaliser(torch.from_numpy(obs[:500]))
    with torch.no_grad():
        actions = policy.mean_normalised(obs_n) + torch.randn(500, task.act_dim) * 0.6
    advantages = torch.randn(500)
    twin = copy.deepcopy(policy)
    for kind in ("plain", "limited"):
        fast = policy_step(policy, obs_n, actions, advantages, TRPOSettings(entropy_kind=kind), entropy_coef=0.01)
        plain = policy_step(
            twin,
            twin.normaliser(torch.from_numpy(obs[:500])),
            actions,
            advantages,
            TRPOSettings(entropy_kind=kind, kernels="plain"),
            entropy_coef=0.01,
        )
        assert fast["step_accepted"] == plain["step_accepted"] == 1.0
        for a, b in zip(policy_params(policy), policy_params(twin)):
            torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-4)
        assert fast["kl"] == pytest.approx(plain["kl"], rel=1e-3)


def test_hand_written_value_fit_equals_autograd_and_torch_adam_and_states_interchange():
    torch.manual_seed(0)
    value_fn = ValueFunction(RunningNormaliser(5), (16, 16))
    twin = copy.deepcopy(value_fn)
    obs_n, targets = torch.randn(300, 5), torch.randn(300)
    fast, plain = ValueFitter(value_fn), PlainValueFitter(twin)
    for fitter in (fast, plain):
        fitter.fit(obs_n, targets, 2, 64, torch.Generator().manual_seed(3))
    for a, b in zip(value_fn.parameters(), twin.parameters()):
        torch.testing.assert_close(a, b, atol=1e-6, rtol=1e-5)
    for key in ("exp_avg", "exp_avg_sq"):
        torch.testing.assert_close(fast.state_dict()[key], plain.state_dict()[key], atol=1e-7, rtol=1e-4)
    # A plain fitter restored from the fast one's state continues as the fast one does.
    resumed = PlainValueFitter(copy.deepcopy(value_fn))
    resumed.load_state_dict(fast.state_dict())
    fast.fit(obs_n, targets, 1, 64, torch.Generator().manual_seed(4))
    resumed.fit(obs_n, targets, 1, 64, torch.Generator().manual_seed(4))
    for a, b in zip(value_fn.parameters(), resumed.value_fn.parameters()):
        torch.testing.assert_close(a, b, atol=1e-6, rtol=1e-5)


def test_numpy_actor_equals_the_policy():
    _, policy, _, obs = _setting("halfcheetah")
    fast, plain = NumpyActor(policy), TorchActor(policy)
    np.testing.assert_allclose(fast.mean(obs[:20]), plain.mean(obs[:20]), atol=1e-5)
    np.testing.assert_allclose(
        fast.sample(obs[:20], np.random.default_rng(1)), plain.sample(obs[:20], np.random.default_rng(1)), atol=1e-5
    )


class _ReluPolicy(GaussianPolicy):
    """A policy the fast kernels do not support: ReLU hidden units."""

    def __init__(self, normaliser, act_dim, hidden=(32, 32), init_log_std=0.0):
        super().__init__(normaliser, act_dim, hidden, init_log_std)
        self.mean_net = nn.Sequential(*[nn.ReLU() if isinstance(m, nn.Tanh) else m for m in self.mean_net])


def test_fast_paths_refuse_other_architectures_and_the_plain_twins_run_them(monkeypatch):
    import algos.slbo

    monkeypatch.setattr(algos.slbo, "GaussianPolicy", _ReluPolicy)
    cls, settings = algos.get("slbo")
    small = dataclasses.replace(
        settings,
        samples_per_stage=200,
        n_inner=1,
        n_model=2,
        n_policy=1,
        imagined_rollouts=2,
        imagined_horizon=50,
        model_hidden=[16],
        total_samples=200,
    )
    with pytest.raises(TypeError, match="kernels=plain"):
        cls(get_task("point"), small, seed=0)
    algo = cls(get_task("point"), dataclasses.replace(small, kernels="plain"), seed=0)
    algo.learn(200)  # one stage on the plain paths
    assert algo.stages_done == 1
    relu_value = ValueFunction(RunningNormaliser(3))
    relu_value.net = nn.Sequential(*[nn.ReLU() if isinstance(m, nn.Tanh) else m for m in relu_value.net])
    with pytest.raises(TypeError, match="kernels=plain"):
        make_value_fitter(relu_value, 1e-3, "fast")
    assert isinstance(make_value_fitter(relu_value, 1e-3, "plain"), PlainValueFitter)


def test_value_fit_dropping_the_last_partial_minibatch_matches_its_twin():
    # the reference's iterator yields only whole minibatches: 300 samples -> 4 of 64 per epoch
    torch.manual_seed(0)
    value_fn = ValueFunction(RunningNormaliser(5), (16, 16))
    twin, kept = copy.deepcopy(value_fn), copy.deepcopy(value_fn)
    obs_n, targets = torch.randn(300, 5), torch.randn(300)
    fast, plain = ValueFitter(value_fn), PlainValueFitter(twin)
    for fitter in (fast, plain):
        fitter.fit(obs_n, targets, 2, 64, torch.Generator().manual_seed(3), drop_last=True)
    assert fast.steps == plain.steps == 2 * 4
    for a, b in zip(value_fn.parameters(), twin.parameters()):
        torch.testing.assert_close(a, b, atol=1e-6, rtol=1e-5)
    ValueFitter(kept).fit(obs_n, targets, 2, 64, torch.Generator().manual_seed(3))
    assert not torch.equal(next(kept.parameters()), next(value_fn.parameters()))


# --- the compiled kernels (numba) against the PyTorch fast path and the plain twins ----------------
@pytest.fixture
def without_compiled(monkeypatch):
    """The compiled kernels unavailable, as on a machine where numba cannot load."""
    monkeypatch.setattr(compiled, "_state", {"available": False, "reason": "switched off by a test"})


def test_compiled_kernels_run_here():
    """CI and a fresh install have numba: the fast path is the compiled one (a broken install
    would fall back silently to the slower PyTorch path and pass every other test)."""
    assert compiled.available(), compiled._state.get("reason")


def test_compiled_tanh_is_within_a_few_ulp_and_keeps_nan_and_limits():
    x = np.concatenate([np.linspace(-12, 12, 200_001), [1e-30, -1e-30, 0.0, 1e-4, 30.0, -30.0, np.inf, -np.inf]])
    x = x.astype(np.float32)
    got = x.copy()
    compiled.tanh_inplace(got)
    exact = np.tanh(x.astype(np.float64))
    ulp = np.spacing(np.abs(exact).astype(np.float32)).astype(np.float64)
    assert (np.abs(got - exact) / ulp).max() <= 6  # torch.tanh: <= 2
    with_nan = np.array([np.nan, 0.5], np.float32)
    compiled.tanh_inplace(with_nan)
    assert np.isnan(with_nan[0]) and with_nan[1] == pytest.approx(np.tanh(0.5), rel=1e-6)
    slope = np.empty_like(x)
    again = x.copy()
    compiled.tanh_and_slope(again, slope)
    np.testing.assert_array_equal(again, got)
    np.testing.assert_allclose(slope, 1 - got.astype(np.float64) ** 2, atol=1e-6)


@pytest.mark.parametrize("drop_last", [False, True])
def test_compiled_value_fit_equals_the_pytorch_fit_and_autograd_and_states_interchange(drop_last):
    torch.manual_seed(0)
    value_fn = ValueFunction(RunningNormaliser(7), (24, 16))
    twins = [copy.deepcopy(value_fn) for _ in range(2)]
    obs_n, targets = torch.randn(330, 7), torch.randn(330)
    fitters = [CompiledValueFitter(value_fn), ValueFitter(twins[0]), PlainValueFitter(twins[1])]
    for fitter in fitters:
        fitter.fit(obs_n, targets, 3, 64, torch.Generator().manual_seed(3), drop_last=drop_last)
    assert fitters[0].steps == fitters[1].steps == fitters[2].steps == 3 * (5 if drop_last else 6)
    for twin in twins:
        for a, b in zip(value_fn.parameters(), twin.parameters()):
            torch.testing.assert_close(a, b, atol=2e-6, rtol=1e-5)
    for key in ("exp_avg", "exp_avg_sq"):
        torch.testing.assert_close(fitters[0].state_dict()[key], fitters[2].state_dict()[key], atol=1e-7, rtol=1e-4)
    # the PyTorch fit restored from the compiled one's state continues as the compiled one does
    resumed_fn = copy.deepcopy(value_fn)
    resumed = ValueFitter(resumed_fn)
    resumed.load_state_dict(fitters[0].state_dict())
    for fitter in (fitters[0], resumed):
        fitter.fit(obs_n, targets, 1, 64, torch.Generator().manual_seed(4), drop_last=drop_last)
    for a, b in zip(value_fn.parameters(), resumed_fn.parameters()):
        torch.testing.assert_close(a, b, atol=2e-6, rtol=1e-5)


@pytest.mark.parametrize("task_name", ["halfcheetah", "hopper"])
def test_compiled_imagined_steps_equal_the_pytorch_fused_step(task_name, monkeypatch):
    task, policy, model, starts = _setting(task_name)
    args = (task.reward_fn, task.termination_fn, 4, 60)
    fast = imagine(policy, model, resampled(starts, np.random.default_rng(5)), *args, np.random.default_rng(6))
    monkeypatch.setattr(compiled, "_state", {"available": False, "reason": "test", "noted": True})
    torch_path = imagine(policy, model, resampled(starts, np.random.default_rng(5)), *args, np.random.default_rng(6))
    if task.termination_fn is not None:
        assert torch_path.terminals.any()
    for name, got, want in zip(fast._fields, fast, torch_path):
        if got.dtype == torch.bool:
            assert torch.equal(got, want), name
        else:
            torch.testing.assert_close(got, want, atol=2e-4, rtol=2e-4, msg=name)


def test_without_numba_the_pytorch_fast_path_runs_and_says_so_once(without_compiled, capsys):
    task, policy, model, starts = _setting("hopper")
    fitter = make_value_fitter(ValueFunction(RunningNormaliser(5)), 1e-3)
    assert type(fitter) is ValueFitter
    args = (task.reward_fn, task.termination_fn, 3, 40)
    batch = imagine(policy, model, resampled(starts, np.random.default_rng(5)), *args, np.random.default_rng(6))
    plain = imagine_plain(policy, model, resampled(starts, np.random.default_rng(5)), *args, np.random.default_rng(6))
    torch.testing.assert_close(batch.obs, plain.obs, atol=2e-4, rtol=2e-4)
    err = capsys.readouterr().err
    assert err.count("compiled kernels unavailable (switched off by a test)") == 1, err
    assert len(err.strip().splitlines()) == 1


def test_tanh_mlp_in_float32_at_batch_size_matches_autograd():
    """The compiled tanh (above COMPILED_TANH_MIN elements) and the narrow output layer's
    transposed products, against autograd on the policy's own network."""
    _, policy, _, obs = _setting("halfcheetah")
    from algos.common import tanh_mlp

    x = policy.normaliser(torch.from_numpy(np.concatenate([obs] * 4)))  # 2,400 rows: 76,800 tanh inputs a layer
    assert x.shape[0] * 32 >= tanh_mlp.COMPILED_TANH_MIN and tanh_mlp._narrow(policy.act_dim)
    linears = tanh_mlp.linear_layers(policy.mean_net)
    layout = tanh_mlp.BlockLayout(linears)
    params = list(policy.mean_net.parameters())
    blocks = layout.blocks(layout.from_params(torch.cat([p.detach().reshape(-1) for p in params])))
    saved, out = tanh_mlp.forward(blocks, x)
    torch.testing.assert_close(out, policy.mean_net(x).detach(), atol=2e-6, rtol=1e-5)
    torch.testing.assert_close(tanh_mlp.evaluate(policy.mean_net, x), out, atol=2e-6, rtol=1e-5)
    u = torch.randn_like(out)
    grad = torch.empty(layout.size)
    tanh_mlp.vjp(blocks, saved, u, layout.blocks(grad))
    expected = torch.autograd.grad((policy.mean_net(x) * u).sum(), params)
    torch.testing.assert_close(layout.to_params(grad), torch.cat([g.reshape(-1) for g in expected]), atol=1e-3, rtol=1e-4)
    tangent = torch.randn(layout.size)
    names = [n for n, _ in policy.mean_net.named_parameters()]
    primals = {n: p.detach() for n, p in policy.mean_net.named_parameters()}
    tangents = dict(zip(names, [t.view_as(p) for t, p in zip(torch.split(tangent, [p.numel() for p in params]), params)]))
    _, jv = torch.func.jvp(lambda p: torch.func.functional_call(policy.mean_net, p, (x,)), (primals,), (tangents,))
    torch.testing.assert_close(tanh_mlp.jvp(blocks, saved, layout.blocks(layout.from_params(tangent))), jv, atol=1e-4, rtol=1e-4)
