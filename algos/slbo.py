"""SLBO (Luo et al. 2019, Algorithm 2) and its two relatives, one algorithm with three settings.

Per stage: collect `samples_per_stage` real steps with the current policy + OU noise, add them to
the dataset, update the normalisers; then `n_inner` times: `n_model` Adam steps on the multi-step
model loss, then `n_policy` TRPO updates, each on fresh imagined samples.

    slbo      n_inner 20, n_model 100,  n_policy 40,  ℓ2-norm model loss
    slbo-mse  n_inner 20, n_model 100,  n_policy 40,  squared ℓ2 (MSE) model loss
    mb-trpo   n_inner 1,  n_model 2000, n_policy 200, ℓ2-norm model loss

The TRPO pieces (policy, value function, update) are the model-free TRPO's, fed imagined data.
Checkpoints: `state_dict` holds networks, optimisers, normalisers, the dataset, RNGs,
the fresh-reset sampler, the partial stage and the real env mid-episode, so a restored run continues exactly.
"""

from __future__ import annotations

import copy
import dataclasses
import time
from typing import Any

import numpy as np
import torch

from algos.base import Algorithm, AlgorithmError, Task, field
from algos.common.denormals import flush_denormals
from algos.common.normaliser import RunningNormaliser
from algos.common.policy import ActsWithGaussianPolicy, GaussianPolicy
from algos.common.trpo_step import TRPOSettings, trpo_update
from algos.common.value import ValueFunction, make_value_fitter
from algos.dataset import OUNoise, TransitionDataset
from algos.dynamics import DynamicsModel, ModelTrainer
from algos.env_state import get_env_state, set_env_state
from algos.imagination import FreshResets, check_fused_architecture, imagine, imagine_plain


@dataclasses.dataclass
class SLBOSettings(TRPOSettings):
    # The TRPO table (inherited) applies to the policy updates on imagined data.
    # Derived, not set: each TRPO update is on imagined_rollouts x imagined_horizon imagined samples.
    samples_per_update: int = dataclasses.field(
        default=4000, init=False, metadata={"help": "imagined samples per TRPO update: imagined_rollouts x imagined_horizon"}
    )
    entropy_coef: float = field(0.005, "entropy bonus coefficient (the paper: 0.005, 0 from stage 50 of 100)")
    entropy_kind: str = field("limited", "entropy bonus: the reference code's 'limited' entropy or the 'plain' Gaussian's")
    entropy_off: str = field(
        "stage",
        "when the entropy bonus stops: 'stage' (from stage entropy_off_stage on, whatever the budget: "
        "the reference) or 'fraction' (after entropy_off_fraction of total_samples)",
    )
    entropy_off_stage: int = field(50, "first stage without the entropy bonus (entropy_off='stage'; the reference: 50)")
    samples_per_stage: int = field(10_000, "real samples collected per stage")
    n_inner: int = field(20, "inner iterations per stage (model steps, then policy steps)")
    n_model: int = field(100, "Adam steps on the model loss per inner iteration")
    n_policy: int = field(40, "TRPO updates on imagined data per inner iteration")
    multi_step: int = field(2, "H of the multi-step model loss (windows of H consecutive transitions)")
    model_loss: str = field("l2", "model loss criterion: l2 (norm, SLBO), squared (MSE, SLBO-MSE) or l1")
    model_batch: int = field(256, "transitions per model Adam step (model_batch / H windows)")
    model_hidden: list[int] = field([500, 500], "dynamics model hidden sizes (ReLU)")
    model_lr: float = field(1e-3, "Adam learning rate of the model")
    model_weight_decay: float = field(1e-5, "L2 weight penalty of the model")
    model_grad_clip: float = field(2.0, "gradient-norm clip of the model")
    dataset_size: int = field(200_000, "real transitions kept (FIFO)")
    imagined_rollouts: int = field(8, "imagined rollouts per TRPO update")
    imagined_horizon: int = field(500, "steps per imagined rollout")
    ou_theta: float = field(0.15, "OU exploration noise mean reversion (collection only)")
    ou_sigma: float = field(0.3, "OU exploration noise scale (collection only)")

    def __post_init__(self) -> None:
        self.samples_per_update = self.imagined_rollouts * self.imagined_horizon

    def check_budget(self) -> None:
        if self.total_samples < self.samples_per_stage:
            raise AlgorithmError(
                f"a budget of {self.total_samples} real samples is less than one stage "
                f"(samples_per_stage {self.samples_per_stage}): the run would never learn"
            )

    def validate(self) -> None:
        super().validate()
        if self.imagined_rollouts < 1 or self.imagined_horizon < 1:
            raise AlgorithmError("imagined_rollouts and imagined_horizon must be >= 1")
        if any(h < 1 for h in self.model_hidden):
            raise AlgorithmError(f"model_hidden sizes must be >= 1, got {self.model_hidden}")
        if self.multi_step < 1 or self.model_batch < self.multi_step:
            raise AlgorithmError(f"multi_step must be >= 1 and <= model_batch, got {self.multi_step}")
        if self.model_loss not in ("l2", "squared", "l1"):
            raise AlgorithmError(f"model_loss must be l2, squared or l1, not {self.model_loss!r}")
        if self.entropy_off not in ("stage", "fraction"):
            raise AlgorithmError(f"entropy_off must be 'stage' or 'fraction', not {self.entropy_off!r}")
        if self.samples_per_stage < 1 or self.n_inner < 1 or self.n_model < 0 or self.n_policy < 0:
            raise AlgorithmError("samples_per_stage and n_inner must be >= 1, n_model and n_policy >= 0")


