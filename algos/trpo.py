"""Model-free TRPO (Schulman et al. 2015) with the SLBO paper's settings: every 4000 real samples,
one TRPO update (GAE, natural-gradient step under a KL trust region, value fit).

The batch is the reference's (its MF mode: 8 envs x 500 steps, all reset before every update):
`n_envs` columns of samples_per_update / n_envs steps, each from a fresh reset. An episode that
ends inside a column is followed by a new one; a column's last step is a time-out (bootstrapped)
and its unfinished episode does not go on, so no episode spans two updates. With one env, the columns
run one after the other; the policy does not change within a batch, so the data are those of the
reference's lockstep envs. `batch_layout = "continuous"` (the code's version 1) runs one env
without interruption instead: an episode may span updates, its cut bootstrapped like a time-out.
On tasks that never terminate early (swimmer, halfcheetah) a 500-step episode fills a column, so
the two layouts give the same batches and the same results.

Actions are sampled from the Gaussian policy and go to the env and into the batch unclipped, as in
the reference (the env's affine map and MuJoCo's ctrlrange clamp bound the torque; the
log-probabilities of the sampled actions are what the surrogate uses).

By default the state normaliser is updated from every batch, before the update that uses it.
The reference's MF mode updates it once per 20 updates (80k samples), from 10k extra OU-noised
real steps per stage that it uses for nothing else and that its 8M does not count:
`normaliser_update = "stage"` does that (a separate env whose episodes run on across stages, OU
noise never reset), and counts those steps as samples, so a budget of 9M holds the reference's 8M
of TRPO batches.

Checkpoints: `state_dict` holds the networks, the value fitter's Adam moments, the normaliser,
every RNG (collection noise, acting noise, value-fit shuffling), the partial batch and the real
env mid-episode (simulator state, elapsed steps, reset RNG), so a restored run continues exactly
as the uninterrupted one.
"""

from __future__ import annotations

import copy
import dataclasses
import time
from typing import Any

import numpy as np
import torch

from algos.base import Algorithm, AlgorithmError, Task, field
from algos.common.normaliser import RunningNormaliser
from algos.common.policy import ActsWithGaussianPolicy, GaussianPolicy
from algos.common.trpo_step import TransitionBatch, TRPOSettings, trpo_update
from algos.common.value import ValueFunction, make_value_fitter
from algos.dataset import OUNoise
from algos.env_state import get_env_state, set_env_state

BATCH_LAYOUTS = ("columns", "continuous")
NORMALISER_UPDATES = ("batch", "stage")
# Tasks on which the two layouts make the same batches: no early termination, and episodes (500
# steps; the toy point's 50) that fill the columns exactly.
_NEVER_TERMINATE = ("swimmer", "halfcheetah", "point")


@dataclasses.dataclass
class ModelFreeTRPOSettings(TRPOSettings):
    batch_layout: str = field(
        "columns",
        "columns: n_envs columns from fresh resets per batch, as the reference; "
        "continuous: one env runs on across updates (the code's version 1)",
    )
    n_envs: int = field(8, "columns per batch with batch_layout=columns (the reference: 8 envs x 500 steps)")
    normaliser_update: str = field(
        "batch",
        "batch: the state normaliser learns from every batch before its update; stage: the reference's "
        "MF mode, from stage_collect OU-noised real steps (counted as samples) before every stage_updates updates",
    )
    stage_updates: int = field(20, "TRPO updates per stage with normaliser_update=stage (the reference: 20)")
    stage_collect: int = field(
        10_000, "OU-noised real steps per stage that only update the normaliser (normaliser_update=stage; the reference: 10,000)"
    )
    ou_theta: float = field(0.15, "OU noise mean reversion of the stage collection (normaliser_update=stage)")
    ou_sigma: float = field(0.3, "OU noise scale of the stage collection (normaliser_update=stage)")

    def validate(self) -> None:
        super().validate()
        if self.batch_layout not in BATCH_LAYOUTS:
            raise AlgorithmError(f"batch_layout must be one of {BATCH_LAYOUTS}, not {self.batch_layout!r}")
        if self.batch_layout == "columns" and (self.n_envs < 1 or self.samples_per_update % self.n_envs):
            raise AlgorithmError(
                f"n_envs ({self.n_envs}) must be >= 1 and divide samples_per_update "
                f"({self.samples_per_update}): a batch is n_envs columns of equal length"
            )
        if self.normaliser_update not in NORMALISER_UPDATES:
            raise AlgorithmError(f"normaliser_update must be one of {NORMALISER_UPDATES}, not {self.normaliser_update!r}")
        if self.normaliser_update == "stage" and (self.stage_updates < 1 or self.stage_collect < 1):
            raise AlgorithmError("normaliser_update=stage needs stage_updates >= 1 and stage_collect >= 1")


