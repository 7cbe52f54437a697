"""Continuing a finished run: with its checkpoint kept, the same grid at a larger budget extends
it instead of refusing it as a run of other settings, for algorithms whose learning does not
depend on the budget; the extension equals a run straight to the larger budget, and its files say
what it was extended from."""

from __future__ import annotations

import json
import random

import pytest
from click.testing import CliRunner

import algos
from harness.cli import main
from harness.running import checks

BUILT_IN = ["random", "trpo", "sac", "sac-v1", "slbo", "slbo-mse", "mb-trpo"]


@pytest.mark.heavy
@pytest.mark.parametrize("algo", BUILT_IN)
def test_every_algorithm_extends_as_it_declares(algo):
    """Planted bugs that fail it: the extension starting over from the seed (its first rows
    recomputed); the kept checkpoint refused as another run's (planned as a conflict); the
    final checkpoint kept before the final evaluation (the continuation's acting RNG one draw
    behind a straight run's)."""
    budget = 600 if algo in ("random", "trpo", "sac", "sac-v1") else 1100  # off the grid: the property test below
    assert checks.check_extension(algo, "point", budget, 2 * budget, budget // 2) is None


def test_an_algorithm_that_learns_by_its_budget_is_not_extended(tmp_path):
    """SLBO with the entropy bonus switched off at a fraction of the budget learns otherwise at 2N:
    a finished run of N is a run of other settings, refused as today."""
    cls, settings = algos.get("slbo")
    assert cls.learns_regardless_of_budget(settings)  # the reference's switch is at a stage
    import dataclasses

    assert not cls.learns_regardless_of_budget(dataclasses.replace(settings, entropy_off="fraction"))
    args = [
        "run",
        "--algos",
        "trpo",
        "--envs",
        "point",
        "--preset",
        "tiny",
        "--set",
        "trpo.entropy_coef=0.01",
        "--executor",
        "serial",
        "--out",
        str(tmp_path),
        "--keep-checkpoint",
    ]
    assert CliRunner().invoke(main, args).exit_code == 0
    r = CliRunner().invoke(main, [*args, "--steps", "2k", "--dry-run"])
    assert "CONFLICT (finished with other settings)" in r.output, r.output


def test_a_run_is_extended_through_the_cli_and_says_from_what(tmp_path):
    """A finished run keeps its checkpoint by default and grows by the same command with a larger
    --steps; one made with --drop-checkpoint cannot, and its conflict says what to do. Planted
    bug that fails it: extension without the kept checkpoint (it would start over, so it must stay
    a conflict)."""
    base = ["run", "--algos", "trpo", "--envs", "point", "--preset", "tiny", "--executor", "serial", "--out", str(tmp_path)]
    assert CliRunner().invoke(main, base).exit_code == 0
    r = CliRunner().invoke(main, [*base, "--steps", "2k", "--dry-run"])
    assert "extend (finished at 1,000, to 2,000)" in r.output, r.output
    r = CliRunner().invoke(main, [*base, "--steps", "2k"])
    assert r.exit_code == 0 and "extending the finished run of 1,000 samples" in r.output, r.output
    run_dir = tmp_path / "point/trpo@tiny/seed0"
    config = json.loads((run_dir / "config.json").read_text())
    assert config["spec"]["budget"] == 2000 and [e["budget"] for e in config["extended_from"]] == [1000]
    status = json.loads((run_dir / "status.json").read_text())
    assert status["state"] == "finished" and status["steps"] == 2000
    r = CliRunner().invoke(main, [*base, "--steps", "3k", "--drop-checkpoint"])  # grown again, keeping no checkpoint
    assert r.exit_code == 0 and not (run_dir / "checkpoint.pt").exists(), r.output
    r = CliRunner().invoke(main, [*base, "--steps", "4k", "--dry-run"])
    assert "CONFLICT" in r.output and "without its whole checkpoint" in r.output, r.output


def _triples(seed: int, n: int, least: int) -> list[tuple[int, int, int]]:
    """Random (first budget, second budget, interval) triples, half with the first budget on the
    evaluation grid (those must extend to exactly a straight run) and half off it (refused); the
    first budget at least `least` (a model-based run needs one stage)."""
    rng = random.Random(seed)
    out = []
    for i in range(n):
        every = rng.randrange(200, 700)
        first = every * (-(-least // every) + rng.randrange(0, 3)) + (0 if i % 2 == 0 else rng.randrange(1, every))
        out.append((first, first + rng.randrange(1, 3 * every), every))
    return out


@pytest.mark.heavy
@pytest.mark.parametrize("algo", BUILT_IN)
@pytest.mark.parametrize("case", range(2))
def test_an_extended_run_is_a_straight_run_for_any_budgets_and_interval(algo, case):
    """The property, over random (first budget, second budget, interval) triples for every
    algorithm that declares it learns regardless of its budget: a finished run extended to the
    second budget has the eval.csv of a run straight to it in every column but wall time, or, off
    the evaluation grid, the plan refuses to extend it and says why. Planted bug that fails it:
    extending a run whose budget is off the grid (the old rule): its evaluation at that budget is
    one a straight run never makes, and everything after it differs."""
    tiny = algos.preset(algo, "tiny")
    least = max(tiny.get("samples_per_stage", 1), tiny.get("samples_per_update", 1))
    first, second, every = _triples(sum(map(ord, algo)), 2, least)[case]
    assert checks.check_extension(algo, "point", first, second, every) is None, (first, second, every)


def test_the_plan_refuses_to_grow_a_run_off_its_evaluation_grid_and_says_why(tmp_path):
    """The example of a run finished at 2,500 samples evaluating every 1k, asked to reach 4k: a
    conflict that names the reason, no extension. Planted bug that fails it: the on-grid check
    dropped from `growth.growth`."""
    base = ["run", "--algos", "trpo", "--envs", "point", "--preset", "tiny", "--executor", "serial", "--out", str(tmp_path)]
    assert CliRunner().invoke(main, [*base, "--steps", "2500", "--eval-every", "1k"]).exit_code == 0
    r = CliRunner().invoke(main, [*base, "--steps", "4k", "--eval-every", "1k", "--dry-run"])
    assert "CONFLICT" in r.output and "is not a multiple of its evaluation interval 1,000" in r.output, r.output
    r = CliRunner().invoke(main, [*base, "--steps", "4k", "--eval-every", "1k"])
    assert r.exit_code == 2 and "cannot grow" in r.output, r.output


def test_a_run_changed_since_the_plan_is_rechecked_under_its_lock_and_said(tmp_path):
    """The worker decides again with the plan's own function: a run another process finished
    after the plan is skipped, with a note that the answer changed. Planted bug that fails it:
    the worker acting on the stale entry (the finished run run again)."""
    from harness.running import plan, runner
    from harness.running.grid import build_grid

    (spec,) = build_grid(["random"], ["point"], [0], 1000, {}, 500, 2)
    stale = plan.decide(spec, tmp_path)
    assert stale.action is plan.Action.RUN
    assert runner.execute_run(stale.to_dict(), in_worker=False)["state"] == "finished"
    eval_csv = (tmp_path / spec.run_name / "eval.csv").read_bytes()
    summary = runner.execute_run(stale.to_dict(), in_worker=False)
    assert summary["state"] == "finished" and summary.get("already"), summary
    assert any("the plan said run, but under the run's lock its directory says skip" in n for n in summary["notes"])
    assert (tmp_path / spec.run_name / "eval.csv").read_bytes() == eval_csv


def test_prune_drops_what_finished_runs_keep_and_nothing_an_unfinished_run_resumes_from(tmp_path):
    """The grid's end names what its finished runs keep and the command that drops it; `harness
    prune` drops the whole checkpoints of finished runs only (agent.pt stays). Planted bugs that
    fail it: an interrupted run's checkpoint pruned (it could no longer resume); --dry-run
    dropping anything."""
    import shutil

    base = ["run", "--algos", "trpo", "--envs", "point", "--preset", "tiny", "--executor", "serial", "--out", str(tmp_path)]
    r = CliRunner().invoke(main, base)
    assert r.exit_code == 0 and "1 finished run(s) keep their whole checkpoint (" in r.output, r.output
    assert f"`harness prune {tmp_path}` drops them" in r.output, r.output
    finished = tmp_path / "point/trpo@tiny/seed0"
    unfinished = tmp_path / "point/trpo@tiny/seed1"
    shutil.copytree(finished, unfinished)
    status = json.loads((unfinished / "status.json").read_text())
    (unfinished / "status.json").write_text(json.dumps({**status, "state": "interrupted"}))
    r = CliRunner().invoke(main, ["prune", str(tmp_path), "--dry-run"])
    assert r.exit_code == 0 and "would drop point/" in r.output.replace(str(tmp_path) + "/", ""), r.output
    assert (finished / "checkpoint.pt").exists()
    r = CliRunner().invoke(main, ["prune", str(tmp_path)])
    assert r.exit_code == 0 and "1 checkpoint(s) of finished runs" in r.output, r.output
    assert not (finished / "checkpoint.pt").exists() and (finished / "agent.pt").exists()
    assert (unfinished / "checkpoint.pt").exists()
    r = CliRunner().invoke(main, [*base, "--steps", "2k", "--dry-run"])
    assert "CONFLICT" in r.output and "without its whole checkpoint" in r.output, r.output
