"""One request, one plan: `harness run`, `harness figure` and `harness.api.run` decide a grid the
same way (the same specs, the same plan, the same files), the preset and the user's values are
merged in one place, and each run's state is read once and given one action."""

from __future__ import annotations

import json

import pandas as pd
import pytest
import tiny
from click.testing import CliRunner
from test_analysis import write_run

from harness import api
from harness.cli import main
from harness.record import figures, results
from harness.record.identity import RunSpec
from harness.running import plan
from harness.running.grid import GridError


def invoke(*args: str):
    return CliRunner().invoke(main, list(args))


GRID = ["--algos", "random,trpo", "--envs", "point", "--seeds", "2", "--preset", "tiny"]


def _files(root):
    """{run name/file: content} of every run's eval.csv (but its wall times) and its config.json's
    spec and hash."""
    found = {}
    for run_dir in results.find_runs(root):
        name = str(run_dir.relative_to(root))
        found[f"{name}/eval.csv"] = pd.read_csv(run_dir / "eval.csv").drop(columns="wall_time").to_csv()
        config = json.loads((run_dir / "config.json").read_text())
        found[f"{name}/spec"] = (config["spec"], config["hash"])
    return found


@pytest.mark.heavy
def test_three_doors_give_the_same_specs_plan_and_files(tmp_path, monkeypatch):
    """Planted bugs that fail it: api.run merging the preset's budget after its own default (its
    runs are 100,000 samples); the figure door building its specs without the preset's evaluation
    protocol (another hash, another eval.csv)."""
    # the dry runs: the same plan, line for line
    said = []
    cli = invoke("run", *GRID, "--out", str(tmp_path / "cli"), "--dry-run")
    assert cli.exit_code == 0, cli.output
    grid = api.run("random,trpo", "point", seeds=2, preset="tiny", out=tmp_path / "cli", dry_run=True, echo=said.append)
    assert isinstance(grid, plan.Plan)
    assert said == cli.output.splitlines()
    # the runs: the same files through each door
    r = invoke("run", *GRID, "--out", str(tmp_path / "cli"), "--executor", "serial")
    assert r.exit_code == 0, r.output
    outcome = api.run(
        ["random", "trpo"], ["point"], seeds=2, preset="tiny", out=tmp_path / "api", executor="serial", echo=lambda _: None
    )
    assert outcome.ran == 4 and outcome.failed == []
    monkeypatch.setitem(
        figures.FIGURES,
        "doors",
        figures.FigureSpec("doors", "three doors", ("point",), (figures.Curve("random"), figures.Curve("trpo")), 1_000_000, 2),
    )
    r = invoke("figure", "doors", "--preset", "tiny", "--out", str(tmp_path / "fig"), "--executor", "serial")
    assert r.exit_code == 0, r.output
    cli_files, api_files = _files(tmp_path / "cli"), _files(tmp_path / "api")
    fig_files = _files(tmp_path / "fig" / "doors-1k")  # the preset's budget: a scaled-down figure's folder
    assert len(cli_files) == 8 and cli_files == api_files == fig_files


