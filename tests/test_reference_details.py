"""The reference implementation's details that change what SLBO learns (spec: algorithms.md,
"Reference details that change results"; tasks.md, "Model parameters beyond timestep and
integrator"). Each test fails on the code before these details were matched."""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest
import torch

import algos
from algos.common.normaliser import RunningNormaliser
from algos.common.policy import GaussianPolicy
from algos.dynamics import DynamicsModel
from algos.imagination import FreshResets, imagine
from harness.tasks import get_task


def _real_data(name: str, n: int, seed: int = 0):
    """n real transitions of random play (actions beyond [-1, 1] too) and the start states seen."""
    env = get_task(name).make_env()
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    rows, starts = [], [obs]
    while len(rows) < n:
        action = rng.uniform(-1.5, 1.5, env.action_space.shape)
        next_obs, _, terminated, truncated, _ = env.step(action)
        rows.append((obs, action, next_obs))
        obs = next_obs
        if terminated or truncated:
            obs, _ = env.reset()
            starts.append(obs)
    return [np.array(x, dtype=np.float32) for x in zip(*rows)], np.array(starts, dtype=np.float32)


def _trained_looking(model: DynamicsModel, std: float = 0.05, seed: int = 0) -> DynamicsModel:
    """Weights far from the ~0 initialisation, so predictions move every dimension."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.net.parameters():
            p.copy_(torch.randn(p.shape, generator=gen) * std)
    return model


# --- 1. a dimension that never changes never changes in imagination ---------------------------
def test_dimensions_with_zero_sigma_delta_stay_exactly_constant_in_a_500_step_rollout():
    task = get_task("halfcheetah")
    (obs, act, nxt), _ = _real_data("halfcheetah", 3000)
    norm = RunningNormaliser(task.obs_dim)
    norm.update(obs)
    torch.manual_seed(0)
    model = _trained_looking(DynamicsModel(norm, task.act_dim, (64, 64)))
    model.diff_normaliser.update(nxt - obs)
    still = (model.diff_normaliser.raw_std == 0).numpy()
    # The planar cheetah's COM y-position and y-velocity: exactly 0 in every real transition.
    assert still.sum() >= 2, still
    policy = GaussianPolicy(norm, task.act_dim)
    resets = FreshResets(task.make_env(), seed=0)
    batch = imagine(policy, model, resets, task.reward_fn, None, 2, 500, np.random.default_rng(0))
    states = torch.cat([batch.obs, batch.next_obs]).numpy()
    assert np.all(states[:, still] == obs[0, still])
    assert np.ptp(states[:, ~still], axis=0).min() > 0  # the other dimensions do move


# --- 2. the prediction is clipped to ±100 in normalised units ----------------------------------
def test_normalised_prediction_never_leaves_plus_minus_100():
    task = get_task("halfcheetah")
    (obs, act, nxt), _ = _real_data("halfcheetah", 2000)
    norm = RunningNormaliser(task.obs_dim)
    norm.update(obs)
    model = _trained_looking(DynamicsModel(norm, task.act_dim, (32,)), std=1e3)  # huge weights
    model.diff_normaliser.update(nxt - obs)
    with torch.no_grad():
        predicted_n = norm(model(torch.from_numpy(obs), torch.from_numpy(act)))
    assert predicted_n.abs().max().item() == pytest.approx(100.0)  # it reaches the clip, never beyond
    batch = imagine(
        GaussianPolicy(norm, task.act_dim),
        model,
        FreshResets(task.make_env(), 0),
        task.reward_fn,
        None,
        2,
        50,
        np.random.default_rng(0),
    )
    assert norm(batch.next_obs).abs().max().item() <= 100.0 + 1e-3  # float32 round trip


# --- 3. initialisation ------------------------------------------------------------------------
def test_model_weights_start_truncated_normal_with_std_1e_5_and_policy_rows_normc():
    torch.manual_seed(0)
    model = DynamicsModel(RunningNormaliser(17), 6, (500, 500))
    for layer in (m for m in model.net if isinstance(m, torch.nn.Linear)):
        w = layer.weight.detach()
        # TensorFlow's truncated normal: within ±2 std, and std 1e-5 × 0.88 (the truncation's
        # factor) within 2% at these sizes; biases 0.
        assert w.abs().max().item() <= 2e-5 and w.std().item() == pytest.approx(0.88e-5, rel=0.02)
        assert not layer.bias.detach().any()
    policy = GaussianPolicy(RunningNormaliser(17), 6)
    linears = [m for m in policy.mean_net if isinstance(m, torch.nn.Linear)]
    for layer, norm in zip(linears, (1.0, 1.0, 0.01)):
        row_norms = layer.weight.detach().norm(dim=1)
        torch.testing.assert_close(row_norms, torch.full_like(row_norms, norm))
        assert not layer.bias.detach().any()
    assert torch.equal(policy.log_std.detach(), torch.zeros(6))  # std 1


# --- 4. actions reach the env and the reward function unclipped --------------------------------
class _Recorder:
    """Wraps an env's step to record the actions it receives."""

    def __init__(self, env):
        self.actions, self._step = [], env.step
        env.step = self

    def __call__(self, action):
        self.actions.append(np.array(action, copy=True))
        return self._step(action)


