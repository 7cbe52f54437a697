"""`harness run` end to end on a toy grid: both backends, determinism, resume, failures, bad input."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from harness.cli import main
from harness.running.grid import GridError, parse_count, parse_overrides

TOY = ["--envs", "point", "--steps", "1000", "--eval-every", "500", "--eval-episodes", "2"]


def _eval_rows(path: Path) -> list[dict[str, str]]:
    with open(path) as f:
        return [{k: v for k, v in row.items() if k != "wall_time"} for row in csv.DictReader(f)]


def _status(out: Path, run: str) -> dict:
    return json.loads((out / run / "status.json").read_text())


@pytest.mark.parametrize("backend", ["process", "serial"])
@pytest.mark.heavy
def test_toy_grid_end_to_end(harness_cli, tmp_path, backend):
    r = harness_cli(
        "run", "--algos", "random", *TOY, "--seeds", "2", "--workers", "2", "--executor", backend, "--out", str(tmp_path)
    )
    assert r.returncode == 0, r.stderr
    for seed in (0, 1):
        run = tmp_path / f"point/random/seed{seed}"
        assert _status(tmp_path, f"point/random/seed{seed}")["state"] == "finished"
        rows = _eval_rows(run / "eval.csv")
        assert [int(row["steps"]) for row in rows] == [0, 500, 1000]
        assert {row["algo"] for row in rows} == {"random"} and {row["seed"] for row in rows} == {str(seed)}
        config = json.loads((run / "config.json").read_text())
        assert {"settings", "versions", "code_revision", "hash"} <= set(config)
        assert (run / "diagnostics.csv").exists() and (run / "run.log").exists()
    status = harness_cli("status", str(tmp_path))
    assert status.returncode == 0 and status.stdout.count("finished") == 2


class _Scripted:
    """A fixed policy of the observation (so batched and one-at-a-time acting agree); records the
    `deterministic` flag and the batch sizes it was asked for."""

    def __init__(self, task):
        self.weights = np.random.default_rng(0).standard_normal((task.obs_dim, task.act_dim))
        self.calls = []

    def act(self, obs, deterministic):
        self.calls.append((deterministic, len(obs)))
        return np.tanh(2 * np.asarray(obs) @ self.weights).astype(np.float32)


@pytest.mark.parametrize("deterministic", [True, False])
def test_evaluate_sums_each_episode_to_its_own_end(deterministic):
    """Episodes stepped together end each at its own terminal, from its own reset seed. Planted
    bugs that fail it: all episodes stopped at the first one's end; one reset seed for all; a
    reward counted past the end; the `deterministic` flag not passed on."""
    from harness.record.evaluation import EVAL_SEED_OFFSET, evaluate
    from harness.tasks import get_task

    task = get_task("hopper")  # terminates early, at different steps per start state
    algo = _Scripted(task)
    got = evaluate(algo, task, seed=3, episodes=4, deterministic=deterministic)
    assert {d for d, _ in algo.calls} == {deterministic} and algo.calls[0][1] == 4
    expected, lengths = [], []
    for i in range(4):  # one at a time, by hand
        env = task.make_env()
        obs, _ = env.reset(seed=3 * EVAL_SEED_OFFSET % 2**31 + i)
        total, steps, done = 0.0, 0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(algo.act(obs[None], deterministic)[0])
            total, steps, done = total + reward, steps + 1, terminated or truncated
        expected.append(total)
        lengths.append(steps)
    assert len(set(lengths)) > 1 and max(lengths) < 500, lengths  # ends at different steps, not the time limit
    np.testing.assert_allclose(got, expected, rtol=1e-6)
    assert len(set(np.round(got, 6))) == 4


@pytest.mark.heavy
def test_same_seed_gives_identical_csv_and_resume_skips(harness_cli, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for out in (a, b):
        assert harness_cli("run", "--algos", "random", *TOY, "--seeds", "1", "--out", str(out)).returncode == 0
    assert _eval_rows(a / "point/random/seed0/eval.csv") == _eval_rows(b / "point/random/seed0/eval.csv")
    before = (a / "point/random/seed0/eval.csv").stat().st_mtime_ns
    again = harness_cli("run", "--algos", "random", *TOY, "--seeds", "2", "--out", str(a))
    assert again.returncode == 0
    assert "skipping 1 finished" in again.stdout and "running 1 run" in again.stdout
    assert (a / "point/random/seed0/eval.csv").stat().st_mtime_ns == before


@pytest.mark.heavy
def test_failures_are_isolated(harness_cli, tmp_path):
    r = harness_cli(
        "run",
        "--algos",
        "random,failing",
        *TOY,
        "--seeds",
        "1",
        "--workers",
        "2",
        "--set",
        "failing.failure=raise,exit,nan",
        "--out",
        str(tmp_path),
    )
    assert r.returncode == 1
    assert _status(tmp_path, "point/random/seed0")["state"] == "finished"
    raised = _status(tmp_path, "point/failing@failure=raise/seed0")
    assert raised["state"] == "failed" and "injected failure" in raised["error"] and raised["traceback"]
    died = _status(tmp_path, "point/failing@failure=exit/seed0")
    assert died["state"] == "failed" and "died hard" in died["error"]
    nan = _status(tmp_path, "point/failing@failure=nan/seed0")
    assert nan["state"] == "failed" and "'loss' became nan" in nan["error"]
    # Rerunning retries the failed runs only.
    again = harness_cli(
        "run",
        "--algos",
        "random,failing",
        *TOY,
        "--seeds",
        "1",
        "--workers",
        "2",
        "--set",
        "failing.failure=raise,exit,nan",
        "--out",
        str(tmp_path),
    )
    assert "skipping 1 finished" in again.stdout and "running 3 run" in again.stdout


def test_changed_settings_are_not_overwritten_without_force(tmp_path):
    runner = CliRunner()
    base = ["run", "--algos", "random", *TOY, "--seeds", "1", "--executor", "serial", "--out", str(tmp_path)]
    assert runner.invoke(main, base).exit_code == 0
    changed = [a if a != "2" else "3" for a in base]  # --eval-episodes 3: a different result
    r = runner.invoke(main, changed)
    assert r.exit_code == 2 and "other settings" in r.output and "--force" in r.output
    r = runner.invoke(main, changed + ["--force"])
    assert r.exit_code == 0
    kept = list((tmp_path / "point/random").glob("seed0.replaced-*"))
    assert len(kept) == 1 and (kept[0] / "eval.csv").exists()


# Bounds a case that is wrongly accepted to a short run instead of the default 1M samples.
BOUNDED = ["--steps", "1k", "--eval-every", "500", "--eval-episodes", "1"]
BAD_INPUTS = [
    (["--algos", "sloob", "--envs", "point"], "unknown algorithm 'sloob'; valid: random"),
    (["--algos", "random", "--envs", "cheetah"], "unknown task 'cheetah'; valid: point"),
    (["--algos", "random", "--envs", "point", "--set", "random.x"], "malformed"),
    (["--algos", "failing", "--envs", "point", "--set", "failing.nope=1"], "no setting 'nope'; valid: fail_at"),
    (["--algos", "failing", "--envs", "point", "--set", "failing.fail_at=abc"], "not a valid int"),
    (["--algos", "random", "--envs", "point", "--set", "failing.fail_at=1"], "not in --algos"),
    (["--algos", "random", "--envs", "point", "--steps", "0"], "--steps must be positive"),
    (["--algos", "random", "--envs", "point", "--steps", "-5k"], "--steps must be positive"),
    (["--algos", "random", "--envs", "point", "--seeds", "0"], "--seeds must be positive"),
    (["--algos", "random", "--envs", "point", "--steps", "1k", "--eval-every", "2k"], "above the budget"),
    (["--algos", "needs-reward-fn", "--envs", "cheetah-run"], "needs a reward function"),
    (["--algos", "slbo", "--envs", "walker-walk"], "slbo cannot run on walker-walk: it needs a reward function"),
    (["--algos", "slbo", "--envs", "point", "--set", "slbo.model_loss=huber"], "model_loss must be l2, squared or l1"),
    # Not-a-number, infinite, out-of-range and malformed values: refused here in one line, not
    # accepted and failing later in a worker, nor a traceback.
    (["--algos", "random", "--envs", "point", "--steps", "nan"], "--steps 'nan' is not a finite number"),
    (["--algos", "random", "--envs", "point", "--steps", "inf"], "--steps 'inf' is not a finite number"),
    (["--algos", "random", "--envs", "point", "--steps", "1k", "--eval-every", "nan"], "--eval-every 'nan' is not a finite"),
    (["--algos", "trpo", "--envs", "point", "--set", "trpo.cg_iters=nan", *BOUNDED], "trpo.cg_iters: 'nan' is not a valid int"),
    (["--algos", "trpo", "--envs", "point", "--set", "trpo.max_kl=nan", *BOUNDED], "trpo.max_kl: 'nan' is not a finite number"),
    (
        ["--algos", "trpo", "--envs", "point", "--set", "trpo.policy_hidden=[-5,32]", *BOUNDED],
        "layer sizes are positive integers",
    ),
    (["--algos", "random", "--envs", ""], "--envs is empty; valid: point"),
    (["--algos", "random", "--envs", "point", "--seed-list", "4294967296", *BOUNDED], "seed 4294967296 is out of range"),
    (
        ["--algos", "random", "--envs", "point", "--executor", "dask", "--address", "notaurl"],
        "--address 'notaurl' is not a Dask scheduler address; accepted: tcp://HOST:PORT",
    ),
    (["--envs", "point"], "Missing option '--algos'"),  # click's own usage errors
    (["--algos", "random", "--workers", "abc"], "'abc' is not a valid integer"),
]


@pytest.mark.parametrize("args,message", BAD_INPUTS)
def test_bad_input_is_one_line_exit_2(tmp_path, args, message):
    out = tmp_path / "out"
    r = CliRunner().invoke(main, ["run", *args, "--out", str(out)])
    assert r.exit_code == 2, r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("harness: error:") and message in lines[0], r.output
    assert not out.exists()


@pytest.mark.parametrize("where", ["under a file", "empty", "unwritable"])
def test_bad_out_is_one_line_exit_2_and_writes_nothing(tmp_path, where):
    (tmp_path / "afile").write_text("x")
    out = {"under a file": str(tmp_path / "afile/results"), "empty": "", "unwritable": "/proc/harness-results"}[where]
    if where == "unwritable" and not Path("/proc").is_dir():
        pytest.skip("needs /proc, a directory nobody can write in")
    before = sorted(tmp_path.iterdir())
    r = CliRunner().invoke(main, ["run", "--algos", "random", *TOY, "--out", out])
    assert r.exit_code == 2, r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("harness: error: --out"), r.output
    assert sorted(tmp_path.iterdir()) == before and not Path("point").exists()


@pytest.mark.heavy
def test_figure_budget_nan_is_one_line():
    r = CliRunner().invoke(main, ["figure", "demo", "--budget", "nan", "--yes"])
    assert r.exit_code == 2 and r.output.strip() == (
        "harness: error: --budget 'nan' is not a finite number (accepted: 4000, 200k, 1M, 1e5)"
    ), r.output


def test_duplicate_algorithms_and_sweep_values_run_once_with_a_note(tmp_path):
    r = CliRunner().invoke(
        main,
        [
            "run",
            "--algos",
            "random,failing,random",
            *TOY,
            "--set",
            "failing.fail_at=1k,1000",
            "--dry-run",
            "--out",
            str(tmp_path / "o"),
        ],
    )
    assert r.exit_code == 0, r.output
    assert "2 runs: 2 to run" in r.output
    assert "note: --algos: a value given twice is run once" in r.output
    assert "note: --set failing.fail_at: a value given twice is run once" in r.output


def test_status_of_empty_directory_fails(tmp_path):
    r = CliRunner().invoke(main, ["status", str(tmp_path)])
    assert r.exit_code == 2 and "no runs found" in r.output


def test_parse_count_and_sweeps():
    assert parse_count("1M") == 1_000_000 and parse_count("200k") == 200_000 and parse_count("1e5") == 100_000
    with pytest.raises(GridError):
        parse_count("ten")
    assert parse_overrides(("failing.fail_at=1k,2k",), ["failing"]) == {"failing": {"fail_at": [1000, 2000]}}


def test_dry_run_runs_nothing(tmp_path):
    r = CliRunner().invoke(main, ["run", "--algos", "random", *TOY, "--seeds", "3", "--dry-run", "--out", str(tmp_path / "o")])
    assert r.exit_code == 0 and "3 runs: 3 to run" in r.output
    assert not (tmp_path / "o").exists()


def test_ablation_sweep_from_the_cli(tmp_path):
    r = CliRunner().invoke(
        main,
        [
            "run",
            "--algos",
            "slbo",
            "--envs",
            "ant",
            "--seeds",
            "2",
            "--set",
            "slbo.multi_step=1,2,4,8",
            "--dry-run",
            "--out",
            str(tmp_path),
        ],
    )
    assert r.exit_code == 0, r.output
    assert "8 runs: 8 to run" in r.output
    for h in (1, 2, 4, 8):
        assert f"ant/slbo@multi_step={h}/seed1" in r.output


def test_list_is_a_line_each_and_one_entry_in_full():
    """`harness list` shows tasks, algorithms, presets and figures a line each; `harness list NAME`
    one in full, a variant only what it changes; a name that is none of them is one line. Planted
    bugs that fail it: every setting printed again (over a hundred lines); a variant listed with
    all its settings; the presets left out."""
    r = CliRunner().invoke(main, ["list"])
    assert r.exit_code == 0 and r.output.count("\n") < 60, r.output
    assert "presets" in r.output and "  tiny " in r.output and "slbo-mse         slbo with model_loss='squared'" in r.output
    r = CliRunner().invoke(main, ["list", "slbo-mse"])
    assert r.exit_code == 0 and r.output.count("\n") == 1 and "model_loss='squared'" in r.output, r.output
    r = CliRunner().invoke(main, ["list", "slbo"])
    assert r.exit_code == 0 and "multi_step = " in r.output and r.output.count("\n") > 20, r.output
    r = CliRunner().invoke(main, ["list", "swimmer"])
    assert r.exit_code == 0 and "slbo/Swimmer-v0" in r.output and r.output.count("\n") == 2, r.output
    r = CliRunner().invoke(main, ["list", "nope"])
    assert r.exit_code == 2 and r.output.count("\n") == 1 and "presets: tiny, demo" in r.output, r.output


def test_a_grid_from_a_config_file_is_the_grid_of_its_flags_and_is_kept(tmp_path):
    """`harness run --config grid.toml` plans the very runs its flags give (a flag on the command
    line wins), and the file is kept beside the runs. Planted bugs that fail it: the file's lists
    taken as one name; the command line losing to the file; the file not kept."""
    grid = tmp_path / "grid.toml"
    grid.write_text('algos = ["trpo", "random"]\nenvs = ["point"]\nseeds = 2\npreset = "tiny"\nset = ["trpo.max_kl=0.02"]\n')
    out = tmp_path / "out"
    flags = ["--algos", "trpo,random", "--envs", "point", "--seeds", "2", "--preset", "tiny", "--set", "trpo.max_kl=0.02"]
    by_file = CliRunner().invoke(main, ["run", "--config", str(grid), "--out", str(out), "--dry-run"])
    by_flags = CliRunner().invoke(main, ["run", *flags, "--out", str(out), "--dry-run"])
    assert by_file.exit_code == 0 and by_file.output == by_flags.output, by_file.output
    one_seed = CliRunner().invoke(main, ["run", "--config", str(grid), "--seeds", "1", "--out", str(out), "--dry-run"])
    assert "2 runs: 2 to run" in one_seed.output, one_seed.output
    r = CliRunner().invoke(main, ["run", "--config", str(grid), "--out", str(out), "--executor", "serial"])
    assert r.exit_code == 0, r.output
    (kept,) = (out / "grids").iterdir()
    assert kept.read_text() == grid.read_text() and f"the grid's --config is kept as {kept}" in r.output


@pytest.mark.parametrize(
    "text, said",
    [
        ('algos = "trpo"\nbogus = 1\n', "no option 'bogus' (the keys are the options' names: "),
        ("algos = [trpo\n", "not TOML ("),
        (None, "cannot read it (No such file or directory)"),
    ],
)
def test_a_bad_config_file_is_one_line(tmp_path, text, said):
    """Planted bug that fails it: an unknown key ignored (a typo silently runs the default grid)."""
    grid = tmp_path / "grid.toml"
    if text is not None:
        grid.write_text(text)
    r = CliRunner().invoke(main, ["run", "--config", str(grid), "--dry-run", "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and r.output.count("\n") == 1 and said in r.output, r.output
