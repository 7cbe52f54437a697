"""The SLBO paper's SAC: the SAC authors' first version (Haarnoja et al. 2018, "Soft Actor-Critic:
Off-Policy Maximum Entropy Deep RL with a Stochastic Actor", Algorithm 1 and Appendix D), with the
paper's one change: SLBO's 2 x 32 tanh policy.

A state-value network V (256-256 ReLU) and its polyak-averaged target V', twin Q networks
(256-256 ReLU, no target copies), and a *fixed* temperature written as a reward scale: alpha = 1
and the rewards multiplied by `reward_scale` (5 for Hopper, Walker2d, HalfCheetah and Ant, 20 for
Humanoid, as the SAC paper lists). Per gradient step, on a minibatch from the replay buffer:

    critic step (V and Qs, one Adam step on the sum of their independent losses):
        V loss  0.5 * E[(V(s) - v_target)^2],  v_target = min_i Q_i(s, a~) - alpha * log pi(a~|s),  a~ ~ pi(.|s)
        Q loss  0.5 * sum_i E[(Q_i(s, a) - q_target)^2],
                q_target = reward_scale * r + gamma * (1 - terminated) * V'(s')
    actor step (shared with `sac`): E[alpha * log pi(a~|s) - min_i Q_i(s, a~)] against the updated Qs
    V' <- (1 - tau) V' + tau V

A time-out at the horizon is not a terminal: its target bootstraps from V'(s').

The swimmer's scale, 25, is the SAC authors' code's for rllab's swimmer, the task we run
(haarnoja/sac, examples/variants.py, `swimmer-rllab`; the SAC paper lists none). Humanoid keeps the
paper's 20: the code's 10 is for rllab's full 21-DoF humanoid, not the simple one. A task outside
the table needs `reward_scale` set explicitly.

Deliberate differences from the SAC authors' code (haarnoja/sac):
- warm-up (`learning_starts`, `random_steps`): 5,000 uniform random steps, then one update per
  step, as for `sac`. Their code explores uniformly for 1,000 steps (10,000 on halfcheetah and ant)
  and starts updating once the buffer holds 1,000, during the uniform phase too
  (`learning_starts=1000 random_steps=10000`). Only the first evaluations see this.
- update order (`update_order`, critic-then-actor only): the SAC paper's Algorithm 1 (V and Q
  steps, then the policy step against the updated Qs). Their code runs the five training ops in
  one session call from the same parameters; for `sac` that order learned about half as fast
  early on (algos/sac.py), so ours is the stronger, paper-text baseline.
- the policy loss uses min(Q1, Q2), as the paper writes it; their code uses Q1 alone.
- no L2 regulariser (1e-3) on the policy's pre-tanh mean and log-std.
"""

from __future__ import annotations

import copy
import dataclasses

import torch
from torch import nn

from algos.base import AlgorithmError, Task, field
from algos.replay import Batch
from algos.sac import SAC, SACSettings, TwinQ

# The SAC paper's reward scales (Appendix D, Table 2); swimmer's is the SAC code's (module docstring).
REWARD_SCALE: dict[str, float] = {
    "hopper": 5.0,
    "walker2d": 5.0,
    "halfcheetah": 5.0,
    "ant": 5.0,
    "humanoid": 20.0,
    "swimmer": 25.0,
}


def value_target(min_q: torch.Tensor, logp: torch.Tensor, alpha: torch.Tensor | float) -> torch.Tensor:
    """V's regression target: the soft value min_i Q_i(s, a~) - alpha * log pi(a~|s)."""
    return min_q - alpha * logp


def q_target(
    reward: torch.Tensor, terminated: torch.Tensor, next_v: torch.Tensor, reward_scale: float, gamma: float
) -> torch.Tensor:
    """The Qs' target reward_scale * r + gamma * V'(s'); no bootstrap at a true terminal only."""
    return reward_scale * reward + gamma * (1.0 - terminated) * next_v


