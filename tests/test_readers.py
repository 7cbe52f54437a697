"""The readers (`compare`, `plot`, `collect`, `figure`) pool only runs of one setting, name every
run they leave out or mark, and never write through a link, into a run directory or a partial file."""

from __future__ import annotations

import errno
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from test_analysis import write_run

from harness.cli import main
from harness.reading import analysis, plots


def invoke(*args: str):
    return CliRunner().invoke(main, list(args))


def test_runs_of_another_hash_are_labelled_apart_never_pooled(tmp_path):
    """Planted bug: pooling by (task, algo, variant, seed) and keeping the longer copy (the old
    reader) shows trpo seed 0 at 150 and one trpo curve."""
    a, b = tmp_path / "a", tmp_path / "b"
    for seed in range(2):
        write_run(a, "swimmer", "trpo", seed, [0, 5000, 10000], [0, 40, 76])
    # the same task, algorithm and seed, but another budget (so another result hash), run longer
    write_run(b, "swimmer", "trpo", 0, [0, 5000, 10000, 20000], [0, 80, 150, 160])
    r = invoke("compare", str(a), str(b), "--at", "10k", "--out", str(tmp_path / "cmp"))
    assert r.exit_code == 0, r.output
    assert "labelled 'trpo [budget=20000]', not pooled" in r.output
    returns = pd.read_csv(tmp_path / "cmp" / "compare_returns.csv").set_index("algorithm")
    assert returns.loc["trpo", "mean"] == 76.0 and returns.loc["trpo", "seeds"] == 2
    assert returns.loc["trpo [budget=20000]", "mean"] == 150.0


def test_a_run_found_twice_is_one_run(tmp_path):
    """Planted bug: concatenating both copies doubles the seed's rows (two seeds counted)."""
    write_run(tmp_path / "a", "swimmer", "trpo", 0, [0, 5000, 10000], [0, 40, 76])
    write_run(tmp_path / "b", "swimmer", "trpo", 0, [0, 5000, 10000], [0, 40, 76])
    df = analysis.load_evals([tmp_path / "a", tmp_path / "b"], judge=_judge())
    assert df["run_dir"].nunique() == 1 and len(df) == 3


def _judge():
    from harness.record.identity import judge

    return judge


def test_runs_of_an_older_hash_format_are_left_out_by_name(tmp_path):
    """Planted bug: trusting a recorded hash that today's code cannot reproduce pools the run."""
    write_run(tmp_path / "a", "swimmer", "trpo", 0, [0, 5000], [0, 40])
    write_run(tmp_path / "a", "swimmer", "trpo", 1, [0, 5000], [0, 99])
    config = tmp_path / "a/swimmer/trpo/seed1/config.json"
    data = json.loads(config.read_text())
    config.write_text(json.dumps({**data, "hash": "0123456789abcdef"}))
    (tmp_path / "a/swimmer/trpo/seed2").mkdir()
    (tmp_path / "a/swimmer/trpo/seed2/eval.csv").write_text((tmp_path / "a/swimmer/trpo/seed0/eval.csv").read_text())
    r = invoke("compare", str(tmp_path / "a"), "--out", str(tmp_path / "cmp"))
    assert r.exit_code == 0, r.output
    assert "seed1: its recorded result hash is not what its recorded spec gives today" in r.output
    assert "seed2: no config.json" in r.output
    returns = pd.read_csv(tmp_path / "cmp" / "compare_returns.csv")
    assert returns["seeds"].tolist() == [1] and returns["mean"].tolist() == [40.0]


def test_failed_and_damaged_runs_are_named_and_do_not_move_the_default_budget(tmp_path):
    """Planted bugs: a failed run counted with no mark and pulling the default budget down to
    where it failed; a finished run whose eval.csv was deleted dropped without a word."""
    root = tmp_path / "r"
    for seed in range(3):
        write_run(root, "swimmer", "trpo", seed, [0, 5000, 10000], [0, 40, 70 + seed])
    write_run(root, "swimmer", "trpo", 3, [0, 5000], [0, 10], budget=10000)
    (root / "swimmer/trpo/seed3/status.json").write_text(json.dumps({"state": "failed", "error": "boom"}))
    (root / "swimmer/trpo/seed2/eval.csv").unlink()
    r = invoke("compare", str(root), "--out", str(tmp_path / "cmp"))
    assert r.exit_code == 0, r.output
    assert "seed3 (failed at 5,000)" in r.output
    assert "seed2: its eval.csv is missing (state finished)" in r.output
    returns = pd.read_csv(tmp_path / "cmp" / "compare_returns.csv")
    assert returns["budget"].tolist() == [10000] and returns["seeds"].tolist() == [2]


