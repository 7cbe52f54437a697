"""stable-baselines3's SAC on the harness's HalfCheetah, through gymnasium alone.

    python examples/sb3_halfcheetah.py                      # 5,000 steps: about a minute on one core
    python examples/sb3_halfcheetah.py --frame cheetah.png  # and a picture of the trained policy
    python examples/sb3_halfcheetah.py --steps 1000000      # the SLBO paper's budget (hours)

`gymnasium.make("harness.tasks:slbo/HalfCheetah-v0")` imports `harness.tasks`, which registers
every task (docs/tasks.md lists their ids); nothing else of the harness runs, and importing it sets
nothing in this process. The task is rllab's HalfCheetah with episodes of 500 steps; a few thousand
steps show the loop, not what SAC reaches. `--frame` renders with MuJoCo's offscreen renderer: on
a machine without a display, set MUJOCO_GL=egl (or osmesa), as for gymnasium's own MuJoCo tasks.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

TASK = "harness.tasks:slbo/HalfCheetah-v0"


def random_return(episodes: int, seed: int) -> float:
    """The mean return of uniformly random actions: what the trained policy is to beat."""
    env = gym.make(TASK)
    env.action_space.seed(seed)
    total = 0.0
    for i in range(episodes):
        env.reset(seed=seed + i)
        done = False
        while not done:
            _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
            total += float(reward)
            done = terminated or truncated
    return total / episodes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=5000, help="environment steps to train for")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episodes", type=int, default=3, help="evaluation episodes")
    parser.add_argument("--frame", help="write a PNG of the trained policy 100 steps into an episode")
    args = parser.parse_args()
    # SAC's networks are small: one thread is fastest on a CPU, several times faster than many
    # threads on a busy machine. A script owns its process, so it says so itself.
    torch.set_num_threads(1)

    model = SAC("MlpPolicy", gym.make(TASK), learning_starts=min(1000, args.steps // 2), seed=args.seed, verbose=0)
    model.learn(total_timesteps=args.steps)
    mean, std = evaluate_policy(model, Monitor(gym.make(TASK)), n_eval_episodes=args.episodes, deterministic=True)
    print(
        f"SAC after {args.steps} steps: return {mean:.1f} ± {std:.1f} (mean action, {args.episodes} episodes); "
        f"random actions: {random_return(args.episodes, args.seed):.1f}"
    )

    if args.frame:
        import imageio.v3 as iio  # a dependency of the harness (its videos)

        env = gym.make(TASK, render_mode="rgb_array")
        obs, _ = env.reset(seed=args.seed)
        for _ in range(100):
            obs, *_ = env.step(model.predict(obs, deterministic=True)[0])
        frame = env.render()
        iio.imwrite(args.frame, frame)
        print(f"{args.frame}: {frame.shape[1]}x{frame.shape[0]}, mean brightness {np.mean(frame):.0f}")
        env.close()


if __name__ == "__main__":
    main()
