"""An example plugin algorithm: REINFORCE with a linear Gaussian policy, in one short file.

    PYTHONPATH=examples HARNESS_PLUGINS=reinforce harness run --algos reinforce --envs point --steps 20k

The harness owns the budget, evaluation, checkpoints and parallelism; this file owns learning:
`learn(n)` takes exactly n real steps, `act` gives normalised actions, and `state_dict` holds
everything needed to continue (plain tensors and numbers: checkpoints load with weights_only).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

import algos
from algos.base import Algorithm, Settings, field
from algos.env_state import get_env_state, set_env_state


@dataclasses.dataclass
class ReinforceSettings(Settings):
    lr: float = field(0.05, "Adam learning rate of the policy")
    episodes_per_update: int = field(10, "episodes averaged in one policy-gradient step")
    gamma: float = field(0.99, "discount of the returns-to-go")


class Reinforce(Algorithm):
    name = "reinforce"
    Settings = ReinforceSettings

    def __init__(self, task, settings, seed, device="cpu"):
        super().__init__(task, settings, seed, device)
        torch.manual_seed(seed)
        self.weights = torch.zeros(task.obs_dim + 1, task.act_dim, requires_grad=True)  # mean = [s, 1] @ W
        self.log_std = torch.full((task.act_dim,), -0.5, requires_grad=True)
        self.optimiser = torch.optim.Adam([self.weights, self.log_std], lr=settings.lr)
        self.collect_rng = np.random.default_rng([seed, 0])  # learning's exploration noise
        self.act_rng = np.random.default_rng([seed, 1])  # evaluation's: acting never moves learning
        self.env = task.make_env()
        self.obs = self.env.reset(seed=seed)[0]
        self.episode: list[tuple[np.ndarray, np.ndarray, float]] = []
        self.finished: list[list[tuple[np.ndarray, np.ndarray, float]]] = []

    def _mean(self, obs) -> torch.Tensor:
        obs = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        return torch.cat([obs, torch.ones(*obs.shape[:-1], 1)], -1) @ self.weights

    def _sample(self, obs, rng, deterministic=False):
        with torch.no_grad():
            mean = self._mean(obs).numpy()
        noise = 0 if deterministic else self.log_std.detach().exp().numpy() * rng.standard_normal(mean.shape)
        return np.clip(mean + noise, -1, 1).astype(np.float32)

    def act(self, obs, deterministic):
        return self._sample(obs, self.act_rng, deterministic)

    def learn(self, n_samples):
        for _ in range(n_samples):
            action = self._sample(self.obs, self.collect_rng)
            next_obs, reward, terminated, truncated, _ = self.env.step(action)
            self.episode.append((self.obs, action, float(reward)))
            self.samples += 1
            self.obs = next_obs
            if terminated or truncated:
                self.finished.append(self.episode)
                self.episode, self.obs = [], self.env.reset()[0]
                if len(self.finished) == self.settings.episodes_per_update:
                    self._update()

    def _update(self):
        obs, actions, returns = [], [], []
        for episode in self.finished:
            g, to_go = 0.0, []
            for _, _, r in reversed(episode):
                g = r + self.settings.gamma * g
                to_go.append(g)
            obs += [o for o, _, _ in episode]
            actions += [a for _, a, _ in episode]
            returns += to_go[::-1]
        returns = torch.tensor(returns, dtype=torch.float32)
        advantages = (returns - returns.mean()) / (returns.std() + 1e-8)
        z = (torch.as_tensor(np.array(actions)) - self._mean(np.array(obs))) / self.log_std.exp()
        log_prob = (-0.5 * z**2 - self.log_std).sum(-1)
        loss = -(log_prob * advantages).mean()
        self.optimiser.zero_grad()
        loss.backward()
        self.optimiser.step()
        self.log(loss=loss.item(), policy_std=self.log_std.exp().mean().item())
        self.finished = []

    def state_dict(self):
        pack = lambda eps: [[(torch.as_tensor(o), torch.as_tensor(a), r) for o, a, r in e] for e in eps]  # noqa: E731
        return {
            "samples": self.samples,
            "weights": self.weights.detach().clone(),
            "log_std": self.log_std.detach().clone(),
            "optimiser": self.optimiser.state_dict(),
            "collect_rng": self.collect_rng.bit_generator.state,
            "act_rng": self.act_rng.bit_generator.state,
            "env": get_env_state(self.env),
            "obs": torch.as_tensor(self.obs),
            "episode": pack([self.episode])[0],
            "finished": pack(self.finished),
        }

    def load_state_dict(self, state):
        unpack = lambda e: [(o.numpy(), a.numpy(), r) for o, a, r in e]  # noqa: E731
        self.samples = state["samples"]
        with torch.no_grad():
            self.weights.copy_(state["weights"])
            self.log_std.copy_(state["log_std"])
        self.optimiser.load_state_dict(state["optimiser"])
        self.collect_rng.bit_generator.state = state["collect_rng"]
        self.act_rng.bit_generator.state = state["act_rng"]
        set_env_state(self.env, state["env"])
        self.obs = state["obs"].numpy()
        self.episode, self.finished = unpack(state["episode"]), [unpack(e) for e in state["finished"]]


algos.register("reinforce", __name__, "Reinforce")