def test_compare_and_collect_write_to_a_results_folder_by_default(tmp_path, monkeypatch):
    """One output option, `--out`, defaulting to a folder of results, never the current directory
    nor the directories read. Planted bugs: the first results directory as the default output (a
    read-only tree fails); the current directory as the default (files strewn where one stands)."""
    root = tmp_path / "r"
    write_run(root, "swimmer", "trpo", 0, [0, 5000], [0, 40])
    monkeypatch.chdir(tmp_path)
    assert invoke("compare", str(root)).exit_code == 0
    assert invoke("collect", str(root)).exit_code == 0
    assert (tmp_path / "results/compare/compare.md").exists() and (tmp_path / "results/evaluations.csv").exists()
    assert not (tmp_path / "compare.md").exists() and not (tmp_path / "evaluations.csv").exists()
    assert sorted(p.name for p in root.rglob("*") if p.is_file()) == ["config.json", "eval.csv", "status.json"]


@pytest.mark.parametrize("command", ["compare", "plot", "collect", "figure"])
def test_reader_outputs_planted_as_links_are_refused(tmp_path, command):
    """Planted bug: writing compare.md / the figure / the CSV through a symbolic link replaces
    the file it points at (outside the results)."""
    root = tmp_path / "r"
    write_run(root, "swimmer", "trpo", 0, [0, 5000, 10000], [0, 40, 76], eval_every=500, eval_episodes=10)
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me")
    out = tmp_path / "out"
    out.mkdir()
    link, args = {
        "compare": (out / "compare.md", ["compare", str(root), "--out", str(out)]),
        "plot": (out / "c.png", ["plot", str(root), "--out", str(out / "c")]),
        "collect": (out / "e.csv", ["collect", str(root), "--out", str(out / "e.csv")]),
        "figure": (
            root / "figure1.png",
            [
                "figure",
                "figure1",
                "--draw-only",
                "--envs",
                "swimmer",
                "--budget",
                "10k",
                "--seeds",
                "1",
                "--out",
                str(tmp_path),
                "--from",
                str(root),
            ],
        ),
    }[command]
    if command == "figure":
        link = tmp_path / "figure1-10k" / "figure1.png"
        link.parent.mkdir()
    link.symlink_to(victim)
    r = invoke(*args)
    assert r.exit_code == 2, r.output
    assert "is a symbolic link; refusing to write through it" in r.output
    assert victim.read_text() == "keep me"


def test_collect_refuses_to_write_into_a_run_directory(tmp_path):
    """Planted bug: `collect --output RUN/eval.csv` overwrites the run's own evaluations."""
    root = tmp_path / "r"
    write_run(root, "swimmer", "trpo", 0, [0, 5000], [0, 40])
    before = (root / "swimmer/trpo/seed0/eval.csv").read_bytes()
    r = invoke("collect", str(root), "--out", str(root / "swimmer/trpo/seed0/eval.csv"))
    assert r.exit_code == 2 and "is inside the run directory" in r.output
    assert (root / "swimmer/trpo/seed0/eval.csv").read_bytes() == before


def test_a_full_disk_gives_one_line_and_no_partial_file(tmp_path, monkeypatch):
    """Planted bug: writing compare_returns.csv in place leaves a 0-byte file and a traceback."""
    root = tmp_path / "r"
    write_run(root, "swimmer", "trpo", 0, [0, 5000], [0, 40])
    out = tmp_path / "out"

    def full(self, path_or_buf=None, *args, **kwargs):
        if hasattr(path_or_buf, "write"):
            path_or_buf.write("task,alg")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(pd.DataFrame, "to_csv", full)
    r = invoke("compare", str(root), "--out", str(out))
    assert r.exit_code == 1
    assert r.output.strip().splitlines()[-1] == "harness: error: cannot write: No space left on device"
    assert not [p for p in out.iterdir() if p.name.startswith("compare")]  # nothing partial, no temp file
    assert not list(out.glob(".*tmp"))


