"""Figures and readers checked by the values they draw or write, from several runs that disagree
(lopsided seeds, unequal lengths), so that a mean that is really a median or a maximum, a line at
the wrong value or a reader that keeps the wrong copy of a run fails.

Values are read back from the drawn matplotlib axes (the figure is not rendered) or from the tables
written beside the figure. Each test names the bugs that were planted (one at a time, by hand, then
put back) and made it fail."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from test_analysis import _band_at, _record

from harness.cli import main
from harness.reading import analysis, plots
from harness.record.results import EVAL_COLUMNS


def _run(root, task, algo, seed, steps, returns, walls=None, budget=None, eval_every=1000, eval_episodes=5, state="finished"):
    """A run as `harness run` leaves it: eval.csv (with the wall times given), config.json, status.json."""
    run = root / task / algo / f"seed{seed}"
    run.mkdir(parents=True)
    walls = walls or [1.0 + s / 100 for s in steps]
    rows = [
        {
            "algo": algo,
            "task": task,
            "seed": seed,
            "variant": "",
            "steps": s,
            "wall_time": w,
            "return_mean": r,
            "return_std": 1.0,
            "det_return_mean": r + 1,
            "det_return_std": 1.0,
            "episodes": eval_episodes,
        }
        for s, r, w in zip(steps, returns, walls)
    ]
    pd.DataFrame(rows, columns=EVAL_COLUMNS).to_csv(run / "eval.csv", index=False)
    _record(run, algo, task, seed, budget or max(steps), "", eval_every, eval_episodes)
    if state != "finished":
        status = json.loads((run / "status.json").read_text())
        (run / "status.json").write_text(json.dumps({**status, "state": state}))
    return run


@pytest.fixture
def lopsided(tmp_path):
    """trpo's three seeds at 1000 samples: 0, 1 and 8 (mean 3, median 1, max 8; seed 2 interpolated
    between its evaluations at 0 and 2000); on halfcheetah ten times those. sac: two seeds."""
    root = tmp_path / "runs"
    for task, k in (("swimmer", 1), ("halfcheetah", 10)):
        _run(root, task, "trpo", 0, [0, 1000, 2000], [0, 0, 3 * k])
        _run(root, task, "trpo", 1, [0, 1000, 2000], [0, 1 * k, 3 * k])
        _run(root, task, "trpo", 2, [0, 2000], [0, 16 * k])
        _run(root, task, "sac", 0, [0, 1000, 2000], [0, 10 * k, 20 * k])
        _run(root, task, "sac", 1, [0, 1000, 2000], [0, 30 * k, 60 * k])
    return root


@pytest.fixture
def axes(monkeypatch):
    """The axes of every figure `plots` would save (not rendered: nothing is written)."""
    drawn = []

    def save(fig, stem):
        drawn.append(fig.axes)
        return []

    monkeypatch.setattr(plots, "_save", save)
    return drawn


def _lines(ax) -> dict[str, dict[float, float]]:
    return {line.get_label(): dict(zip(line.get_xdata(), line.get_ydata())) for line in ax.get_lines()}


def test_a_learning_curve_is_the_mean_of_its_seeds_and_its_band_their_spread(lopsided, axes):
    """Per panel and curve, the mean over seeds at each step (trpo at 1000: (0 + 1 + 8) / 3 = 3;
    at 2000: 22 / 3) and the ±1 std band of those same values (sample std, ddof 1, of 0, 1, 8); a curve
    of two seeds has its band too; each panel's dotted line at its own task's value. Planted
    bugs that fail it: the median over seeds (1); the maximum (8); the band of the first step's
    values drawn at every step; no band below three seeds; the first panel's dotted value on every
    panel."""
    df = analysis.load_evals([lopsided])
    plots.draw(
        df,
        ["swimmer", "halfcheetah"],
        [("trpo", "trpo"), ("sac", "sac")],
        "t",
        lopsided / "fig",
        dotted={"swimmer": 40.0, "halfcheetah": 70.0},
        dotted_label="ref",
    )
    (panels,) = axes
    assert [ax.get_title() for ax in panels] == ["Swimmer", "Half Cheetah"]
    for ax, k in zip(panels, (1, 10)):
        lines = _lines(ax)
        assert lines["trpo"] == pytest.approx({0: 0.0, 1000: 3.0 * k, 2000: 22 / 3 * k})
        assert lines["sac"] == pytest.approx({0: 0.0, 1000: 20.0 * k, 2000: 40.0 * k})
        trpo = next(line for line in ax.get_lines() if line.get_label() == "trpo")
        std = 19**0.5 * k  # squared deviations from 3: 9 + 4 + 25 = 38, over n - 1 = 2
        assert _band_at(ax, trpo, 1000) == pytest.approx((3 * k - std, 3 * k + std), rel=1e-6)
        assert _band_at(ax, trpo, 2000) == pytest.approx(
            (22 / 3 * k - np.std([3, 3, 16], ddof=1) * k, 22 / 3 * k + np.std([3, 3, 16], ddof=1) * k), rel=1e-6
        )
        sac = next(line for line in ax.get_lines() if line.get_label() == "sac")
        half = 200**0.5 * k  # seeds 10 and 30: squared deviations 100 + 100 over n - 1 = 1
        assert _band_at(ax, sac, 1000) == pytest.approx((20.0 * k - half, 20.0 * k + half), rel=1e-6)
    assert [set(_lines(ax)["ref"].values()) for ax in panels] == [{40.0}, {70.0}]


def test_plot_draws_the_dotted_line_at_the_mean_final_return_of_its_runs(lopsided, tmp_path, axes):
    """`harness plot --dotted DIR` with two runs there that end at 100 and 300 (one passed 900 on
    its way): the line at 200 on every panel it has runs for. Planted bugs that fail it: the
    maximum of the final returns (300); each run's best evaluation instead of its last (600)."""
    dotted = tmp_path / "long"
    _run(dotted, "swimmer", "trpo", 0, [0, 4000, 8000], [0, 900, 100])
    _run(dotted, "swimmer", "trpo", 1, [0, 4000, 8000], [0, 50, 300])
    r = CliRunner().invoke(
        main, ["plot", str(lopsided), "--out", str(tmp_path / "c"), "--dotted", str(dotted), "--dotted-label", "ref"]
    )
    assert r.exit_code == 0, r.output
    (panels,) = axes
    by_title = {ax.get_title(): _lines(ax) for ax in panels}
    assert set(by_title["Swimmer"]["ref"].values()) == {200.0}
    assert "ref" not in by_title["Half Cheetah"]


