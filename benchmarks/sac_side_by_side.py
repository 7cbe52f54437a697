"""Our SACs and stable-baselines3's SAC side by side: same task, seeds, budget and evaluation.

Every implementation learns on our rllab-style task (`harness.tasks.get_task(TASK).make_env()`,
horizon 500) and is evaluated at the same sample counts by the harness's own `evaluate`
(harness/running/runner.py: the same separately seeded episodes for everyone, once with sampled actions
and once with the mean action). Settings are the same for both: policy 2 x 32,
Q 2 x 256, batch 256, lr 3e-4, tau 0.005, gamma 0.99, 5,000 uniform random steps, 1M buffer, one
gradient step per env step, automatic temperature (target entropy -dim(A)) for `sac` and `sb3`.
`sac-v1` is the paper's SAC (fixed temperature as a reward scale, value network).

Implementations: any registered algorithm name of ours (`sac`, `sac-v1`), optionally with setting
overrides after `@` joined by `+` (`sac@policy_activation=relu+update_order=simultaneous`, for
ablations), and `sb3` (stable-baselines3's SAC; `pip install -e '.[bench]'`). No other
library's SAC is compared: the bench extra has stable-baselines3 only.

Each run is one spawned process with one torch thread; `--workers` of them run at a time. A
finished run leaves `runs/<task>_<impl>_seed<N>.csv` under `--out` and is skipped when the command
is repeated, so an interrupted comparison resumes. At the end all runs are concatenated into
`<out>/side_by_side.csv` (one tidy row per implementation, task, seed and evaluation) and a table
of mean +- std over seeds is printed.

    .venv/bin/python benchmarks/sac_side_by_side.py --impls sac,sac-v1,sb3 --tasks halfcheetah,walker2d \
        --seeds 0,1,2 --steps 50k --eval-at 25k,50k --workers 2 --out results/sac_side_by_side
"""

from __future__ import annotations

import argparse
import csv
import multiprocessing as mp
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

FIELDS = [
    "impl",
    "task",
    "seed",
    "steps",
    "return_mean",
    "return_std",
    "det_return_mean",
    "det_return_std",
    "episodes",
    "wall_time",
    "steps_per_s",
    "code_revision",
]


def parse_count(text: str) -> int:
    text = text.strip().lower()
    scale = {"k": 1_000, "m": 1_000_000}.get(text[-1], 1)
    return int(float(text[:-1] if scale > 1 else text) * scale)


class SB3Agent:
    """stable-baselines3's SAC behind our `learn(n)` / `act(obs, deterministic)` interface."""

    def __init__(self, task, seed: int) -> None:
        from stable_baselines3 import SAC as SB3SAC
        from torch import nn

        self.model = SB3SAC(
            "MlpPolicy",
            task.make_env(),
            learning_rate=3e-4,
            buffer_size=1_000_000,
            learning_starts=5000,
            batch_size=256,
            tau=0.005,
            gamma=0.99,
            train_freq=1,
            gradient_steps=1,
            ent_coef="auto",
            target_entropy="auto",
            # sb3's default activation (ReLU) for both networks, as a user would run it.
            policy_kwargs=dict(net_arch=dict(pi=[32, 32], qf=[256, 256]), activation_fn=nn.ReLU),
            seed=seed,
            device="cpu",
            verbose=0,
        )
        self.samples = 0

    def learn(self, n: int) -> None:
        # reset_num_timesteps=False continues the episode in progress (sb3 keeps its last obs).
        self.model.learn(n, reset_num_timesteps=False)
        self.samples += n

    def act(self, obs: np.ndarray, deterministic: bool) -> np.ndarray:
        return self.model.predict(obs, deterministic=deterministic)[0]


def build(impl: str, task, seed: int):
    if impl == "sb3":
        return SB3Agent(task, seed)
    import dataclasses

    import algos

    name, _, sets = impl.partition("@")
    cls, settings = algos.get(name)
    overrides = dict(kv.split("=", 1) for kv in sets.split("+") if kv)
    # Values arrive as text: convert by the default's type (the ablations set strings, numbers, bools).
    typed = {
        k: type(getattr(settings, k))(v) if not isinstance(getattr(settings, k), bool) else v == "True"
        for k, v in overrides.items()
    }
    return cls(task, dataclasses.replace(settings, **typed), seed)