def _small(name: str, **overrides):
    cls, settings = algos.get(name)
    small = dict(
        samples_per_stage=500,
        n_inner=1,
        n_model=5,
        n_policy=2,
        imagined_rollouts=4,
        imagined_horizon=50,
        model_hidden=[32, 32],
        total_samples=2000,
    )
    return cls, dataclasses.replace(settings, **(small | overrides))


def test_sampled_actions_reach_env_step_and_the_dataset_unclipped():
    cls, settings = _small("slbo", init_log_std=1.0)  # std e: many samples beyond [-1, 1]
    algo = cls(get_task("halfcheetah"), settings, seed=0)
    recorder = _Recorder(algo.env)
    algo.learn(400)
    sent = np.array(recorder.actions)
    assert np.abs(sent).max() > 1.5
    stage = np.array(algo._stage["actions"])  # what the dataset will hold
    np.testing.assert_array_equal(stage, sent.astype(np.float32))
    # Evaluation acts the same way.
    assert np.abs(algo.act(np.zeros((200, 24), np.float32), deterministic=False)).max() > 1.5

    trpo = algos.get("trpo")[0](get_task("halfcheetah"), dataclasses.replace(algos.get("trpo")[1], init_log_std=1.0), 0)
    recorder = _Recorder(trpo.env)
    trpo.learn(300)
    assert np.abs(np.array(recorder.actions)).max() > 1.5


def test_imagined_rewards_see_unclipped_actions_and_the_model_sees_them_clipped():
    task = get_task("swimmer")  # its control cost squares the unclipped action
    (obs, act, nxt), _ = _real_data("swimmer", 1000)
    norm = RunningNormaliser(task.obs_dim)
    norm.update(obs)
    model = _trained_looking(DynamicsModel(norm, task.act_dim, (32,)))
    model.diff_normaliser.update(nxt - obs)
    policy = GaussianPolicy(norm, task.act_dim, init_log_std=1.0)
    batch = imagine(policy, model, FreshResets(task.make_env(), 0), task.reward_fn, None, 4, 50, np.random.default_rng(0))
    assert batch.actions.abs().max() > 1.5
    torch.testing.assert_close(batch.rewards, task.reward_fn(batch.obs, batch.actions, batch.next_obs))
    assert not torch.allclose(batch.rewards, task.reward_fn(batch.obs, batch.actions.clamp(-1, 1), batch.next_obs))
    with torch.no_grad():
        clipped = model(batch.obs, batch.actions.clamp(-1, 1))
    torch.testing.assert_close(batch.next_obs, clipped, atol=1e-4, rtol=1e-4)


# --- 5. OU noise never reset; imagined starts fresh from the reset distribution -----------------
def test_ou_noise_carries_over_an_episode_end():
    cls, settings = _small("slbo", ou_sigma=0.0)  # no random part: x_t = x_0 (1 - θ)^t
    algo = cls(get_task("point"), settings, seed=0)  # episodes of 50 steps
    algo.noise.x[:] = 1.0
    algo.learn(60)
    np.testing.assert_allclose(algo.noise.x, (1 - settings.ou_theta) ** 60, rtol=1e-5)