def test_the_preset_gives_what_the_user_did_not_and_the_user_wins(tmp_path):
    """Planted bugs that fail it: a preset's budget applied over an explicit --budget in
    `harness figure` (its parameter has another name than run's --steps); the preset's episodes
    over an explicit --eval-episodes; api.run defaulting to 100,000 samples and 1 worker."""
    tiny = plan.Request.make("trpo", "point", preset="tiny")
    assert (tiny.budget, tiny.eval_every, tiny.eval_episodes) == (1_000, 500, 2)
    mine = plan.Request.make("trpo", "point", preset="tiny", steps="2k", eval_episodes=3)
    assert (mine.budget, mine.eval_every, mine.eval_episodes) == (2_000, 500, 3)
    plain = plan.Request.make("trpo")
    assert (plain.budget, plain.eval_every, plain.eval_episodes, plain.tasks) == (
        1_000_000,
        10_000,
        10,
        ("swimmer", "halfcheetah", "ant", "walker2d", "humanoid"),
    )
    said = []
    api.run("trpo", dry_run=True, out=tmp_path, echo=said.append)
    workers = min(plan.machine_cores(), 5)
    assert said[-2:] == [
        "5 runs: 5 to run, 0 finished, 0 conflicting",
        f"executor: process, {workers} worker(s); nothing was run or written",
    ]
    assert f"on {min(plan.machine_cores(), 5)} worker(s)" in said[0]  # one worker per CPU, as the CLI
    r = invoke("figure", "demo", "--preset", "tiny", "--budget", "2k", "--envs", "point", "--dry-run", "--out", str(tmp_path))
    assert r.exit_code == 0, r.output
    assert "point/trpo@tiny/seed0" in r.output
    config = dict(RunSpec("trpo", "point", 0, 2_000, (), 500, 2).result_key())
    assert config["budget"] == 2_000
    r = invoke(
        "run",
        "--algos",
        "trpo",
        "--envs",
        "point",
        "--preset",
        "tiny",
        "--steps",
        "2k",
        "--eval-episodes",
        "3",
        "--out",
        str(tmp_path / "r"),
        "--executor",
        "serial",
    )
    assert r.exit_code == 0, r.output
    spec = json.loads((tmp_path / "r/point/trpo@tiny/seed0/config.json").read_text())["spec"]
    assert (spec["budget"], spec["eval_every"], spec["eval_episodes"]) == (2_000, 500, 3)


def test_the_api_refuses_what_the_cli_refuses_in_one_line(tmp_path):
    for kwargs, message in [
        ({"algos": "nope"}, "unknown algorithm 'nope'"),
        ({"algos": "trpo", "preset": "huge"}, "unknown preset 'huge'"),
        ({"algos": "trpo", "workers": 0}, "^workers must be positive"),
        ({"algos": "trpo", "steps": "nan"}, "is not a finite number"),
    ]:
        with pytest.raises(GridError, match=message) as e:
            api.run(envs="point", out=tmp_path, echo=lambda _: None, **kwargs)
        assert "\n" not in str(e.value)
    with pytest.raises(GridError, match="estimated at .* h"):  # no terminal to ask on: as the CLI without --yes
        api.run("slbo", "halfcheetah", steps="1M", out=tmp_path, echo=lambda _: None)


def _status(run_dir, **fields):
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "status.json").write_text(json.dumps(fields))


def test_each_run_gets_one_action_from_its_state_read_once(tmp_path, monkeypatch):
    """Planted bugs that fail it: a finished run of another hash planned as a resume; a run with
    status but no checkpoint planned as a resume from its last steps; the state read twice."""
    specs = [RunSpec("random", "point", s, 1_000, (), 500, 2) for s in range(6)]
    other = RunSpec("random", "point", 0, 2_000, (), 500, 2).result_hash()
    out = tmp_path / "out"
    _status(out / specs[1].run_name, state="finished", hash=specs[1].result_hash())
    _status(out / specs[2].run_name, state="finished", hash=other)
    _status(out / specs[3].run_name, state="interrupted", hash=other)
    _status(out / specs[4].run_name, state="interrupted", hash=specs[4].result_hash(), checkpoint_steps=500)
    tiny.checkpoint(out / specs[4].run_name, specs[4].result_hash())
    _status(out / specs[5].run_name, state="failed", hash=specs[5].result_hash(), checkpoint_steps=500)
    reads = []
    real = results.load_status
    monkeypatch.setattr(results, "load_status", lambda d: reads.append(d) or real(d))
    grid = plan.Plan.of(specs, out, reuse={specs[0].result_hash(): tmp_path / "elsewhere"})
    assert len(reads) == len(specs) - 1  # the reused one is not read at all
    A = plan.Action
    assert [e.action for e in grid.entries] == [A.REUSE, A.SKIP, A.CONFLICT, A.SET_ASIDE, A.RESUME, A.RUN]
    assert grid.entries[4].done == 500 and grid.entries[5].done == 0
    assert [e.name for e in grid.to_run()] == [specs[3].run_name, specs[4].run_name, specs[5].run_name]
    assert len(grid.to_run(force=True)) == 4
    assert grid.summary() == "6 runs: 3 to run, 1 finished, 1 conflicting"
    assert grid.lines()[0].startswith("reuse") and "resume (500 of 1,000 done)" in grid.lines()[4]
    assert "--force" in grid.conflict_message() and "--force" not in grid.conflict_message(force_offered=False)


