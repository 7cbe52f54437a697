"""A run's agent: the acting part of its final policy, kept in `agent.pt` when the run finishes.

The file is small (the policy network, its normaliser and acting RNG, not the learning state) and
holds only what `torch.load(weights_only=True)` accepts: loading one runs no code from it. It names
the algorithm by its registry name and holds the run's full resolved settings, so a fresh process
rebuilds the algorithm from (task, settings, seed), restores the acting part through the interface
(`Algorithm.load_agent_state`) and acts. A plugin's agent loads where its module is in
$HARNESS_PLUGINS, as for running it.

The agent is the policy as the run's final evaluation found it, acting RNG included: evaluated
with the run's protocol (its seed and episode count) it gives that evaluation's returns again.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from algos.common.errors import first_line
from harness.record import results

AGENT = "agent.pt"
FORMAT = 1
# What the file holds besides `state` (the algorithm's `agent_state()`).
KEYS = {
    "format": int,
    "harness_version": str,
    "algo": str,
    "task": str,
    "task_version": int,
    "seed": int,
    "variant": str,
    "steps": int,
    "settings": dict,
    "eval_episodes": int,
    "result_hash": str,
    "state": dict,
}


class AgentError(ValueError):
    """An agent file that cannot be used here (missing, damaged, or of an unknown algorithm)."""


def save(run_dir: Path, spec, settings, state: dict[str, Any], steps: int) -> Path:
    """Write the agent of the run `spec` (a RunSpec), trained on `steps` samples, atomically as
    RUN_DIR/agent.pt."""
    import torch

    import harness
    from harness.tasks import get_task

    data = {
        "format": FORMAT,
        "harness_version": harness.__version__,
        "algo": spec.algo,
        "task": spec.task,
        "task_version": get_task(spec.task).version,
        "seed": spec.seed,
        "variant": spec.short_variant,
        "steps": int(steps),
        "settings": dataclasses.asdict(settings),
        "eval_episodes": spec.eval_episodes,
        "result_hash": spec.result_hash(),
        "state": state,
    }
    path = Path(run_dir) / AGENT
    with results.atomic_file(path, "wb") as f:
        torch.save(data, f)
    return path


def _settings(cls, saved: dict[str, Any], algo: str):
    """The algorithm's settings from the saved values: lists back to tuples where the field's
    default is one; a field that today's algorithm lacks is an error, a new one keeps its default."""
    defaults = cls.Settings()
    fields = {f.name: f for f in dataclasses.fields(defaults)}
    unknown = sorted(set(saved) - set(fields))
    if unknown:
        raise AgentError(f"the agent's {algo} settings {', '.join(unknown)} are unknown to this version of {algo}")
    values = {
        k: tuple(v) if isinstance(getattr(defaults, k), tuple) and isinstance(v, list) else v
        for k, v in saved.items()
        if fields[k].init
    }  # init=False fields are derived from the others
    return dataclasses.replace(defaults, **values)


@dataclasses.dataclass
class Agent:
    """A trained agent, loaded from its run: `act` as the run's algorithm acts; `evaluate` through
    the harness's evaluation (each call starts from the saved acting RNG, so it repeats itself)."""

    algorithm: Any  # the algos.base.Algorithm, with its acting part restored
    task: Any  # the task it was trained on (harness.tasks)
    info: dict[str, Any]  # the file's fields other than the state: algo, task, seed, variant, steps, settings, ...
    path: Path
    _state: dict[str, Any] = dataclasses.field(repr=False, default_factory=dict)

    @property
    def steps(self) -> int:
        """Real environment samples it was trained on."""
        return self.info["steps"]

    def act(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
        """Normalised action(s) in [-1, 1] for one observation or a batch; the mean action by default."""
        return self.algorithm.act(np.asarray(obs, dtype=np.float32), deterministic=deterministic)

    def reset(self) -> None:
        """Back to the saved acting RNG (as the run's final evaluation found it)."""
        self.algorithm.load_agent_state(self._state)

    def evaluate(self, episodes: int | None = None, seed: int | None = None, deterministic: bool = False) -> np.ndarray:
        """Returns of `episodes` episodes (default: the run's count) from the start states of `seed`
        (default: the run's), with sampled actions or the mean action; the run's own protocol by
        default, so the result equals its final eval.csv row."""
        from harness.record.evaluation import evaluate

        self.reset()
        return evaluate(
            self.algorithm,
            self.task,
            self.info["seed"] if seed is None else seed,
            self.info["eval_episodes"] if episodes is None else episodes,
            deterministic,
        )


def agent_path(where: str | Path) -> Path:
    """The agent file of a run directory (or the file itself)."""
    where = Path(where)
    return where / AGENT if where.is_dir() else where


def read(where: str | Path) -> dict[str, Any]:
    """The agent file's contents, checked (weights_only: no code in it runs)."""
    import torch

    path = agent_path(where)
    if not path.is_file():
        raise AgentError(
            f"{path} does not exist (a run keeps its agent when it finishes; unfinished runs, "
            "and runs finished before runs kept agents, have none)"
        )
    try:
        data = torch.load(path, weights_only=True, map_location="cpu")
    except Exception as e:  # noqa: BLE001 - damaged, or holding objects that weights_only refuses
        first = first_line(e)
        raise AgentError(f"{path} cannot be loaded with weights_only=True ({type(e).__name__}: {first})") from None
    if not isinstance(data, dict):
        raise AgentError(f"{path} holds a {type(data).__name__}, not an agent")
    for key, kind in KEYS.items():
        if not isinstance(data.get(key), kind) or isinstance(data.get(key), bool):
            raise AgentError(f"{path} is not an agent file: its {key!r} is {type(data.get(key)).__name__}")
    if data["format"] > FORMAT:
        raise AgentError(
            f"{path} has agent format {data['format']}; this harness reads up to {FORMAT} "
            f"(it was written by harness {data['harness_version']})"
        )
    return data


def load(where: str | Path) -> Agent:
    """The agent of a finished run (its directory, or the agent.pt file), ready to act."""
    import algos
    from harness.tasks import get_task

    path = agent_path(where)
    data = read(path)
    if data["algo"] not in algos.names():
        raise AgentError(f"{path}: algorithm {data['algo']!r} is not registered here (a plugin's module goes in HARNESS_PLUGINS)")
    try:
        task = get_task(data["task"])
    except KeyError:
        raise AgentError(f"{path}: task {data['task']!r} is not registered here") from None
    cls, _ = algos.get(data["algo"])
    settings = _settings(cls, data["settings"], data["algo"])
    algorithm = cls(task, settings, seed=data["seed"], device="cpu")
    try:
        algorithm.load_agent_state(data["state"])
    except Exception as e:  # noqa: BLE001 - e.g. network sizes that do not match the settings
        first = first_line(e)
        raise AgentError(f"{path}: {data['algo']} could not restore it ({type(e).__name__}: {first})") from None
    info = {k: v for k, v in data.items() if k != "state"}
    return Agent(algorithm, task, info, path, data["state"])
