"""A finished run keeps its agent (agent.pt): loadable with weights_only=True, acting in a fresh
process as the run's final policy acted, for every registered algorithm (plugins included, through
the interface's default); --keep-checkpoint keeps the whole final checkpoint; the Python API."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import algos
from harness import api
from harness.record import agent as agent_file
from harness.record import results
from harness.running import executor
from harness.running.grid import build_grid

# heavy (`make test-fast` skips them): tiny trained agents of every algorithm, loaded in fresh processes.
pytestmark = pytest.mark.heavy

BUDGET = 500  # one update of every algorithm under the tiny preset (SLBO: one stage of 500)
# The plugins that fail on purpose run here without failing.
EXTRA = {name: {"fail_at": [10**9]} for name in ("failing", "hanging", "exiting", "dying")}


def _grid(out: Path, names: list[str], **options) -> list:
    overrides = {a: {**{k: [v] for k, v in algos.preset(a, "tiny").items()}, **EXTRA.get(a, {})} for a in names}
    specs = build_grid(names, ["point"], [0], BUDGET, overrides, BUDGET, 3, preset="tiny")
    outcome = executor.run_grid(specs, out, backend="serial", echo=lambda _: None, **options)
    assert outcome.failed == []
    return specs


@pytest.fixture(scope="module")
def every_algorithm(tmp_path_factory):
    out = tmp_path_factory.mktemp("agents")
    return out, _grid(out, algos.names(), keep_checkpoint=False)


FRESH = r"""
import json, sys, torch
import algos
from harness.record import agent, results
out = {}
for run in sys.argv[1:]:
    raw = torch.load(run + "/agent.pt", weights_only=True)  # raises on anything that is not plain data
    a = agent.load(run)
    last = results.read_csv(__import__("pathlib").Path(run) / "eval.csv")[-1]
    action = a.act(torch.zeros(a.task.obs_dim).numpy())
    out[run] = {"stochastic": float(a.evaluate().mean()), "deterministic": float(a.evaluate(deterministic=True).mean()),
                "run_stochastic": float(last["return_mean"]), "run_deterministic": float(last["det_return_mean"]),
                "steps": a.steps, "action_shape": list(action.shape), "algo": raw["algo"],
                "deterministic_act": type(a.algorithm).deterministic_act}
print(json.dumps(out))
"""


def test_every_algorithm_agent_loads_weights_only_and_acts_in_a_fresh_process(every_algorithm):
    """Catches: a finished run without agent.pt (deleted with the checkpoint, or never written); an
    agent_state holding what weights_only refuses; an agent restored without its normaliser, its
    policy or its acting RNG (its returns then differ from the run's final evaluation); a plugin
    algorithm (reinforce, failing: no agent methods of their own) without a working default."""
    out, specs = every_algorithm
    runs = [str(out / s.run_name) for s in specs]
    assert {s.algo for s in specs} >= {"trpo", "sac", "sac-v1", "slbo", "slbo-mse", "mb-trpo", "random", "reinforce"}
    proc = subprocess.run([sys.executable, "-c", FRESH, *runs], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    found = json.loads(proc.stdout.strip().splitlines()[-1])
    for spec, run in zip(specs, runs):
        got = found[run]
        assert got["algo"] == spec.algo and got["steps"] == BUDGET
        assert got["action_shape"] == [2]  # point: 2-D actions
        # The agent is the policy as the final evaluation found it: the same protocol gives the same returns.
        assert got["stochastic"] == pytest.approx(got["run_stochastic"], rel=1e-9, abs=1e-9), spec.algo
        if got["deterministic_act"]:  # a random-by-design policy draws its "mean" action too
            assert got["deterministic"] == pytest.approx(got["run_deterministic"], rel=1e-9, abs=1e-9), spec.algo
        assert not (out / spec.run_name / results.CHECKPOINT).exists()  # dropped, as asked


def test_agent_is_the_acting_part_only(every_algorithm):
    """Catches: SAC's agent carrying its replay buffer and critics, SLBO's its model and dataset
    (the agent is meant to be small to keep and share)."""
    out, specs = every_algorithm
    for spec in specs:
        if spec.algo in ("sac", "sac-v1", "slbo", "trpo"):
            state = torch.load(out / spec.run_name / agent_file.AGENT, weights_only=True)["state"]
            assert not {"buffer", "q", "critic_optimizer", "model", "dataset", "value_fn"} & set(state), spec.algo


def test_the_final_checkpoint_is_kept_by_default_through_the_process_pool(tmp_path):
    """Catches: keep_checkpoint not passed from run_grid through the pool to the run, or the final
    checkpoint not written (the last one a run writes is one evaluation before the end)."""
    names = ["trpo"]
    overrides = {"trpo": {k: [v] for k, v in algos.preset("trpo", "tiny").items()}}
    specs = build_grid(names, ["point"], [0], 1000, overrides, 500, 2, preset="tiny")
    assert executor.run_grid(specs, tmp_path, workers=1, echo=lambda _: None).failed == []
    run = tmp_path / specs[0].run_name
    ckpt = torch.load(run / results.CHECKPOINT, weights_only=True)
    assert ckpt["hash"] == specs[0].result_hash() and ckpt["algo"]["samples"] == 1000
    cls, settings = specs[0].settings()
    cls(agent_file.load(run).task, settings, seed=0).load_state_dict(ckpt["algo"])  # continues from it
    assert (run / agent_file.AGENT).is_file()
    assert results.read_status(run)["state"] == "finished"


def test_an_agent_file_with_code_in_it_is_refused(tmp_path, every_algorithm):
    """Catches: loading an agent with weights_only=False (a shared file could run code)."""
    out, specs = every_algorithm
    data = torch.load(out / specs[0].run_name / agent_file.AGENT, weights_only=True)
    data["state"] = {"x": Path("/")}  # an object: weights_only refuses it
    torch.save(data, tmp_path / "agent.pt")
    with pytest.raises(agent_file.AgentError, match="weights_only=True"):
        agent_file.load(tmp_path)
    with pytest.raises(agent_file.AgentError, match="does not exist"):
        agent_file.load(tmp_path / "nowhere")


def test_python_api_runs_a_grid_loads_results_and_an_agent(tmp_path):
    """Catches: api.run not running the grid it names (settings, preset), api.results not the tidy
    frame of its eval.csv rows, api.load_agent not acting in the task's action shape."""
    outcome = api.run(
        "trpo",
        "point",
        seeds=2,
        steps=500,
        out=tmp_path,
        preset="tiny",
        eval_every=250,
        eval_episodes=2,
        executor="serial",
        settings={"trpo": {"max_kl": 0.02}},
        echo=lambda _: None,
    )
    assert outcome.ran == 2 and outcome.failed == []
    df = api.results(tmp_path)
    assert len(df) == 2 * 3 and set(df["seed"]) == {0, 1} and set(df["steps"]) == {0, 250, 500}
    run = tmp_path / "point" / "trpo@tiny,max_kl=0.02" / "seed1"
    loaded = api.load_agent(run)
    assert loaded.algorithm.settings.max_kl == 0.02
    assert loaded.act(torch.zeros(3, 2).numpy()).shape == (3, 2)
    rows = api.evaluate(tmp_path)
    assert list(rows.columns) == api.EVALUATE_COLUMNS and len(rows) == 2
    assert (rows["return_mean"] == rows["run_return_mean"]).all() and rows["same_protocol"].all()