def test_a_figure_draws_its_runs_dotted_line_and_lists_them_by_their_values(tmp_path, axes):
    """`figure figure1 --draw-only` on runs that disagree: slbo's seeds at 5000 are 1 and 4 (mean
    2.5); one trpo seed stopped at 5000 (interrupted) beside one at 10000; the dotted line's two
    finished runs end at 100 and 300 (200). runs.csv lists each run with the last step it reached.
    Planted bugs that fail it: the dotted line at the maximum final return (300); runs.csv's steps
    the first (0) or fewest of each run's steps."""
    root = tmp_path / "r"
    for seed, mid in ((0, 1), (1, 4)):
        _run(root, "swimmer", "slbo", seed, [0, 5000, 10000], [0, mid, 10], eval_every=500, eval_episodes=10)
    _run(root, "swimmer", "trpo", 0, [0, 5000, 10000], [0, 2, 6], eval_every=500, eval_episodes=10)
    _run(root, "swimmer", "trpo", 1, [0, 5000], [0, 8], budget=10000, eval_every=500, eval_episodes=10, state="interrupted")
    for seed, final in ((0, 100), (1, 300)):
        _run(
            root / "dotted",
            "swimmer",
            "trpo",
            seed,
            [0, 40000, 80000],
            [0, 900 - final, final],
            eval_every=4000,
            eval_episodes=10,
        )
    r = CliRunner().invoke(
        main,
        [
            "figure",
            "figure1",
            "--draw-only",
            "--envs",
            "swimmer",
            "--budget",
            "10k",
            "--eval-every",
            "500",
            "--seeds",
            "2",
            "--out",
            str(tmp_path / "figs"),
            "--from",
            str(root),
        ],
    )
    assert r.exit_code == 0, r.output
    lines = _lines(axes[0][0])
    assert lines["slbo"] == pytest.approx({0: 0.0, 5000: 2.5, 10000: 10.0})
    assert lines["trpo"] == pytest.approx({0: 0.0, 5000: 5.0, 10000: 6.0})  # seed 1 stops at 5000
    assert set(lines["TRPO (8x budget): mean final return of 2 runs"].values()) == {200.0}
    used = pd.read_csv(tmp_path / "figs/figure1-10k/runs.csv")
    steps = {(row.role, row.algo, row.seed): row.steps for row in used.itertuples()}
    assert steps == {
        ("curve", "slbo", 0): 10000,
        ("curve", "slbo", 1): 10000,
        ("curve", "trpo", 0): 10000,
        ("curve", "trpo", 1): 5000,
        ("dotted line", "trpo", 0): 80000,
        ("dotted line", "trpo", 1): 80000,
    }


