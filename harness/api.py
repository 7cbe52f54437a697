"""The harness from Python (a notebook): run a grid, load its results as a pandas frame, load a
trained agent and act with it or evaluate it. The same code paths as the command line.

    from harness import api
    api.run(["trpo"], ["halfcheetah"], seeds=2, steps="100k", out="results/nb", dry_run=True)  # the plan
    api.run(["trpo"], ["halfcheetah"], seeds=2, steps="100k", out="results/nb")
    df = api.results("results/nb")                 # one tidy row per evaluation
    agent = api.load_agent("results/nb/halfcheetah/trpo/seed0")
    action = agent.act(obs)                        # the mean action; deterministic=False samples
    api.evaluate("results/nb", episodes=20)        # one tidy row per run
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from harness.record import agent as agent_file
from harness.record import results as results_layout
from harness.record.agent import Agent, AgentError  # noqa: F401 - part of the API

# One row per evaluated run (`evaluate`, `harness evaluate --out`): the run's identity, the
# protocol of this evaluation, its returns, and the run's own eval.csv value at the same step in
# the same mode with that evaluation's episode count (equal returns where the protocol is the same).
EVALUATE_COLUMNS = [
    "algo",
    "task",
    "seed",
    "variant",
    "steps",
    "mode",
    "eval_seed",
    "episodes",
    "return_mean",
    "return_std",
    "run_return_mean",
    "run_episodes",
    "same_protocol",
    "run_dir",
]


# A grid estimated above this many hours needs `yes=True`: a notebook cannot be asked, and a call
# that blocks it for long must be meant.
ASK_ABOVE_HOURS = 5 / 60

# The CLI's options as this door's arguments, for the one-line errors the request gives.
_ARGUMENTS = {
    "--algos": "algos",
    "--envs": "envs",
    "--seed-list": "seeds",
    "--seeds": "seeds",
    "--steps": "steps",
    "--eval-every": "eval_every",
    "--eval-episodes": "eval_episodes",
    "--set": "settings",
    "--preset": "preset",
    "--device": "device",
    "--threads": "threads",
    "--workers": "workers",
    "--executor": "executor",
    "--stall-timeout": "stall_timeout",
    "--tensorboard": "tensorboard",
    "--wandb": "wandb",
    "--keep-checkpoint": "keep_checkpoint",
    "--address": "address",
    "--dashboard": "dashboard",
    "--force": "force=True",
    "--out": "out",
    "--yes": "yes=True",
}


def _in_api_words(message: str) -> str:
    """A request's one-line error with the CLI's option names as run()'s arguments."""
    import re

    return re.sub(r"--[a-z][a-z-]*", lambda m: _ARGUMENTS.get(m.group(0), m.group(0)), message)


def run(
    algos: str | Iterable[str],
    envs: str | Iterable[str] | None = None,
    seeds: int | Iterable[int] = 1,
    steps: int | str | None = None,
    out: str | Path = "results",
    settings: dict[str, dict[str, Any]] | None = None,
    preset: str | None = None,
    eval_every: int | str | None = None,
    eval_episodes: int | None = None,
    workers: int | None = None,
    executor: str = "process",
    force: bool = False,
    tensorboard: bool = False,
    keep_checkpoint: bool = True,
    device: str = "cpu",
    wandb: bool = False,
    threads: int = 1,
    dry_run: bool = False,
    yes: bool = False,
    echo: Callable[[str], None] = print,
):
    """Run a grid as `harness run` does, with its defaults (the paper's five tasks, 1M samples, an
    evaluation every 10k samples of 10 episodes, one worker per CPU), its checks and its
    admission (`Plan.admission`); `settings` as {"slbo": {"multi_step": [1, 2]}} (a list sweeps);
    None takes the preset's value, else the default. Returns the executor's Outcome; with
    `dry_run`, the Plan (its lines through `echo`). Raises GridError (one line, naming these
    arguments) where the CLI refuses: bad input, finished runs of other settings without `force`;
    and a grid estimated above ASK_ABOVE_HOURS without `yes`, which the CLI would ask about."""
    from harness.record import outputs
    from harness.running import executor as grid_executor
    from harness.running import plan
    from harness.running.grid import GridError

    try:
        request = _request(algos, envs, seeds, steps, eval_every, eval_episodes, settings, preset, device, threads, echo)
        how = _execution(workers, executor, force, tensorboard, keep_checkpoint, wandb)
        if not isinstance(out, (str, Path)):
            raise GridError(f"out={out!r} must be a directory path, e.g. out='results'")
        grid = plan.Plan.of(request.specs(), outputs.writable_dir(str(out), "--out"))
        admission = grid.admission(how, yes or dry_run, ask_above_hours=ASK_ABOVE_HOURS)
        if admission.cost:
            echo(admission.cost)
        if dry_run:
            for line in admission.dry_run:
                echo(line)
            return grid
        if admission.refusal:
            raise GridError(admission.refusal)
        if admission.ask:
            raise GridError(admission.not_started("pass yes=True to start it"))
    except (GridError, outputs.OutputError) as e:
        raise GridError(_in_api_words(str(e))) from None
    return grid_executor.execute(grid, how, echo)