@pytest.mark.heavy
def test_a_figure_from_two_directories_never_mixes_hashes(tmp_path):
    """Planted bug: reading every run below --from by its coordinates puts the other-hash runs
    (longer, higher) into the figure's trpo curve."""
    mine, other = tmp_path / "mine", tmp_path / "other"
    for seed in range(2):  # the figure's protocol at 10k: eval every 500, 10 episodes
        write_run(mine, "swimmer", "trpo", seed, [0, 5000, 10000], [0, 20, 30 + seed], eval_every=500, eval_episodes=10)
        write_run(mine, "swimmer", "random", seed, [0, 5000, 10000], [0, 1, 2], eval_every=500, eval_episodes=10)
    for seed in range(3):  # same coordinates, another protocol (so another hash)
        write_run(other, "swimmer", "trpo", seed, [0, 5000, 10000, 20000], [0, 90, 100, 110])
    r = invoke(
        "figure",
        "figure1",
        "--draw-only",
        "--envs",
        "swimmer",
        "--budget",
        "10k",
        "--seeds",
        "3",
        "--eval-every",
        "500",
        "--out",
        str(tmp_path / "figs"),
        "--from",
        str(other),
        "--from",
        str(mine),
    )
    assert r.exit_code == 0, r.output
    assert "left out 3 run(s) of another result hash than the one asked for" in r.output
    returns = pd.read_csv(tmp_path / "figs/figure1-10k/compare_returns.csv")
    trpo = returns[(returns["algorithm"] == "trpo") & (returns["budget"] == 10000)]
    assert trpo["seeds"].tolist() == [2] and trpo["mean"].tolist() == [30.5]
    assert (tmp_path / "figs/figure1-10k/figure1.png").stat().st_size > 1000


def test_figure_dry_run_prints_the_plan_and_writes_nothing(tmp_path):
    """Planted bug: a figure that ignores --dry-run starts the grid (the old one refused the option)."""
    r = invoke("figure", "demo", "--dry-run", "--out", str(tmp_path / "res"))
    assert r.exit_code == 0, r.output
    assert "demo: 16 runs" in r.output and "nothing was run or written" in r.output
    assert not (tmp_path / "res").exists()
    r = invoke(
        "figure", "figure1", "--dry-run", "--executor", "dask", "--address", "tcp://127.0.0.1:1", "--out", str(tmp_path / "res")
    )
    assert r.exit_code == 0, r.output
    assert "figure1: 350 runs (300 curve runs, 50 for the dotted line)" in r.output
    assert "executor: dask, as many runs at once as the cluster at tcp://127.0.0.1:1 has workers" in r.output
    assert not (tmp_path / "res").exists()


def test_a_figure_whose_runs_all_exist_plans_no_run(tmp_path):
    """Planted bug: the plan of a figure with nothing to run named a worker to run it on."""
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
        "--eval-every",
        "500",
        "--from",
        str(root),
        "--out",
        str(tmp_path / "res"),
    )
    assert r.exit_code == 0, r.output
    assert "figure1: 7 runs (6 curve runs, 1 for the dotted line); 7 reused from --from, 0 to run" in r.output
    assert "executor: process, no run to start; nothing was run or written" in r.output
    assert not (tmp_path / "res").exists()


@pytest.mark.parametrize(
    "args,message",
    [
        (["--workers", "0"], "--workers must be positive"),
        (["--threads", "0"], "--threads must be positive"),
        (["--address", "tcp://h:1"], "--address needs --executor dask"),
        (["--preset", "huge"], "unknown preset 'huge'"),
        (["--device", "tpu"], "--device 'tpu' is not valid"),
        (["--eval-episodes", "0"], "--eval-episodes must be positive"),
    ],
)
def test_figure_checks_the_grid_options_as_run_does(tmp_path, args, message):
    """Planted bug: figure accepting an option run refuses (one check each, shared)."""
    for command in (["figure", "demo"], ["run", "--algos", "trpo"]):
        r = invoke(*command, *args, "--dry-run", "--out", str(tmp_path))
        assert r.exit_code == 2 and message in r.output, (command, r.output)