def test_imagined_restarts_are_fresh_distinct_draws_of_the_reset_distribution():
    task = get_task("hopper")  # terminates: imagined rollouts restart mid-batch
    cls, settings = _small("slbo")
    algo = cls(task, settings, seed=0)
    drawn = []
    draw = algo.resets.__call__
    algo.resets = lambda k: drawn.append(draw(k)) or drawn[-1]
    algo.learn(500)  # one stage: 2 TRPO updates of 4 rollouts, each restart a draw
    starts = np.concatenate(drawn)
    assert len(starts) > 8  # restarts happened beside the 8 first starts
    assert len(np.unique(starts, axis=0)) == len(starts)  # every start a new state
    # ... from the task's reset distribution: the same draws as resets of a fresh env seeded alike.
    reference = FreshResets(task.make_env(), seed=0)
    np.testing.assert_array_equal(starts, reference(len(starts)))
    # qpos = init + 0.01 N(0, 1), qvel = 0.1 N(0, 1): the reset distribution's spread (74 starts x 6
    # velocities: the sample std is 0.1 within 0.004; planted bug that fails it: qvel 0.05 or 0.15 N)
    qvel = starts[:, 6:12]
    assert qvel.std() == pytest.approx(0.1, abs=0.015)


def test_fresh_resets_resume_exactly():
    a = FreshResets(get_task("ant").make_env(), seed=3)
    a(300)
    b = FreshResets(get_task("ant").make_env(), seed=99)
    b.load_state_dict(a.state_dict())
    np.testing.assert_array_equal(a(600), b(600))


# --- 6. the limited entropy and its switch-off --------------------------------------------------
def test_entropy_bonus_stops_at_stage_50_whatever_the_budget():
    """Stage 3 here (entropy_off_stage=3) at budgets of 5 and 10 stages: a fraction of the budget
    would stop it after stage 2 or 5. Planted bugs that fail it: the fraction rule in the stage
    mode; a stage scaled to the budget (the paper's 50 of 100); stopping one stage late."""
    for budget in (500, 1000):
        cls, settings = _small("slbo", samples_per_stage=100, n_model=1, n_policy=1, entropy_off_stage=3, total_samples=budget)
        algo = cls(get_task("point"), settings, seed=0)
        algo.learn(500)
        coefs = [row["entropy_coef"] for row in algo.pop_diagnostics()]
        assert coefs == [0.005] * 3 + [0.0] * 2, (budget, coefs)
    cls, settings = _small(
        "slbo", samples_per_stage=100, n_model=1, n_policy=1, entropy_off="fraction", total_samples=400
    )  # half of 400: stages ending at 100, 200 keep it
    algo = cls(get_task("point"), settings, seed=0)
    algo.learn(400)
    assert [row["entropy_coef"] for row in algo.pop_diagnostics()] == [0.005] * 2 + [0.0] * 2


# --- 7. task physics as rllab's model files -----------------------------------------------------
# rllab's vendor/mujoco_models: torque limit (ctrlrange × gear) per actuator in model order,
# timestep, integrator, solver iterations, warm start, joint armature values, geom solimp values.
EULER, RK4 = mujoco.mjtIntegrator.mjINT_EULER, mujoco.mjtIntegrator.mjINT_RK4
RLLAB_MODELS = {
    "swimmer": ([50, 50], 0.001, EULER, 1000, False, {0.0}, {(0.9, 0.95, 0.001, 0.5, 2.0)}),
    "halfcheetah": ([120, 90, 60, 120, 60, 30], 0.01, EULER, 100, True, {0.0, 0.1}, {(0.0, 0.8, 0.01, 0.5, 2.0)}),
    "hopper": ([200, 200, 200], 0.02, RK4, 100, True, {0.0, 1.0}, {(0.8, 0.8, 0.01, 0.5, 2.0)}),
    "walker2d": ([150, 100, 100, 150, 100, 100], 0.005, EULER, 100, True, {0.0, 0.01}, {(0.9, 0.95, 0.001, 0.5, 2.0)}),
    "ant": ([150] * 8, 0.02, RK4, 100, True, {0.0, 1.0}, {(0.8, 0.8, 0.01, 0.5, 2.0)}),
    "humanoid": ([100] * 6 + [20] * 4, 0.01, RK4, 100, True, {0.0, 1.0}, {(0.9, 0.95, 0.001, 0.5, 2.0)}),
}