@dataclasses.dataclass
class SACv1Settings(SACSettings):
    tau: float = field(0.005, "polyak rate of the target value network (V' <- (1 - tau) V' + tau V)")
    autotune_alpha: bool = field(False, "the first SAC's temperature is fixed (True is refused: use sac)")
    init_alpha: float = field(1.0, "the fixed temperature; 1 with the reward scale as the SAC paper writes it")
    reward_scale: float | None = field(
        None,
        "rewards are multiplied by this in the Q target; None means the per-task table REWARD_SCALE "
        "(5: hopper, walker2d, halfcheetah, ant; 20: humanoid; 25: swimmer, the SAC code's)",
    )
    value_hidden: list[int] = field([256, 256], "hidden layer sizes of the value network V (and its target)")

    def validate(self) -> None:
        super().validate()
        if self.autotune_alpha:
            raise AlgorithmError("sac-v1 has a fixed temperature (reward_scale); automatic temperature is sac")
        if self.update_order != "critic-then-actor":
            raise AlgorithmError("sac-v1 runs update_order=critic-then-actor only")
        if self.reward_scale is not None and not self.reward_scale > 0:
            raise AlgorithmError(f"reward_scale must be positive, not {self.reward_scale}")


class SACv1(SAC):
    """sac-v1: the first SAC's value network and fixed temperature; the rest is `SAC`'s."""

    name = "sac-v1"
    Settings = SACv1Settings

    @classmethod
    def result_version(cls, task: str) -> int:
        """2 on swimmer, whose reward scale is the SAC code's 25 (version 1 used 50: CHANGELOG.md)."""
        return 2 if task == "swimmer" else 1

    def __init__(self, task: Task, settings: SACv1Settings, seed: int, device: str = "cpu") -> None:
        if settings.reward_scale is None and task.name not in REWARD_SCALE:
            raise AlgorithmError(
                f"sac-v1 has no reward scale for task {task.name!r} (the table has {', '.join(REWARD_SCALE)}); "
                "set one with --set sac-v1.reward_scale=..."
            )
        self.reward_scale = float(settings.reward_scale if settings.reward_scale is not None else REWARD_SCALE[task.name])
        super().__init__(task, settings, seed, device)

    def _build_critic(self) -> tuple[dict[str, nn.Module], dict[str, nn.Module]]:
        """Twin Qs and V (a one-member ensemble on the observation alone), and V's target copy."""
        obs_dim, act_dim = self.task.obs_dim, self.task.act_dim
        self.q = TwinQ(obs_dim, act_dim, self.settings.q_hidden).to(self.device)
        self.v = TwinQ(obs_dim, 0, self.settings.value_hidden, n=1).to(self.device)
        self.v_target = copy.deepcopy(self.v).requires_grad_(False)
        return {"q": self.q, "v": self.v}, {"v": self.v_target}

    def _critic_step(self, b: Batch, eps: torch.Tensor, alpha: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        s, n = self.settings, b.obs.shape[0]
        with torch.no_grad():
            # The actor step reuses eps[:n]: V's target and the policy loss see the same a~, as in
            # the authors' code (one policy sample per state per step).
            action, logp = self.policy.sample_with(b.obs, eps[:n])
            min_q = self.q(torch.cat([b.obs, action], dim=1)).min(0).values
            v_y = value_target(min_q, logp, alpha)
            q_y = q_target(b.reward, b.terminated, self.v_target(b.next_obs)[0], self.reward_scale, s.gamma)
        v_loss = 0.5 * (self.v(b.obs)[0] - v_y).pow(2).mean()
        q = self.q(b.obs_act)  # (2, B)
        q_loss = 0.5 * (q - q_y).pow(2).mean(1).sum()
        self.critic_optimizer.zero_grad(set_to_none=True)
        (q_loss + v_loss).backward()  # independent parameters: each loss moves its own network
        self.critic_optimizer.step()
        return q_loss.detach(), q.detach().mean()
