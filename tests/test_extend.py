"""Continuing a finished run: with its checkpoint kept, the same grid at a larger budget extends
it instead of refusing it as a run of other settings, for algorithms whose learning does not
depend on the budget; the extension equals a run straight to the larger budget, and its files say
what it was extended from."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

import algos
from harness import checks
from harness.cli import main

BUILT_IN = ["random", "trpo", "sac", "sac-v1", "slbo", "slbo-mse", "mb-trpo"]


@pytest.mark.heavy
@pytest.mark.parametrize("algo", BUILT_IN)
def test_every_algorithm_extends_as_it_declares(algo):
    """Planted bugs that fail it: the extension starting over from the seed (its first rows
    recomputed); the kept checkpoint refused as another run's (planned as a conflict); the
    final checkpoint kept before the final evaluation (the continuation's acting RNG one draw
    behind a straight run's)."""
    assert checks.check_extension(algo, "point", 600 if algo in ("random", "trpo", "sac", "sac-v1") else 1100) is None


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
    """Planted bug that fails it: extension without --keep-checkpoint (no checkpoint: it would
    start over, so it must stay a conflict)."""
    base = ["run", "--algos", "trpo", "--envs", "point", "--preset", "tiny", "--executor", "serial", "--out", str(tmp_path)]
    assert CliRunner().invoke(main, [*base, "--keep-checkpoint"]).exit_code == 0
    r = CliRunner().invoke(main, [*base, "--steps", "2k", "--dry-run"])
    assert "extend (finished at 1,000, to 2,000)" in r.output, r.output
    r = CliRunner().invoke(main, [*base, "--steps", "2k"])
    assert r.exit_code == 0 and "extending the finished run of 1,000 samples" in r.output, r.output
    run_dir = tmp_path / "point/trpo@tiny/seed0"
    config = json.loads((run_dir / "config.json").read_text())
    assert config["spec"]["budget"] == 2000 and [e["budget"] for e in config["extended_from"]] == [1000]
    status = json.loads((run_dir / "status.json").read_text())
    assert status["state"] == "finished" and status["steps"] == 2000
    r = CliRunner().invoke(main, [*base, "--steps", "3k", "--dry-run"])  # no checkpoint kept this time
    assert "CONFLICT" in r.output, r.output