@pytest.mark.parametrize("name", list(RLLAB_MODELS))
def test_torque_limits_and_options_are_rllabs(name):
    torques, timestep, integrator, iterations, warmstart, armature, solimp = RLLAB_MODELS[name]
    model = get_task(name).make_env().unwrapped.model
    np.testing.assert_allclose(np.abs(model.actuator_ctrlrange * model.actuator_gear[:, :1]), [[t, t] for t in torques])
    assert bool(model.actuator_ctrllimited.all())  # MuJoCo clamps the control to ctrlrange
    assert model.opt.timestep == timestep and model.opt.integrator == integrator
    assert model.opt.iterations == iterations
    assert bool(model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_WARMSTART) == (not warmstart)
    assert set(np.round(model.dof_armature, 6).tolist()) == armature
    assert set(map(tuple, np.round(model.geom_solimp, 6).tolist())) == solimp


@pytest.mark.parametrize("name", list(RLLAB_MODELS))
def test_an_action_beyond_the_range_gives_the_torque_limit(name):
    env = get_task(name).make_env()
    env.reset(seed=0)
    env.step(np.full(env.action_space.shape, 3.0))
    inner = env.unwrapped
    torque = inner.data.actuator_force * inner.model.actuator_gear[:, 0]  # force in actuation units × gear
    np.testing.assert_allclose(torque, RLLAB_MODELS[name][0], rtol=1e-9)  # the control clamped to ctrlrange


def test_humanoid_is_rllabs_simple_humanoid():
    model = get_task("humanoid").make_env().unwrapped.model
    assert (model.nq, model.nv, model.nu) == (17, 16, 10)
    # rllab's inertials, plus the two feet from their spheres (radius 0.075, density 1000)
    feet = 2 * 1000 * 4 / 3 * math.pi * 0.075**3
    rllab_mass = 8.32208 + 7.88854 + 2 * (5.37761 + 3.10016 + 1.59406) + feet
    np.testing.assert_allclose(model.body_mass.sum(), rllab_mass, rtol=1e-9)
    hinges = model.jnt_type == mujoco.mjtJoint.mjJNT_HINGE
    assert hinges.sum() == 10
    np.testing.assert_array_equal(model.dof_damping[6:], 1.0)  # rllab's default; gymnasium's hips: 5
    np.testing.assert_allclose(model.jnt_stiffness[1:], [10, 20, 0, 10, 20, 0, 1, 1, 1, 1])
    np.testing.assert_allclose(model.jnt_range[3], [-1.3, -0.0349066])  # the right knee, in radians
    floor = model.geom("floor").id
    robot = np.arange(model.ngeom) != floor
    assert (model.geom_conaffinity[robot] == 0).all()  # no self-collisions, as in rllab
    np.testing.assert_allclose(model.geom_margin, 0.1)
    np.testing.assert_allclose(model.geom_friction, [[1.0, 0.5, 0.5]] * model.ngeom)
    assert model.ntendon == 0


@pytest.mark.heavy
def test_humanoid_stays_finite_under_extreme_actions():
    # gymnasium's full humanoid at rllab's dt 0.01 RK4 reached joint speeds of 100-10^7 rad/s under
    # this drive (2 of these 40 episodes; a learning run diverged so). 100 rad/s is far beyond
    # anything a limb can do (rllab's hopper calls |state| >= 100 unhealthy too).
    env = get_task("humanoid").make_env().unwrapped
    rng = np.random.default_rng(1)
    worst = 0.0
    for episode in range(40):
        env.reset(seed=1000 + episode)
        for t in range(500):  # on after falling: the lying body's contacts must stay stable too
            sign = np.sign(rng.standard_normal(10)) if episode % 2 else np.full(10, 1.0 if t % 2 else -1.0)
            obs = env.step(3.0 * sign)[0]
            worst = max(worst, float(np.abs(obs[17:33]).max()))
    assert np.isfinite(worst) and worst < 100.0