def _request(algos, envs, seeds, steps, eval_every, eval_episodes, settings, preset, device, threads, echo):
    """run()'s request, as harness.running.plan.Request.make takes it: a seed count or a list of seeds."""
    from harness.running import plan
    from harness.running.grid import GridError

    if seeds is None or isinstance(seeds, (bool, float)):
        raise GridError(f"seeds={seeds!r} must be a seed count N (seeds 0..N-1) or a list of seeds, e.g. [0, 3, 7]")
    count = seeds if isinstance(seeds, (int, str)) else None
    try:
        listed = None if count is not None else list(seeds)
    except TypeError:
        raise GridError(f"seeds={seeds!r} must be a seed count N (seeds 0..N-1) or a list of seeds, e.g. [0, 3, 7]") from None
    if listed is not None and (not listed or any(isinstance(v, bool) or not isinstance(v, int) for v in listed)):
        raise GridError(f"seeds={seeds!r} must list non-negative integers, e.g. [0, 3, 7]")
    request = plan.Request.make(
        algos,
        envs,
        count,
        listed,
        steps,
        eval_every,
        eval_episodes,
        settings=settings,
        preset=preset,
        device=device,
        threads=threads,
    )
    for note in request.notes:
        echo(f"note: {note}")
    return request


def _execution(workers, executor, force, tensorboard, keep_checkpoint, wandb=False):
    """run()'s execution options, checked as the CLI checks them (GridError, one line)."""
    from harness.running import executor as grid_executor
    from harness.running import plan
    from harness.running.grid import GridError

    workers = plan.machine_cores() if workers is None else workers
    how = grid_executor.Execution(
        workers, executor, force=force, tensorboard=tensorboard, keep_checkpoint=keep_checkpoint, wandb=wandb
    )
    if how.problem():
        raise GridError(how.problem())
    return how


def results(*dirs: str | Path, on_skip: Callable[[str], None] | None = None):
    """Every evaluation row below `dirs` as one tidy pandas frame (as `harness collect`): identity
    columns (algo, task, seed, variant), steps, wall_time, return_mean/std, det_return_mean/std,
    episodes, and the run's label and directory. `on_skip` hears each run left out, and why."""
    from harness.reading import analysis
    from harness.record import identity

    return analysis.load_evals([str(d) for d in dirs], on_skip, identity.judge)


def load_agent(run_dir: str | Path) -> Agent:
    """The trained agent of a finished run (its directory, or its agent.pt), ready to act."""
    return agent_file.load(run_dir)


def agent_paths(paths: Iterable[str | Path], on_skip: Callable[[str], None] | None = None) -> list[Path]:
    """The agent files of `paths`: each an agent.pt, a run directory, or a directory of runs (every
    finished run below it). Runs without an agent are named to `on_skip`; a path that does not
    exist raises AgentError."""
    found: list[Path] = []
    for p in map(Path, paths):
        if p.is_file() or (p / agent_file.AGENT).is_file():
            found.append(agent_file.agent_path(p))
            continue
        if not p.is_dir():
            raise AgentError(f"{p} does not exist")
        runs = results_layout.find_runs(p)
        if not runs:
            raise AgentError(f"no runs found in {p} (a run directory holds {results_layout.CONFIG})")
        for run_dir in runs:
            if (run_dir / agent_file.AGENT).is_file():
                found.append(run_dir / agent_file.AGENT)
            elif on_skip:
                on_skip(f"left out {run_dir}: no {agent_file.AGENT} (not finished, or finished before runs kept their agents)")
    return list(dict.fromkeys(found))