def test_the_estimate_is_bounded_by_the_runs_and_the_cores():
    """Planted bug: a grid of 8 equal runs on --workers 8 of a 2-core machine estimated at one
    run's time."""
    specs = [RunSpec("slbo", "halfcheetah", s, 100_000, (), 10_000, 10) for s in range(8)]
    grid = plan.Plan.of(specs, __import__("pathlib").Path("/nonexistent"))
    one = plan.spec_seconds(specs[0]) / 3600
    assert grid.estimate(8).hours == pytest.approx(one)
    assert grid.estimate(8, cores=2).hours == pytest.approx(4 * one)
    assert grid.estimate(8, cores=2).parallel == 2


def test_a_figure_evaluates_as_its_curated_runs_do_at_every_budget():
    """Planted bug: the figure's interval as budget / 20 (5k at 100k: the curated runs are every 10k)."""
    fig = figures.FIGURES["figure1"]
    assert [fig.eval_every_at(b) for b in (1_000_000, 100_000, 50_000, 20_000)] == [10_000, 10_000, 5_000, 2_000]
    demo = figures.FIGURES["demo"]
    assert (demo.eval_every_at(demo.budget), demo.eval_episodes) == (2_000, 5)  # make demo's


def test_runs_that_differ_in_one_setting_are_named_with_the_flag_that_uses_them(tmp_path):
    """Planted bugs that fail it: no line for runs evaluated at another interval; the dotted
    line's flag given at its own (8x) interval; --draw-only's error silent on why."""
    root = tmp_path / "r"
    for algo in ("slbo", "slbo-mse", "mb-trpo", "trpo", "sac-v1", "random"):
        write_run(root, "swimmer", algo, 0, [0, 5000, 10000], [0, 5, 9], eval_every=500, eval_episodes=10)
    write_run(root / "dotted", "swimmer", "trpo", 0, [0, 40000, 80000], [0, 20, 40], eval_every=4000, eval_episodes=10)
    r = invoke(
        "figure",
        "figure1",
        "--dry-run",
        "--envs",
        "swimmer",
        "--budget",
        "10k",
        "--seeds",
        "1",
        "--from",
        str(root),
        "--out",
        str(tmp_path / "res"),
    )
    assert r.exit_code == 0, r.output
    lines = [line for line in r.output.splitlines() if "wanted run(s)" in line]
    assert lines == [
        "harness: warning: 7 wanted run(s) exist but with eval_every 500 there (1000 wanted): add --eval-every 500 to use them"
    ], r.output
    assert "0 reused from --from, 7 to run" in r.output
    r = invoke(
        "figure",
        "figure1",
        "--draw-only",
        "--envs",
        "swimmer",
        "--budget",
        "10k",
        "--seeds",
        "1",
        "--from",
        str(root),
        "--out",
        str(tmp_path / "res"),
    )
    assert r.exit_code == 2 and "add --eval-every 500 to use them" in r.output.splitlines()[-1], r.output
    r = invoke(
        "figure",
        "figure1",
        "--dry-run",
        "--envs",
        "swimmer",
        "--budget",
        "10k",
        "--seeds",
        "1",
        "--eval-every",
        "500",
        "--from",
        str(root),
        "--out",
        str(tmp_path / "res"),
    )
    assert "7 reused from --from, 0 to run" in r.output and "wanted run(s)" not in r.output