class TRPO(ActsWithGaussianPolicy, Algorithm):
    name = "trpo"
    Settings = ModelFreeTRPOSettings

    @classmethod
    def result_version(cls, task: str) -> int:
        """2: the reference's batch columns; the same results as 1 on tasks that never terminate early."""
        return 1 if task in _NEVER_TERMINATE else 2

    def __init__(self, task: Task, settings: ModelFreeTRPOSettings, seed: int, device: str = "cpu") -> None:
        super().__init__(task, settings, seed, device)
        if self.device.type != "cpu":
            raise AlgorithmError("TRPO runs on the CPU (its networks are latency-bound, not FLOP-bound)")

        # --- seeding: the networks' init, and one stream per purpose so acting or evaluating
        # never moves the stream that collects the learning data.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.normaliser = RunningNormaliser(task.obs_dim)
            self.policy = GaussianPolicy(self.normaliser, task.act_dim, tuple(settings.policy_hidden), settings.init_log_std)
            self.value_fn = ValueFunction(self.normaliser, tuple(settings.value_hidden))
        self.value_fitter = make_value_fitter(self.value_fn, settings.value_lr, settings.kernels)
        self.fit_generator = torch.Generator().manual_seed(seed)
        self.collect_rng = np.random.default_rng([seed, 0])
        self.act_rng = np.random.default_rng([seed, 1])
        self.env = task.make_env()
        self.env.action_space.seed(seed)
        self._first_reset_seed: int | None = seed
        self._obs: np.ndarray | None = None  # None: the next step starts a new episode
        self._actor = self.policy.actor(self.settings.kernels)

        # --- the partial batch, preallocated
        k, o, a = settings.samples_per_update, task.obs_dim, task.act_dim
        self._buf = {
            "obs": np.zeros((k, o), np.float32),
            "actions": np.zeros((k, a), np.float32),
            "rewards": np.zeros(k, np.float32),
            "next_obs": np.zeros((k, o), np.float32),
            "terminals": np.zeros(k, bool),
            "timeouts": np.zeros(k, bool),
        }
        self._n = 0
        # steps left in the current column (batch_layout=columns); 0: the next step starts one
        self._column_left = 0
        self._episode_return = 0.0
        self._episode_length = 0
        self._finished_returns: list[float] = []  # episodes completed since the last update
        self._finished_lengths: list[int] = []

        # --- normaliser_update=stage: the reference's separate collection runner (its own env,
        # episodes running on across stages) with OU noise that is never reset
        self._stage_collect_left = 0  # collection steps left in this stage
        self._stage_updates_left = 0  # updates left in this stage; both 0: a stage starts
        self._stage_obs: list[np.ndarray] = []
        if settings.normaliser_update == "stage":
            self.noise_rng = np.random.default_rng([seed, 2])
            self.noise = OUNoise(task.act_dim, self.noise_rng, settings.ou_theta, settings.ou_sigma)
            self.stage_env = task.make_env()
            self._stage_first_reset_seed: int | None = seed + 1
            self._stage_env_obs: np.ndarray | None = None

    # --- learning -------------------------------------------------------------------------
    def learn(self, n_samples: int) -> None:
        buf, env, k = self._buf, self.env, self.settings.samples_per_update
        obs_b, act_b, rew_b, next_b = buf["obs"], buf["actions"], buf["rewards"], buf["next_obs"]
        term_b, tout_b = buf["terminals"], buf["timeouts"]
        columns = self.settings.batch_layout == "columns"
        column = k // self.settings.n_envs if columns else 0
        stages = self.settings.normaliser_update == "stage"
        for _ in range(n_samples):
            if stages and self._stage_updates_left == 0:
                self._stage_collect_step()
                continue
            if columns and self._column_left == 0:  # a column starts from a fresh reset
                self._column_left = column
                self._obs = None
            if self._obs is None:
                self._obs, _ = env.reset(seed=self._first_reset_seed)
                self._first_reset_seed = None
            action = self._actor.sample(self._obs, self.collect_rng)
            next_obs, reward, terminated, truncated, _ = env.step(action)
            if columns:
                self._column_left -= 1
            # the column's end cuts its episode: bootstrapped like a time-out, not a finished episode
            cut = columns and self._column_left == 0 and not (terminated or truncated)
            i = self._n
            obs_b[i], act_b[i], rew_b[i], next_b[i] = self._obs, action, reward, next_obs
            term_b[i], tout_b[i] = terminated, (truncated or cut) and not terminated
            self._n += 1
            self.samples += 1
            self._episode_return += float(reward)
            self._episode_length += 1
            if terminated or truncated:
                self._finished_returns.append(self._episode_return)
                self._finished_lengths.append(self._episode_length)
            if terminated or truncated or cut:
                self._episode_return, self._episode_length = 0.0, 0
                self._obs = None
            else:
                self._obs = next_obs
            if self._n == k:
                self._update()

    def _stage_collect_step(self) -> None:
        """normaliser_update=stage: one OU-noised real step of the stage's collection; at its end
        the normaliser learns from the collected states and the stage's updates begin."""
        s = self.settings
        if self._stage_collect_left == 0:
            self._stage_collect_left = s.stage_collect
        if self._stage_env_obs is None:
            self._stage_env_obs, _ = self.stage_env.reset(seed=self._stage_first_reset_seed)
            self._stage_first_reset_seed = None
        action = self._actor.sample(self._stage_env_obs, self.noise_rng) + self.noise()
        next_obs, _, terminated, truncated, _ = self.stage_env.step(action)
        self._stage_obs.append(self._stage_env_obs)
        self._stage_env_obs = None if (terminated or truncated) else next_obs
        self.samples += 1
        self._stage_collect_left -= 1
        if self._stage_collect_left == 0:
            self.normaliser.update(np.stack(self._stage_obs))
            self._stage_obs = []
            self._stage_updates_left = s.stage_updates

    @classmethod
    def learns_regardless_of_budget(cls, settings) -> bool:
        """Unless its entropy bonus (0 by default) switches off at a fraction of the budget."""
        return settings.entropy_coef == 0

    def entropy_coef(self) -> float:
        """The entropy bonus, switched off after `entropy_off_fraction` of the budget."""
        s = self.settings
        return s.entropy_coef if self.samples < s.entropy_off_fraction * s.total_samples else 0.0

    def _update(self) -> None:
        start = time.perf_counter()
        batch = TransitionBatch(**{key: torch.from_numpy(v[: self._n]) for key, v in self._buf.items()})
        if self.settings.normaliser_update == "batch":
            self.normaliser.update(batch.obs)  # real data only, before the update that uses it
        else:
            self._stage_updates_left -= 1
        diagnostics = trpo_update(
            self.policy, self.value_fn, self.value_fitter, batch, self.settings, self.entropy_coef(), self.fit_generator
        )
        self._n = 0
        self._actor = self.policy.actor(self.settings.kernels)
        returns = self._finished_returns
        self.log(
            **diagnostics,
            # None: no episode ended in this batch (no data; NaN would read as divergence)
            episode_return=float(np.mean(returns)) if returns else None,
            episode_length=float(np.mean(self._finished_lengths)) if returns else None,
            episodes=len(returns),
            update_seconds=time.perf_counter() - start,
        )
        self._finished_returns, self._finished_lengths = [], []

    # --- acting ---------------------------------------------------------------------------
    # --- checkpoints ----------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        state = {
            "samples": self.samples,
            "normaliser": self.normaliser.state_dict(),
            "policy": self.policy.state_dict(),
            "value_fn": self.value_fn.state_dict(),
            "value_fitter": self.value_fitter.state_dict(),
            "fit_generator": self.fit_generator.get_state(),
            "collect_rng": self.collect_rng.bit_generator.state,
            "act_rng": self.act_rng.bit_generator.state,
            "env": get_env_state(self.env),
            "obs": None if self._obs is None else torch.from_numpy(np.asarray(self._obs).copy()),
            "episode_return": self._episode_return,
            "episode_length": self._episode_length,
            "first_reset_seed": self._first_reset_seed,
            "column_left": self._column_left,
            "stage_collect_left": self._stage_collect_left,
            "stage_updates_left": self._stage_updates_left,
            "stage_obs": torch.from_numpy(np.stack(self._stage_obs) if self._stage_obs else np.zeros((0, self.task.obs_dim))),
            "partial_batch": {key: torch.from_numpy(v[: self._n]) for key, v in self._buf.items()},
            "finished_returns": list(self._finished_returns),
            "finished_lengths": list(self._finished_lengths),
        }
        if self.settings.normaliser_update == "stage":
            state["stage_collection"] = {
                "noise_rng": self.noise_rng.bit_generator.state,
                "noise": torch.from_numpy(self.noise.x.copy()),
                "env": get_env_state(self.stage_env),
                "first_reset_seed": self._stage_first_reset_seed,
                "obs": None if self._stage_env_obs is None else torch.from_numpy(np.asarray(self._stage_env_obs).copy()),
            }
        return copy.deepcopy(state)  # no aliasing with live parameters or buffers

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.samples = int(state["samples"])
        self.normaliser.load_state_dict(state["normaliser"])
        self.policy.load_state_dict(state["policy"])
        self.value_fn.load_state_dict(state["value_fn"])
        self.value_fitter.load_state_dict(state["value_fitter"])
        self.fit_generator.set_state(state["fit_generator"])
        self.collect_rng.bit_generator.state = state["collect_rng"]
        self.act_rng.bit_generator.state = state["act_rng"]
        set_env_state(self.env, state["env"])
        self._first_reset_seed = state["first_reset_seed"]
        partial = state["partial_batch"]
        self._n = int(partial["obs"].shape[0])
        self._column_left = int(state["column_left"])
        for key, value in partial.items():
            self._buf[key][: self._n] = value.numpy()
        self._obs = None if state["obs"] is None else state["obs"].numpy()
        self._episode_return, self._episode_length = float(state["episode_return"]), int(state["episode_length"])
        self._finished_returns = list(state["finished_returns"])
        self._finished_lengths = list(state["finished_lengths"])
        self._stage_collect_left = int(state["stage_collect_left"])
        self._stage_updates_left = int(state["stage_updates_left"])
        self._stage_obs = list(state["stage_obs"].numpy())
        if self.settings.normaliser_update == "stage":
            c = state["stage_collection"]
            self.noise_rng.bit_generator.state = c["noise_rng"]
            self.noise.x[:] = c["noise"].numpy()
            set_env_state(self.stage_env, c["env"])
            self._stage_first_reset_seed = c["first_reset_seed"]
            self._stage_env_obs = None if c["obs"] is None else c["obs"].numpy()
        self._actor = self.policy.actor(self.settings.kernels)