def _run_value(agent_path: Path, steps: int, deterministic: bool) -> tuple[float, float]:
    """The run's eval.csv (return, episodes) at `steps` in this mode; NaN where there is none."""
    csv = agent_path.parent / results_layout.EVAL_CSV
    if not csv.is_file():
        return float("nan"), float("nan")
    column = "det_return_mean" if deterministic else "return_mean"
    try:
        rows = [r for r in results_layout.read_csv(csv) if int(float(r["steps"])) == steps]
        return (float(rows[-1][column]), float(rows[-1]["episodes"])) if rows else (float("nan"), float("nan"))
    except (KeyError, ValueError, OSError):
        return float("nan"), float("nan")


def check_agent_of_its_run(loaded: Agent) -> None:
    """Raise AgentError where the agent file lies in a run directory whose run it is not (another
    algorithm, task, seed or result hash, e.g. copied there): its returns must not be compared
    with that run's eval.csv."""
    import json

    config_path = loaded.path.parent / results_layout.CONFIG
    if not config_path.is_file():
        return  # an agent file on its own: nothing to compare it with
    try:
        config = json.loads(results_layout.read_bytes(config_path).decode("utf-8"))
        spec, recorded = config["spec"], config["hash"]
    except (OSError, ValueError, KeyError, TypeError):
        raise AgentError(
            f"{loaded.path}: its run's {results_layout.CONFIG} is unusable; refusing to compare the agent with that run"
        ) from None
    info = loaded.info
    mine = (info["algo"], info["task"], info["seed"], info["result_hash"])
    theirs = (spec.get("algo"), spec.get("task"), spec.get("seed"), recorded)
    if mine != theirs:
        raise AgentError(
            f"{loaded.path} is the agent of {mine[0]} on {mine[1]}, seed {mine[2]} (result hash "
            f"{mine[3]}), but lies in the run of {theirs[0]} on {theirs[1]}, seed {theirs[2]} "
            f"(result hash {theirs[3]}); refusing to compare it with that run's eval.csv"
        )


def evaluation_row(loaded: Agent, returns: np.ndarray, episodes: int, seed: int, deterministic: bool) -> dict[str, Any]:
    info = loaded.info
    run_return, run_episodes = _run_value(loaded.path, loaded.steps, deterministic)
    return {
        "algo": info["algo"],
        "task": info["task"],
        "seed": info["seed"],
        "variant": info["variant"],
        "steps": loaded.steps,
        "mode": "deterministic" if deterministic else "stochastic",
        "eval_seed": seed,
        "episodes": episodes,
        "return_mean": float(np.mean(returns)),
        "return_std": float(np.std(returns)),
        "run_return_mean": run_return,
        "run_episodes": run_episodes,
        "same_protocol": episodes == info["eval_episodes"] and seed == info["seed"],
        "run_dir": results_layout.shown(loaded.path.parent),
    }


def evaluate(
    *paths: str | Path,
    episodes: int | None = None,
    seed: int | None = None,
    deterministic: bool = False,
    on_skip: Callable[[str], None] | None = None,
    each: Callable[[dict[str, Any]], None] | None = None,
):
    """Evaluate the saved agents of `paths` (run directories, directories of runs, agent files)
    through the harness's evaluation: `episodes` (default: each run's own count; the paper's is
    20) from the start states of `seed` (default: each run's), sampled actions or the mean
    action. Returns a pandas frame, one row per run (EVALUATE_COLUMNS); `each` hears each row as it
    is made."""
    import pandas as pd

    rows = []
    for path in agent_paths(paths, on_skip):
        loaded = agent_file.load(path)
        check_agent_of_its_run(loaded)
        n = loaded.info["eval_episodes"] if episodes is None else episodes
        s = loaded.info["seed"] if seed is None else seed
        row = evaluation_row(loaded, loaded.evaluate(n, s, deterministic), n, s, deterministic)
        rows.append(row)
        if each:
            each(row)
    return pd.DataFrame(rows, columns=EVALUATE_COLUMNS)


def record_video(
    run_dir: str | Path,
    path: str | Path,
    seed: int | None = None,
    deterministic: bool = True,
    width: int = 320,
    height: int = 240,
) -> dict[str, Any]:
    """Film one episode of a run's agent into `path` (.mp4): {"return", "frames", "fps", "gl"}.
    Raises harness.reading.video.NoGL where no OpenGL platform works for MuJoCo's offscreen renderer."""
    from harness.reading import video

    return video.record(agent_file.agent_path(run_dir), path, seed, deterministic, width, height)