class SLBO(ActsWithGaussianPolicy, Algorithm):
    name = "slbo"
    Settings = SLBOSettings
    needs_reward_fn = True

    def __init__(self, task: Task, settings: SLBOSettings, seed: int, device: str = "cpu") -> None:
        super().__init__(task, settings, seed, device)
        s = settings
        if self.device.type != "cpu":
            raise AlgorithmError("SLBO runs on the CPU (batch-8 imagined steps are latency-bound)")
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.normaliser = RunningNormaliser(task.obs_dim)  # one state normaliser: policy, value, model
            self.policy = GaussianPolicy(self.normaliser, task.act_dim, tuple(s.policy_hidden), s.init_log_std)
            self.value_fn = ValueFunction(self.normaliser, tuple(s.value_hidden))
            self.model = DynamicsModel(self.normaliser, task.act_dim, tuple(s.model_hidden))
        self.value_fitter = make_value_fitter(self.value_fn, s.value_lr, s.kernels)
        self.model_trainer = ModelTrainer(self.model, s.model_lr, s.model_weight_decay, s.model_grad_clip, s.model_loss)  # type: ignore[arg-type]
        self.dataset = TransitionDataset(s.dataset_size, task.obs_dim, task.act_dim)
        self.resets = FreshResets(task.make_env(), seed)  # where imagined rollouts (re)start
        if s.kernels == "fast":
            check_fused_architecture(self.policy, self.model)
        self._imagine = imagine if s.kernels == "fast" else imagine_plain
        self.fit_generator = torch.Generator().manual_seed(seed)
        self.collect_rng = np.random.default_rng([seed, 0])
        self.act_rng = np.random.default_rng([seed, 1])
        self.model_rng = np.random.default_rng([seed, 2])
        self.imagine_rng = np.random.default_rng([seed, 3])
        self.noise = OUNoise(task.act_dim, self.collect_rng, s.ou_theta, s.ou_sigma)
        self.env = task.make_env()
        self.env.action_space.seed(seed)
        self._first_reset_seed: int | None = seed
        self._obs: np.ndarray | None = None
        self._actor = self.policy.actor(self.settings.kernels)
        self._stage: dict[str, list] = {k: [] for k in ("obs", "actions", "next_obs", "terminals", "timeouts")}
        self.stages_done = 0

    # --- learning -------------------------------------------------------------------------
    def learn(self, n_samples: int) -> None:
        env = self.env
        for _ in range(n_samples):
            stage = self._stage  # a new dict after every stage
            if self._obs is None:
                self._obs, _ = env.reset(seed=self._first_reset_seed)
                self._first_reset_seed = None
            # As the reference: the OU noise runs on across episodes and stages (never reset), and
            # the action goes to the env and the dataset unclipped (the env's affine map and
            # MuJoCo's ctrlrange bound the torque; the model clips its input).
            action = self._actor.sample(self._obs, self.collect_rng) + self.noise()
            next_obs, _, terminated, truncated, _ = env.step(action)
            stage["obs"].append(self._obs)
            stage["actions"].append(action)
            stage["next_obs"].append(next_obs)
            stage["terminals"].append(terminated)
            stage["timeouts"].append(truncated and not terminated)
            self.samples += 1
            self._obs = None if (terminated or truncated) else next_obs
            if len(stage["obs"]) == self.settings.samples_per_stage:
                self._run_stage()

    @classmethod
    def learns_regardless_of_budget(cls, settings) -> bool:
        """Unless the entropy bonus switches off at a fraction of the budget (the reference's
        switch is at a stage: `entropy_off = "stage"`)."""
        return settings.entropy_coef == 0 or settings.entropy_off == "stage"

    def entropy_coef(self) -> float:
        """The bonus of the stage about to learn (called at the stage's end of collection)."""
        s = self.settings
        if s.entropy_off == "stage":
            return s.entropy_coef if self.stages_done < s.entropy_off_stage else 0.0
        return s.entropy_coef if self.samples <= s.entropy_off_fraction * s.total_samples else 0.0

    def _run_stage(self) -> None:
        with flush_denormals():
            self._learn_stage()

    def _learn_stage(self) -> None:
        """Algorithm 2's stage after collection: add the data, then n_inner times fit the model
        and improve the policy on imagined data."""
        s = self.settings
        self._add_stage_data()
        diagnostics = _StageDiagnostics(self)
        entropy_coef = self.entropy_coef()
        for inner in range(s.n_inner):
            t0 = time.perf_counter()
            model_losses = self.fit_model(s.n_model)
            t1 = time.perf_counter()
            updates = self.improve_policy(s.n_policy, entropy_coef)
            diagnostics.log_inner(inner, model_losses, updates, entropy_coef, t1 - t0)
        self._actor = self.policy.actor(s.kernels)
        self.stages_done += 1

    def _add_stage_data(self) -> None:
        """The stage's real transitions into the dataset; the normalisers take in the new data."""
        new = {
            k: np.asarray(v, dtype=np.float32 if k in ("obs", "actions", "next_obs") else bool) for k, v in self._stage.items()
        }
        if self._obs is not None:  # the stage ends mid-episode; the dataset marks a cut there
            new["timeouts"][-1] = True
        self._stage = {k: [] for k in self._stage}
        self._real_terminal_rate = float(new["terminals"].mean())  # for the diagnostics row
        self.dataset.add(new["obs"], new["actions"], new["next_obs"], new["terminals"], new["timeouts"])
        self.normaliser.update(new["obs"])
        self.model.diff_normaliser.update(new["next_obs"] - new["obs"])

    def fit_model(self, n_steps: int) -> list[float]:
        """n_steps Adam steps on the multi-step model loss, each on model_batch / H windows of H."""
        H = self.settings.multi_step
        return [
            self.model_trainer.step(self.dataset.sample_windows(self.settings.model_batch // H, H, self.model_rng))
            for _ in range(n_steps)
        ]

    def improve_policy(self, n_updates: int, entropy_coef: float) -> list[dict[str, float]]:
        """n_updates TRPO updates, each on fresh imagined rollouts of the current model."""
        s = self.settings
        updates = []
        for _ in range(n_updates):
            t0 = time.perf_counter()
            batch = self._imagine(
                self.policy,
                self.model,
                self.resets,
                self.task.reward_fn,
                self.task.termination_fn,
                s.imagined_rollouts,
                s.imagined_horizon,
                self.imagine_rng,
            )
            t1 = time.perf_counter()
            update = trpo_update(self.policy, self.value_fn, self.value_fitter, batch, s, entropy_coef, self.fit_generator)
            updates.append(
                update
                | {
                    "imagined_return": batch.rewards.sum().item() / s.imagined_rollouts,
                    "imagined_terminals": batch.terminals.float().mean().item(),
                    "seconds_imagine": t1 - t0,
                    "seconds_update": time.perf_counter() - t1,
                }
            )
        return updates

    # --- acting ---------------------------------------------------------------------------
    # --- checkpoints ----------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return copy.deepcopy(
            {
                "samples": self.samples,
                "stages_done": self.stages_done,
                "normaliser": self.normaliser.state_dict(),
                "policy": self.policy.state_dict(),
                "value_fn": self.value_fn.state_dict(),
                "value_fitter": self.value_fitter.state_dict(),
                "model": self.model.state_dict(),
                "model_optimiser": self.model_trainer.optimiser.state_dict(),
                "dataset": self.dataset.state_dict(),
                "resets": self.resets.state_dict(),
                "stage": {k: torch.as_tensor(np.asarray(v)) for k, v in self._stage.items()},
                "obs": None if self._obs is None else torch.from_numpy(np.asarray(self._obs).copy()),
                "first_reset_seed": self._first_reset_seed,
                "fit_generator": self.fit_generator.get_state(),
                "noise": torch.from_numpy(self.noise.x.copy()),
                **{
                    name: getattr(self, name).bit_generator.state
                    for name in ("collect_rng", "act_rng", "model_rng", "imagine_rng")
                },
                "env": get_env_state(self.env),
            }
        )

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.samples, self.stages_done = int(state["samples"]), int(state["stages_done"])
        self.normaliser.load_state_dict(state["normaliser"])
        self.policy.load_state_dict(state["policy"])
        self.value_fn.load_state_dict(state["value_fn"])
        self.value_fitter.load_state_dict(state["value_fitter"])
        self.model.load_state_dict(state["model"])
        self.model_trainer.optimiser.load_state_dict(state["model_optimiser"])
        self.dataset.load_state_dict(state["dataset"])
        self.resets.load_state_dict(state["resets"])
        self._stage = {k: list(v.numpy()) for k, v in state["stage"].items()}
        self._first_reset_seed = state["first_reset_seed"]
        self.fit_generator.set_state(state["fit_generator"])
        self.noise.x[:] = state["noise"].numpy()
        for name in ("collect_rng", "act_rng", "model_rng", "imagine_rng"):
            getattr(self, name).bit_generator.state = state[name]
        set_env_state(self.env, state["env"])
        self._obs = None if state["obs"] is None else state["obs"].numpy()
        self._actor = self.policy.actor(self.settings.kernels)


class _StageDiagnostics:
    """One diagnostics row per inner iteration (kept apart from the learning): the model's loss on
    the training windows, on every 5th window of the newest stage's data (a forward over all
    10,000 windows after each inner iteration took ~3 s of a stage) and on that data before the
    model saw it; the policy updates' KL, entropy, acceptance, imagined return; how often imagined
    and real episodes end; seconds per phase."""

    def __init__(self, algo: SLBO) -> None:
        s = algo.settings
        self.algo = algo
        self.recent = tuple(x[::5] for x in algo.dataset.recent_windows(s.samples_per_stage, s.multi_step))
        self.unseen_loss = algo.model_trainer.loss(self.recent)  # the new data, before the model trains on it

    def log_inner(
        self, inner: int, model_losses: list[float], updates: list[dict[str, float]], entropy_coef: float, seconds_model: float
    ) -> None:
        algo = self.algo
        last = updates[-1] if updates else {}
        # None where there is nothing to average (no data; NaN would read as divergence)
        mean = lambda key: float(np.mean([u[key] for u in updates])) if updates else None  # noqa: E731
        t_value_fit = sum(u["seconds_value_fit"] for u in updates)
        algo.log(
            stage=algo.stages_done,
            inner=inner,
            model_loss_train=float(np.mean(model_losses)) if model_losses else None,
            model_loss_recent=algo.model_trainer.loss(self.recent),
            model_loss_unseen=self.unseen_loss,
            kl=mean("kl"),
            entropy=last.get("entropy"),
            policy_std=last.get("policy_std"),
            surrogate_improvement=mean("surrogate_improvement"),
            steps_accepted=mean("step_accepted"),
            value_loss=last.get("value_loss"),
            imagined_return=mean("imagined_return"),
            # fraction of steps that end an episode: imagined (termination function on the model's
            # predictions, or a non-finite one) against the stage's real data, which was collected
            # with OU noise on top of the sampled action (imagined rollouts have no OU noise), so a
            # noisier policy: the real rate runs higher than the imagined one for that reason alone
            imagined_terminals=mean("imagined_terminals"),
            real_terminals=getattr(algo, "_real_terminal_rate", None),
            entropy_coef=entropy_coef,
            seconds_model=seconds_model,
            seconds_imagine=sum(u["seconds_imagine"] for u in updates),
            # the policy steps: GAE, natural gradient, line search
            seconds_trpo=sum(u["seconds_update"] for u in updates) - t_value_fit,
            seconds_value_fit=t_value_fit,
        )