def test_a_long_grid_without_a_terminal_is_not_started(tmp_path):
    """Planted bugs: the estimate divided by --workers when fewer runs exist; 'start? [y/N]:
    aborted' with exit 1 when no terminal can answer."""
    r = invoke(
        "run", "--algos", "slbo", "--envs", "halfcheetah", "--steps", "1M", "--workers", "10000", "--out", str(tmp_path / "res")
    )
    assert r.exit_code == 2, r.output
    assert "on 1 worker(s)" in r.output and "not started" in r.output and "pass --yes" in r.output
    assert not (tmp_path / "res").exists()


def test_panels_in_the_papers_order_and_colours_by_algorithm():
    """Planted bugs: alphabetical panels; a variant switching every curve to a generic palette."""
    from harness.tasks import PAPER_TASKS

    assert list(plots.PAPER_ORDER) == PAPER_TASKS
    assert plots.paper_order(["walker2d", "point", "swimmer", "ant"]) == ["swimmer", "ant", "walker2d", "point"]
    styles = plots.styles_for([("slbo", "slbo"), ("slbo H=2", "slbo"), ("trpo", "trpo")])
    assert styles["trpo"] == (plots.ALGO_COLOURS["trpo"], "-")
    assert styles["slbo"][1] != styles["slbo H=2"][1]  # variants: other line styles
    red = np.array([int(plots.ALGO_COLOURS["slbo"][i : i + 2], 16) for i in (1, 3, 5)])
    for lab in ("slbo", "slbo H=2"):  # shades of the algorithm's colour: the same hue
        rgb = np.array([int(styles[lab][0][i : i + 2], 16) for i in (1, 3, 5)])
        assert np.argmax(rgb) == np.argmax(red)
    assert plots._grid_shape(5) == (2, 3) and plots._grid_shape(2) == (1, 2)


def test_titles_say_seeds_and_band_truthfully():
    """Planted bug: "mean with ±1 std" over one seed."""
    assert "no band" in plots.describe({"slbo": 1}, "std", "stochastic", [10])
    assert "±1 std" not in plots.describe({"slbo": 1}, "std", "stochastic", [10])
    text = plots.describe({"slbo": 3, "trpo": 3}, "std", "deterministic", [10])
    assert text == "3 seeds per curve; mean over seeds with ±1 sample std; evaluation: mean action, 10 episodes"
    assert "seeds per curve: slbo 3, trpo 1" in plots.describe({"slbo": 3, "trpo": 1}, "se", "stochastic", [5])
    # a curve with 3 seeds on some panels and 1 on others says so (the most alone overstated it)
    text = plots.describe({"slbo": 3, "mb-trpo": (1, 3)}, "std", "stochastic", [10])
    assert "slbo 3, mb-trpo 1-3 (by task)" in text and "curves of one seed: no band" in text


def test_legends_say_each_curve_s_seeds_where_the_curves_differ():
    """Planted bugs that fail it: the legend silent when one curve has fewer seeds than another; a
    curve with seeds that differ by panel shown with its most alone; seeds on every legend of a
    figure whose curves all have the same (clutter)."""
    assert plots.legend_labels(["slbo", "trpo"], {"slbo": (3, 3), "trpo": (3, 3)}) == ["slbo", "trpo"]
    assert plots.legend_labels(["slbo", "trpo", "TRPO at 8M"], {"slbo": (3, 3), "trpo": (1, 1)}) == [
        "slbo (n=3)",
        "trpo (n=1)",
        "TRPO at 8M",
    ]
    assert plots.legend_labels(["slbo"], {"slbo": (1, 3)}) == ["slbo (n=1-3)"]


def test_performance_profile_by_hand():
    """Planted bug: >= instead of > (a run at tau counted above it)."""
    np.testing.assert_allclose(plots.performance_profile([0.0, 0.5, 1.0, 2.0], [0.0, 0.5, 1.5, 3.0]), [0.75, 0.5, 0.25, 0.0])