def run_one(job: tuple[str, str, int, list[int], int, str, str]) -> str:
    """One (impl, task, seed) run to the last evaluation point; writes its rows when it finishes."""
    impl, task_name, seed, eval_at, episodes, out_path, revision = job
    import torch

    torch.set_num_threads(1)
    from harness.running.runner import evaluate
    from harness.tasks import get_task

    task = get_task(task_name)
    agent = build(impl, task, seed)
    rows, done, start = [], 0, time.time()
    for point in eval_at:
        agent.learn(point - done)
        done = point
        wall = time.time() - start
        stochastic = evaluate(agent, task, seed, episodes, deterministic=False)
        deterministic = evaluate(agent, task, seed, episodes, deterministic=True)
        rows.append(
            dict(
                impl=impl,
                task=task_name,
                seed=seed,
                steps=point,
                return_mean=stochastic.mean(),
                return_std=stochastic.std(),
                det_return_mean=deterministic.mean(),
                det_return_std=deterministic.std(),
                episodes=episodes,
                wall_time=round(wall, 1),
                steps_per_s=round(point / wall, 1),
                code_revision=revision,
            )
        )
        print(
            f"{impl:8s} {task_name:12s} seed {seed}  {point:>7d} samples  return {stochastic.mean():8.1f}  "
            f"(mean action {deterministic.mean():8.1f})  {wall:7.1f}s",
            flush=True,
        )
    tmp = out_path + ".tmp"
    with open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, FIELDS)
        writer.writeheader()
        writer.writerows(rows)
    os.replace(tmp, out_path)
    return out_path


def code_revision() -> str:
    root = Path(__file__).resolve().parent.parent
    rev = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    dirty = subprocess.run(
        ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True
    )
    return rev.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def summarise(out: Path) -> None:
    """Concatenate the per-run CSVs into side_by_side.csv and print mean +- std over seeds."""
    rows = []
    for path in sorted((out / "runs").glob("*.csv")):
        with open(path) as f:
            rows.extend(csv.DictReader(f))
    with open(out / "side_by_side.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, FIELDS)
        writer.writeheader()
        writer.writerows(rows)
    groups: dict[tuple[str, str, int], list[dict]] = {}
    for r in rows:
        groups.setdefault((r["task"], r["impl"], int(r["steps"])), []).append(r)
    print(f"\n{'task':12s} {'impl':8s} {'steps':>7s} {'seeds':>5s}  {'stochastic':>16s}  {'mean action':>16s}  steps/s")
    for (task, impl, steps), rs in sorted(groups.items()):
        sto = np.array([float(r["return_mean"]) for r in rs])
        det = np.array([float(r["det_return_mean"]) for r in rs])
        sps = np.mean([float(r["steps_per_s"]) for r in rs])
        print(
            f"{task:12s} {impl:8s} {steps:>7d} {len(rs):>5d}  {sto.mean():7.0f} +- {sto.std():5.0f}  "
            f"{det.mean():7.0f} +- {det.std():5.0f}  {sps:6.1f}   seeds {','.join(r['seed'] for r in rs)}"
        )
    print(f"\nwrote {out / 'side_by_side.csv'} ({len(rows)} rows)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--impls", default="sac,sb3", help="comma-separated: sac, sac-v1, sb3")
    parser.add_argument("--tasks", default="halfcheetah")
    parser.add_argument("--seeds", default="0,1,2", help="comma-separated seeds")
    parser.add_argument("--steps", default="50k", help="real-sample budget per run")
    parser.add_argument("--eval-at", default="25k,50k", help="sample counts at which to evaluate")
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default="results/sac_side_by_side")
    parser.add_argument("--summary-only", action="store_true", help="only concatenate and print")
    parser.add_argument(
        "--revision",
        help="code revision to record (default: git HEAD of this checkout; "
        "give it when running from an exported copy of an older commit)",
    )
    args = parser.parse_args()

    out = Path(args.out)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    if not args.summary_only:
        budget = parse_count(args.steps)
        eval_at = sorted({parse_count(x) for x in args.eval_at.split(",")} | {budget})
        if eval_at[0] <= 0 or eval_at[-1] > budget:
            sys.exit(f"--eval-at must lie in (0, {budget}]")
        revision = args.revision or code_revision()
        jobs = []
        for task in args.tasks.split(","):
            for seed in (int(s) for s in args.seeds.split(",")):
                for impl in args.impls.split(","):
                    path = out / "runs" / f"{task}_{impl}_seed{seed}.csv"
                    if path.exists():
                        print(f"skip {path} (finished)")
                        continue
                    jobs.append((impl, task, seed, eval_at, args.eval_episodes, str(path), revision))
        with mp.get_context("spawn").Pool(args.workers, maxtasksperchild=1) as pool:
            for path in pool.imap_unordered(run_one, jobs):
                print(f"finished {path}", flush=True)
    summarise(out)


if __name__ == "__main__":
    main()