def test_compare_tables_are_the_statistics_of_runs_that_disagree(tmp_path):
    """`harness compare --at 1000` on lopsided seeds: returns table mean 3, std (ddof 0) and se (ddof
    1 / √n) of 0, 1, 8; samples to reach 1 are 1000, 1000 and 2000 (median 1000); wall time the
    mean over runs of each run's last wall time (10, 20, 60: 30). Planted bugs that fail it: the
    median as the table's mean; a std with ddof 1; the wall time of each run's first row; the mean
    instead of the median of the samples to reach."""
    root = tmp_path / "runs"
    for task in ("swimmer", "halfcheetah"):
        _run(root, task, "trpo", 0, [0, 1000, 2000], [0, 0, 3], walls=[0, 5, 10])
        _run(root, task, "trpo", 1, [0, 1000, 2000], [0, 1, 3], walls=[0, 4, 20])
        _run(root, task, "trpo", 2, [0, 1000, 2000], [0, 8, 16], walls=[0, 30, 60])
        for seed in range(2):
            _run(root, task, "random", seed, [0, 1000, 2000], [0, 0.5 * seed, 0], walls=[0, 1, 2])
    r = CliRunner().invoke(main, ["compare", str(root), "--at", "1000", "--reach", "swimmer=1", "--out", str(tmp_path / "cmp")])
    assert r.exit_code == 0, r.output
    returns = pd.read_csv(tmp_path / "cmp/compare_returns.csv")
    row = returns[(returns["task"] == "swimmer") & (returns["algorithm"] == "trpo")].iloc[0]
    assert (row["seeds"], row["mean"]) == (3, pytest.approx(3.0))
    # the sample std of 0, 1, 8 (mean 3): squared deviations 9 + 4 + 25 = 38, over n - 1 = 2: √19
    assert row["std"] == pytest.approx(19**0.5) and row["se"] == pytest.approx(19**0.5 / 3**0.5)
    reach = pd.read_csv(tmp_path / "cmp/compare_samples_to_reach.csv")
    row = reach[reach["algorithm"] == "trpo"].iloc[0]
    assert row["reached"] == "3/3" and row["median_samples"] == 1000
    wall = pd.read_csv(tmp_path / "cmp/compare_wall_time.csv")
    row = wall[(wall["task"] == "swimmer") & (wall["algorithm"] == "trpo")].iloc[0]
    assert row["runs"] == 3 and row["wall_time_s"] == pytest.approx(30.0)
    assert row["samples_per_s"] == pytest.approx(np.mean([2000 / 10, 2000 / 20, 2000 / 60]))


def test_collect_writes_every_row_of_every_run_and_the_longer_copy_of_a_run_found_twice(tmp_path):
    """Three runs that disagree, one of them also copied elsewhere below the directory with fewer
    rows (a copy taken before it finished): collect's CSV holds each run's own rows, value by
    value, and the copy that reached the most steps. Planted bug that fails it: the copy that
    reached the fewest steps kept."""
    root = tmp_path / "runs"
    full = _run(root, "swimmer", "trpo", 0, [0, 1000, 2000], [0, 7, 9])
    _run(root, "swimmer", "trpo", 1, [0, 1000, 2000], [0, -3, 1])
    _run(root, "swimmer", "sac", 0, [0, 1000, 2000], [0, 40, 80])
    _run(root / "copy", "swimmer", "trpo", 0, [0, 1000], [0, 7], budget=2000, state="interrupted")
    out = tmp_path / "all.csv"
    r = CliRunner().invoke(main, ["collect", str(root), "--out", str(out)])
    assert r.exit_code == 0, r.output
    got = pd.read_csv(out)
    assert got["run_dir"].nunique() == 3 and str(full) in set(got["run_dir"])
    series = {
        (row.algo, row.seed): list(g["return_mean"])
        for row, g in ((g.iloc[0], g) for _, g in got.sort_values("steps").groupby("run_dir"))
    }
    assert series == {("trpo", 0): [0, 7, 9], ("trpo", 1): [0, -3, 1], ("sac", 0): [0, 40, 80]}