def test_plot_draws_a_dotted_line_from_another_folder(tmp_path):
    """Planted bug: --dotted ignored (no line) or drawn from the curves' own runs."""
    write_run(tmp_path / "r", "swimmer", "trpo", 0, [0, 5000], [0, 40])
    write_run(tmp_path / "long", "swimmer", "trpo", 0, [0, 40000], [0, 300])
    r = invoke("plot", str(tmp_path / "r"), "--out", str(tmp_path / "c"), "--dotted", str(tmp_path / "long"))
    assert r.exit_code == 0, r.output
    assert (tmp_path / "c.png").stat().st_size > 1000


def test_the_dotted_line_is_drawn_from_finished_runs_only(tmp_path):
    """Planted bug: an 800k run still at 400k putting TRPO-after-8x where it stopped (999 here)."""
    root = tmp_path / "r"
    for seed in range(2):  # the figure's protocol at 10k: every 500, 10 episodes; the dotted line's: 80k, every 4k
        write_run(root, "swimmer", "slbo", seed, [0, 5000, 10000], [0, 50, 100], eval_every=500, eval_episodes=10)
    write_run(root / "dotted", "swimmer", "trpo", 0, [0, 40000, 80000], [0, 100, 200], eval_every=4000, eval_episodes=10)
    write_run(root / "dotted", "swimmer", "trpo", 1, [0, 40000], [0, 999], budget=80000, eval_every=4000, eval_episodes=10)
    (root / "dotted/swimmer/trpo/seed1/status.json").write_text(json.dumps({"state": "interrupted"}))
    r = invoke(
        "figure",
        "figure1",
        "--draw-only",
        "--envs",
        "swimmer",
        "--budget",
        "10k",
        "--seeds",
        "2",
        "--eval-every",
        "500",
        "--out",
        str(tmp_path / "figs"),
        "--from",
        str(root),
    )
    assert r.exit_code == 0, r.output
    assert "the dotted line leaves out 1 run(s) that have not reached 80,000" in r.output
    claims_md = (tmp_path / "figs/figure1-10k/claims.md").read_text()
    assert "TRPO at 80,000 200 (n=1); ratio of means 0.50" in claims_md
    used = pd.read_csv(tmp_path / "figs/figure1-10k/runs.csv")
    assert sorted(used["role"]) == ["curve", "curve", "dotted line"]


def test_restating_a_page_s_std_keeps_its_text_and_leaves_what_no_run_gives():
    """scripts/restate_std.py on a page written with the population std. Planted bugs that fail
    it: the comma after a number eaten (`35, walker2d` read as the number `35,`); a published pair
    that no group of runs gives restated; the std scaled by n / (n - 1) instead of its root."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("restate_std", Path(__file__).parent.parent / "scripts" / "restate_std.py")
    restate_std = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(restate_std)
    rows = [(71.2, 35.0, 3), (450.0, 90.0, 3), (1609.1, 577.5, 3)]  # (mean, population std, seeds)
    page = "ant 71 ± 35, walker2d 450 ± 90, cheetah 1,609 ± 578; MBBL 2041 ± 933."
    text, changed, left = restate_std.restate(page, rows)
    # sample std = population std · √(3 / 2): 35 -> 42.9, 90 -> 110.2, 577.5 -> 707.3
    assert text == "ant 71 ± 43, walker2d 450 ± 110, cheetah 1,609 ± 707; MBBL 2041 ± 933."
    assert len(changed) == 3 and left == ["2041 ± 933"]


def test_a_figure_s_pdf_holds_no_creation_date(tmp_path):
    """The same runs draw the same bytes, PDF included, so a redrawn curated figure shows no change.
    Planted bug that fails it: the PDF saved with matplotlib's default metadata (a CreationDate)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(2, 2))
    fig.add_subplot().plot([0, 1], [0, 1])
    png, pdf = plots._save(fig, tmp_path / "f")
    assert b"/CreationDate" not in pdf.read_bytes() and png.stat().st_size > 0
    again = plots._save(fig, tmp_path / "g")[1]
    assert again.read_bytes() == pdf.read_bytes()