def test_a_run_has_one_name_its_directory_s(tmp_path):
    """Planted bug: compare labelling a run `trpo tiny` where its directory is `trpo@tiny`, so
    `--reference trpo@tiny` is refused."""
    for seed in range(2):
        write_run(tmp_path / "r", "swimmer", "trpo", seed, [0, 1000], [0, 10 + seed], variant="max_kl=0.02")
        write_run(tmp_path / "r", "swimmer", "random", seed, [0, 1000], [0, 1])
    r = invoke("compare", str(tmp_path / "r"), "--reference", "trpo@max_kl=0.02", "--out", str(tmp_path / "c"))
    assert r.exit_code == 0, r.output
    assert "trpo@max_kl=0.02" in (tmp_path / "c/compare.md").read_text()
    assert (tmp_path / "r/swimmer/trpo@max_kl=0.02").is_dir()
    df = api.results(tmp_path / "r")
    assert set(df["label"]) == {"trpo@max_kl=0.02", "random"}


ODD = ["", "0", "-5", "1e16", "2.5", "nan", "٣k", "１０ｋ"]  # empty, zero, negative, huge, fractional, not a number, unicode


@pytest.mark.parametrize("value", ODD)
def test_an_odd_budget_gets_the_same_answer_from_every_door(tmp_path, value):
    """`harness run --steps`, `harness figure --budget` and `api.run(steps=)` build one Request:
    the same acceptance, or the same one-line refusal in each door's own words. Planted bugs that
    fail it: a door checking the budget itself (the API planning 10^16 samples; the figure
    refusing its own preset's settings)."""
    base = ["--envs", "point", "--preset", "tiny", "--dry-run", "--out", str(tmp_path)]
    run = invoke("run", "--algos", "trpo", "--steps", value, *base)
    figure = invoke("figure", "demo", "--budget", value, "--seeds", "1", *base)
    try:
        api.run("trpo", "point", steps=value, preset="tiny", out=tmp_path, dry_run=True, echo=lambda _: None)
        api_said = None
    except GridError as e:
        api_said = str(e)
    words = [
        None if run.exit_code == 0 else run.output.replace("--steps", "BUDGET"),
        None if figure.exit_code == 0 else figure.output.replace("--budget", "BUDGET"),
        None if api_said is None else f"harness: error: {api_said}\n".replace("steps", "BUDGET"),
    ]
    assert len(set(words)) == 1, words
    assert words[0] is None or words[0].count("\n") == 1, words


@pytest.mark.parametrize(
    "kwargs, said",
    [
        ({"steps": 10**16}, "steps '10000000000000000' is too large (at most 1e+15)"),
        ({"out": ""}, "out is empty; give a directory"),
        ({"out": None}, "out=None must be a directory path"),
        ({"seeds": None}, "seeds=None must be a seed count N"),
        ({"seeds": 2.5}, "seeds=2.5 must be a seed count N"),
        ({"seeds": []}, "seeds=[] must list non-negative integers"),
        ({"eval_every": "20M"}, "eval_every 20000000 is above the budget steps 1000"),
    ],
)
def test_the_api_refuses_odd_arguments_in_one_line_naming_its_own(tmp_path, kwargs, said):
    """Planted bugs that fail it: a number checked only as text (10^16 planned); a bare TypeError
    for None or a fraction; the CLI's flag names (--eval-every) in the API's errors."""
    with pytest.raises(GridError) as e:
        api.run("trpo", "point", **{"preset": "tiny", "out": tmp_path, "dry_run": True, "echo": lambda _: None, **kwargs})
    assert str(e.value).startswith(said) and "\n" not in str(e.value) and "--" not in str(e.value), str(e.value)
