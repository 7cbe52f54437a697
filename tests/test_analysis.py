"""Figures, statistics and `harness compare` / `collect` on synthetic results."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from harness.cli import main
from harness.reading import analysis, plots
from harness.record.results import EVAL_COLUMNS, file_digest


def write_run(
    root: Path,
    task: str,
    algo: str,
    seed: int,
    steps,
    returns,
    variant: str = "",
    budget: int | None = None,
    eval_every: int = 1000,
    eval_episodes: int = 5,
) -> None:
    run = root / task / (algo + (f"@{variant}" if variant else "")) / f"seed{seed}"
    run.mkdir(parents=True)
    rows = [
        {
            "algo": algo,
            "task": task,
            "seed": seed,
            "variant": variant,
            "steps": s,
            "wall_time": 1.0 + s / 100,
            "return_mean": r,
            "return_std": 1.0,
            "det_return_mean": r + 1,
            "det_return_std": 1.0,
            "episodes": 5,
        }
        for s, r in zip(steps, returns)
    ]
    pd.DataFrame(rows, columns=EVAL_COLUMNS).to_csv(run / "eval.csv", index=False)
    _record(run, algo, task, seed, budget or max(steps), variant, eval_every, eval_episodes)


def _record(
    run: Path, algo: str, task: str, seed: int, budget: int, variant: str = "", eval_every: int = 1000, eval_episodes: int = 5
) -> None:
    """The config.json and status.json a finished run writes: its spec and result hash (readers
    pool by it), its state."""
    import json

    from harness.record.identity import RunSpec

    overrides = tuple(
        sorted((k, float(v) if "." in v else int(v)) for k, v in (kv.split("=") for kv in variant.split(",") if kv))
    )
    spec = RunSpec(algo, task, seed, max(budget, 1), overrides, eval_every, eval_episodes)
    (run / "config.json").write_text(json.dumps({"spec": spec.to_dict(), "hash": spec.result_hash()}))
    rows, digest = file_digest(run / "eval.csv")
    (run / "status.json").write_text(
        json.dumps({"state": "finished", "hash": spec.result_hash(), "eval_rows": rows, "eval_sha256": digest})
    )


@pytest.fixture
def synthetic(tmp_path):
    root = tmp_path / "a"
    for seed in range(3):
        for task in ("swimmer", "halfcheetah"):
            write_run(root, task, "random", seed, [0, 5000, 10000], [0.0 + seed, 0.5, 1.0 - seed])
            write_run(root, task, "trpo", seed, [0, 4000, 8000, 12000], [0, 10 + seed, 20, 30 + seed])
            # SAC evaluates at other steps and one seed stopped early (unequal length).
            steps = [0, 3000, 6000, 9000] if seed == 2 else [0, 3000, 6000, 9000, 12000]
            write_run(root, task, "sac", seed, steps, [0, 15, 30, 45, 60][: len(steps)], budget=12000)
    return root


def _band_at(ax, line, x: float) -> tuple[float, float]:
    """(low, high) at step x of the band drawn in `ax` in the colour of `line`."""
    import matplotlib.colors

    colour = matplotlib.colors.to_rgb(line.get_color())
    (band,) = [c for c in ax.collections if tuple(c.get_facecolor()[0][:3]) == pytest.approx(colour)]
    vertices = band.get_paths()[0].vertices
    ys = sorted({round(float(y), 9) for vx, y in vertices if vx == x})
    return ys[0], ys[-1]


@pytest.mark.heavy
def test_draw_unequal_runs_makes_png_and_pdf(synthetic, tmp_path, monkeypatch):
    """What is drawn, not only that files exist: each panel's mean line over the seeds (SAC's seed
    2 stopped early: its last step is the other two seeds' mean), the band of the kind asked, the
    dotted line. Planted bugs that fail it: the band always ±1 std; a curve drawn from one seed; an
    unequal run's missing steps read as 0."""
    df = analysis.load_evals([synthetic])
    drawn = []
    real_save = plots._save
    monkeypatch.setattr(plots, "_save", lambda fig, stem: (drawn.append(fig.axes), real_save(fig, stem))[1])
    # trpo at 4000 samples: seeds 10, 11, 12 -> mean 11; ±1 sample std (ddof 1) 1; ±1 se 1/√3
    # ci95: the mean of 3 draws from {10, 11, 12} is 10 or 12 with probability 1/27 each (> 2.5%).
    expected = {"std": (10.0, 12.0), "se": (11 - 0.57735, 11 + 0.57735), "ci95": (10.0, 12.0)}
    for band in ("std", "se", "ci95"):
        paths = plots.draw(
            df,
            ["swimmer", "halfcheetah"],
            [("trpo", "trpo"), ("sac", "sac")],
            "test",
            tmp_path / f"fig_{band}",
            band_kind=band,
            dotted={"swimmer": 40.0},
            dotted_label="ref",
        )
        assert [p.suffix for p in paths] == [".png", ".pdf"]
        assert all(p.stat().st_size > 1000 for p in paths)
        axes = drawn[-1]
        assert [ax.get_title() for ax in axes] == ["Swimmer", "Half Cheetah"]
        for ax in axes:
            lines = {line.get_label(): line for line in ax.get_lines()}
            trpo, sac = lines["trpo"], lines["sac"]
            assert dict(zip(trpo.get_xdata(), trpo.get_ydata()))[4000] == pytest.approx(11.0)
            assert dict(zip(sac.get_xdata(), sac.get_ydata()))[12000] == pytest.approx(60.0)  # 2 seeds
            assert dict(zip(sac.get_xdata(), sac.get_ydata()))[9000] == pytest.approx(45.0)
        assert [tuple(line.get_ydata()) for line in axes[0].get_lines() if line.get_label() == "ref"] == [(40.0, 40.0)]
        assert "ref" not in [line.get_label() for line in axes[1].get_lines()]
        trpo = next(line for line in axes[0].get_lines() if line.get_label() == "trpo")
        assert _band_at(axes[0], trpo, 4000) == pytest.approx(expected[band], abs=1e-5)


def test_band_by_hand():
    """Planted bugs that fail it: se without the √n; std with ddof 0 (the population std, some 20%
    tighter with 3 seeds than the sample std papers print); a "CI" that is (min, max) or the
    2.5/97.5 percentiles of the values instead of their bootstrap means; NaNs not dropped."""
    x = np.array([1.0, 2.0, 3.0, 4.0])
    std = np.sqrt(5 / 3)  # sample std (ddof 1): squared deviations 2.25 + 0.25 + 0.25 + 2.25 = 5, over n - 1 = 3
    assert analysis.band(x, "std") == pytest.approx((2.5 - std, 2.5 + std))
    assert analysis.band(x, "se") == pytest.approx((2.5 - std / 2, 2.5 + std / 2))  # / √n
    assert analysis.band(np.array([1.0, np.nan, 3.0, np.inf]), "std") == pytest.approx((2 - 2**0.5, 2 + 2**0.5))
    assert analysis.band(np.array([5.0]), "std") == (5.0, 5.0)  # one value: no band
    assert analysis.band(np.array([5.0]), "se") == (5.0, 5.0)
    # ci95 of the mean of ten values {0 x 5, 1 x 5}: the bootstrap mean is Binomial(10, 1/2) / 10,
    # P(<= 0.1) = 1.1%, P(<= 0.2) = 5.5%, P(<= 0.7) = 94.5%, P(<= 0.8) = 98.9%: the interval is (0.2, 0.8).
    assert analysis.band(np.repeat([0.0, 1.0], 5), "ci95") == pytest.approx((0.2, 0.8))
    assert np.isnan(analysis.band(np.array([np.nan]), "std")).all()
    with pytest.raises(ValueError, match="unknown band 'iqr'; valid: std, se, ci95"):
        analysis.band(x, "iqr")


def test_interpolation_onto_a_common_grid(synthetic):
    df = analysis.load_evals([synthetic])
    grid = analysis.on_grid(df[df["task"] == "swimmer"], "return_mean", np.array([0.0, 2000.0, 6000.0, 12000.0]))
    trpo0 = grid[(grid["label"] == "trpo") & (grid["seed"] == 0)]["value"].to_numpy()
    np.testing.assert_allclose(trpo0, [0, 5, 15, 30])  # linear between evaluations
    sac2 = grid[(grid["label"] == "sac") & (grid["seed"] == 2)]["value"].to_numpy()
    assert np.isnan(sac2[-1])  # beyond the steps this run reached: not extrapolated


def test_iqm_and_bootstrap_by_hand():
    """Exact bootstrap distributions, enumerated by hand. Planted bugs that fail it: a "CI" that is
    (min, max) of the resampled statistic; `level` ignored (always 95%); resampling the pooled runs
    instead of within each task; the IQM's trim off by one."""
    assert analysis.iqm(np.arange(1, 9)) == pytest.approx(4.5)  # mean of 3, 4, 5, 6
    assert analysis.iqm([1, 2, 3, 100]) == pytest.approx(2.5)  # the outlier is trimmed
    assert analysis.iqm(np.arange(10)) == pytest.approx(4.5)  # int(2.5) = 2 cut each end: mean of 2..7
    # One task, runs {0, 1, 2, 3}: all 256 resamples give the IQM's distribution, whose CDF at
    # 0, 0.5, 1, 1.5, 2, 2.5, 3 is 13, 43, 98, 158, 213, 243, 256 (/256). So the 80% interval (10th
    # and 90th percentiles) is (0.5, 2.5), the 50% interval (1, 2), the 95% one (0, 3).
    runs = [np.array([0.0, 1.0, 2.0, 3.0])]
    assert analysis.stratified_bootstrap_ci(runs, level=0.8) == (0.5, 2.5)
    assert analysis.stratified_bootstrap_ci(runs, level=0.5) == (1.0, 2.0)
    assert analysis.stratified_bootstrap_ci(runs) == (0.0, 3.0)
    # The mean of ten runs {0 x 5, 1 x 5} is Binomial(10, 1/2) / 10: its 95% interval is (0.2, 0.8).
    assert analysis.stratified_bootstrap_ci([np.repeat([0.0, 1.0], 5)], statistic=np.mean) == (0.2, 0.8)
    # Stratified: each task keeps its 4 runs in every resample, so 4 zeros and 4 tens always; pooled
    # resampling of the 8 would spread the IQM over [0, 10].
    assert analysis.stratified_bootstrap_ci([np.zeros(4), np.full(4, 10.0)]) == (5.0, 5.0)
    assert analysis.stratified_bootstrap_ci([np.full(4, 3.0), np.full(4, 3.0)]) == (3.0, 3.0)


def test_probability_of_improvement():
    lo, hi = [np.zeros(5), np.zeros(5)], [np.ones(5), np.ones(5)]
    assert analysis.probability_of_improvement(hi, lo) == 1.0
    assert analysis.probability_of_improvement(lo, hi) == 0.0
    assert analysis.probability_of_improvement(lo, lo) == 0.5


def test_iqm_trims_int_of_a_quarter_on_lopsided_data():
    """Lopsided, unsorted scores, where cutting int(n / 4), ceil(n / 4) or round(n / 4) from each
    end differ (on symmetric data such as 0..9 they do not): n = 10 cuts 2 (mean of 2..64: 21; 3
    would give 15); n = 7 cuts 1 (6.2; 2 would give 4.67); n = 3 cuts none. Planted bugs that fail
    it: ceil for int; round for int; the scores not sorted first."""
    assert analysis.iqm([1000, 0, 64, 1, 128, 2, 32, 4, 16, 8]) == pytest.approx(21.0)
    assert analysis.iqm([100, 16, 8, 4, 2, 1, 0]) == pytest.approx(6.2)
    assert analysis.iqm([10, 0, 1]) == pytest.approx(11 / 3)


def test_probability_of_improvement_counts_ties_half_and_averages_tasks():
    """Ties count 1/2: {1, 2} against {2, 3} is 0.5 / 4 = 0.125 (0 with ties as losses, 0.25 as
    wins); tasks of lopsided sizes are averaged, not pooled: 1 of 1 pair on one task and 0 of 6 on
    the other give 0.5 (pooling the pairs: 1/7). Planted bugs that fail it: ties as 0 or 1; the
    pairs of all tasks pooled; `>=` for `>`."""
    assert analysis.probability_of_improvement([[1, 2]], [[2, 3]]) == 0.125
    assert analysis.probability_of_improvement([[1], [0, 0, 0]], [[0], [1, 1]]) == 0.5
    assert analysis.probability_of_improvement([[2, 3]], [[1, 2]]) == 0.875


def test_stratified_bootstrap_keeps_each_tasks_own_size():
    """One run on one task (always 4) and four {0, 0, 0, 8} on another: the mean of the five is
    (4 + 8k) / 5 with k ~ Binomial(4, 1/4) eights, whose 2.5th and 97.5th percentiles are k = 0
    and k = 3 (P(k <= 2) = 0.949): (0.8, 5.6). Planted bugs that fail it: every task resampled with
    the first task's size; the runs pooled across tasks before resampling."""
    assert analysis.stratified_bootstrap_ci([np.array([4.0]), np.array([0.0, 0, 0, 8])], statistic=np.mean) == (
        pytest.approx(0.8),
        pytest.approx(5.6),
    )


def test_samples_to_reach_counts_a_return_exactly_at_the_threshold():
    """A run at exactly the threshold at 10 steps has reached it there (>=), not at 20; a run that
    never reaches it is NaN. Planted bugs that fail it: `>` for `>=`; the last step reaching it
    instead of the first."""
    df = pd.DataFrame(
        {"label": ["a"] * 3 + ["b"] * 3, "seed": [0] * 6, "steps": [0, 10, 20] * 2, "return_mean": [0, 5, 10, 0, 4, 4.9]}
    )
    reached = analysis.samples_to_reach(df, "return_mean", 5.0)
    assert reached[("a", 0)] == 10.0 and np.isnan(reached[("b", 0)])
    assert analysis.samples_to_reach(df, "return_mean", 4.0)[("b", 0)] == 10.0


@pytest.mark.heavy
def test_compare_merges_two_directories(synthetic, tmp_path):
    other = tmp_path / "b"
    for seed in range(3):
        for task in ("swimmer", "halfcheetah"):
            write_run(other, task, "slbo", seed, [0, 6000, 12000], [0, 40, 80 + seed])
    r = CliRunner().invoke(main, ["compare", str(synthetic), str(other), "--out", str(tmp_path / "cmp")])
    assert r.exit_code == 0, r.output
    returns = pd.read_csv(tmp_path / "cmp" / "compare_returns.csv")
    assert set(returns["algorithm"]) == {"random", "trpo", "sac", "slbo"}
    assert returns["budget"].unique().tolist() == [9000]  # the last step every run reached
    agg = pd.read_csv(tmp_path / "cmp" / "compare_aggregate.csv").set_index("algorithm")
    assert agg.loc["slbo", "iqm"] > agg.loc["trpo", "iqm"] > agg.loc["random", "iqm"]
    improvement = pd.read_csv(tmp_path / "cmp" / "compare_improvement.csv")
    p = improvement[(improvement["algorithm"] == "slbo") & (improvement["versus"] == "random")]["p_improvement"]
    assert p.item() == 1.0
    assert (tmp_path / "cmp" / "compare.md").read_text().count("|") > 10


def test_collect_writes_one_tidy_csv(synthetic, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the default output: results/evaluations.csv, never the run tree
    r = CliRunner().invoke(main, ["collect", str(synthetic)])
    assert r.exit_code == 0, r.output
    assert not (synthetic / "evaluations.csv").exists()
    df = pd.read_csv(tmp_path / "results/evaluations.csv")
    assert df.groupby(["task", "algo", "seed"]).ngroups == 18
    assert set(df["state"]) == {"finished"} and df["hash"].str.fullmatch("[0-9a-f]{16}").all()


@pytest.mark.parametrize(
    "args,message",
    [
        (["compare", "{empty}"], "no results in"),
        (["compare", "{synthetic}", "--at", "1M"], "was not reached by any run"),
        (["collect", "{empty}"], "no results in"),
        (["plot", "{empty}", "--out", "{empty}/x"], "no results in"),
        (
            ["plot", "{synthetic}", "--out", "{empty}/x", "--envs", "ant"],
            "--envs: ant not in the results; found: halfcheetah, swimmer",
        ),
        (["figure", "figure2"], "unknown figure 'figure2'; valid: figure1"),
        (["figure", "multistep", "--envs", "cheetah"], "unknown task 'cheetah'; valid: point, swimmer"),
    ],
)
def test_bad_input_exits_2(synthetic, tmp_path, args, message):
    empty = tmp_path / "empty"
    empty.mkdir()
    args = [a.format(empty=empty, synthetic=synthetic) for a in args]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 2, r.output
    assert message in r.output and len(r.output.strip().splitlines()) == 1


@pytest.fixture
def drawn(monkeypatch):
    """The panels of every figure saved: [{title: {line label: {step: value}}}]."""
    figures = []
    real_save = plots._save

    def save(fig, stem):
        figures.append(
            {
                ax.get_title(): {line.get_label(): dict(zip(line.get_xdata(), line.get_ydata())) for line in ax.get_lines()}
                for ax in fig.axes
            }
        )
        return real_save(fig, stem)

    monkeypatch.setattr(plots, "_save", save)
    return figures


@pytest.mark.heavy
def test_plot_draws_the_runs_found(synthetic, tmp_path, drawn):
    """Planted bugs that fail it: --algos ignored (random drawn too); a task's panel left out; the
    curves' means over seeds wrong."""
    r = CliRunner().invoke(main, ["plot", str(synthetic), "--out", str(tmp_path / "curves"), "--algos", "sac,trpo"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "curves.png").stat().st_size > 1000 and (tmp_path / "curves.pdf").exists()
    (panels,) = drawn
    assert set(panels) == {"Swimmer", "Half Cheetah"}
    for lines in panels.values():
        assert set(lines) == {"sac", "trpo"}
        assert lines["trpo"][4000] == pytest.approx(11.0) and lines["sac"][12000] == pytest.approx(60.0)


def test_figure_draw_only_from_existing_runs(tmp_path, drawn):
    folder = tmp_path / "figure1-10k"
    for seed in range(2):
        for algo in ("slbo", "trpo", "sac"):
            write_run(folder, "swimmer", algo, seed, [0, 5000, 10000], [0, seed + 1, 3], eval_every=500, eval_episodes=10)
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
            str(tmp_path),
        ],
    )
    assert r.exit_code == 0, r.output
    assert (folder / "figure1.png").stat().st_size > 1000 and (folder / "figure1.pdf").exists()
    # Planted bug that fails it: a curve drawn from one seed (seeds 0, 1 give 1 and 2 at 5000 samples).
    swimmer = drawn[0]["Swimmer"]
    assert {"slbo", "trpo"} <= set(swimmer)  # (figure1 draws sac-v1, not sac)
    assert all(swimmer[algo][5000] == pytest.approx(1.5) for algo in ("slbo", "trpo"))


def test_a_figure_on_a_task_outside_its_own(tmp_path, drawn):
    # e.g. the multi-step ablation (ant, walker2d, humanoid in the paper) tried on halfcheetah
    folder = tmp_path / "multistep-10k"
    for h in (1, 2, 4, 8):
        write_run(
            folder,
            "halfcheetah",
            "slbo",
            0,
            [0, 5000, 10000],
            [0, h, 2 * h],
            variant=f"multi_step={h}",
            eval_every=500,
            eval_episodes=10,
        )
    r = CliRunner().invoke(
        main,
        [
            "figure",
            "multistep",
            "--draw-only",
            "--envs",
            "halfcheetah",
            "--budget",
            "10k",
            "--eval-every",
            "500",
            "--seeds",
            "1",
            "--out",
            str(tmp_path),
        ],
    )
    assert r.exit_code == 0, r.output
    assert (folder / "multistep.png").stat().st_size > 1000
    # Planted bug that fails it: the variants pooled into one curve (each H is its own: 2h at 10k).
    curves = drawn[0]["Half Cheetah"]
    assert sorted(line[10000] for line in curves.values() if 10000 in line) == [2, 4, 8, 16], curves


@pytest.mark.parametrize(
    "args,message",
    [
        (["compare", "{root}", "--at", "nan"], "--at 'nan' is not a finite number"),
        (["compare", "{root}", "--at", "-5"], "--at -5: budgets are sample counts >= 0"),
        (["compare", "{root}", "--out", "{file}"], "exists and is not a directory"),
        (["collect", "{root}", "--out", "{root}"], "is a directory; give a file path"),
        (["plot", "{root}", "--out", "{file}/curves"], "is a file, not a directory"),
    ],
)
def test_bad_compare_plot_collect_input_is_one_line(synthetic, tmp_path, args, message):
    """Bad input to compare, plot or collect is one `harness: error:` line, not a traceback, and
    leaves the results as they were."""
    (tmp_path / "afile").write_text("x")
    before = sorted(p for p in synthetic.rglob("*"))
    r = CliRunner().invoke(main, [a.format(root=synthetic, file=tmp_path / "afile") for a in args])
    assert r.exit_code == 2, r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("harness: error:") and message in lines[0], r.output
    assert sorted(p for p in synthetic.rglob("*")) == before and (tmp_path / "afile").read_text() == "x"


def test_compare_says_why_when_the_reference_has_no_runs(synthetic):
    from harness.reading import compare

    tables = compare.compare([str(synthetic)], None, "stochastic", "mb-trpo", None)
    for name in ("aggregate", "samples_to_reach"):
        assert isinstance(tables[name], str) and "no `mb-trpo` runs" in tables[name], tables[name]
        assert "random, sac" in tables[name] and "trpo" in tables[name]  # the labels that are there
    assert not isinstance(tables["returns"], str) and len(tables["returns"])


def _config(run: Path, spec, recorded: str) -> None:
    import json

    (run / "config.json").write_text(json.dumps({"spec": spec.to_dict(), "hash": recorded}))


def test_runs_of_an_older_task_version_are_labelled_superseded_not_pooled(tmp_path):
    # humanoid became rllab's simple humanoid (version 2): a run of version 1 is another task.
    import hashlib
    import json

    from harness.record.identity import RunSpec, superseded

    root = tmp_path / "r"
    for seed, version in ((0, 1), (1, 2)):
        write_run(root, "humanoid", "trpo", seed, [0, 5000], [10.0, 100.0 * version])
        spec = RunSpec("trpo", "humanoid", seed, 5000, (), 5000, 5)
        key = spec.result_key()
        assert key.pop("task_version") == 2
        v1 = hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()[:16]
        _config(root / "humanoid/trpo" / f"seed{seed}", spec, v1 if version == 1 else spec.result_hash())
    assert "humanoid version 1 (today 2)" in superseded(root / "humanoid/trpo/seed0")
    assert superseded(root / "humanoid/trpo/seed1") is None
    _config(root / "humanoid/trpo/seed1", RunSpec("trpo", "humanoid", 1, 5000, (), 5000, 5), "0123456789abcdef")
    assert superseded(root / "humanoid/trpo/seed1") is None  # a hash it cannot explain: not judged
    _config(
        root / "humanoid/trpo/seed1",
        RunSpec("trpo", "humanoid", 1, 5000, (), 5000, 5),
        RunSpec("trpo", "humanoid", 1, 5000, (), 5000, 5).result_hash(),
    )

    r = CliRunner().invoke(main, ["compare", str(root), "--out", str(tmp_path / "cmp")])
    assert r.exit_code == 0, r.output
    assert "1 run(s) below" in r.output and "labelled (superseded)" in r.output
    returns = pd.read_csv(tmp_path / "cmp" / "compare_returns.csv").set_index("algorithm")
    assert returns.loc["trpo", "mean"] == 200.0 and returns.loc["trpo", "seeds"] == 1  # not pooled
    assert returns.loc["trpo (superseded)", "mean"] == 100.0


def test_runs_of_an_older_algorithm_code_version_are_labelled_superseded(tmp_path):
    # TRPO's batches became the reference's columns (version 2) where episodes end early; on
    # halfcheetah the batches, and so its runs, are the same as before.
    import hashlib
    import json

    from harness.record.identity import RunSpec, superseded

    assert "algo_version" not in RunSpec("trpo", "halfcheetah", 0, 5000, (), 5000, 5).result_key()
    spec = RunSpec("trpo", "walker2d", 0, 5000, (), 5000, 5)
    key = spec.result_key()
    assert key.pop("algo_version") == 2
    v1 = hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()[:16]
    root = tmp_path / "r"
    write_run(root, "walker2d", "trpo", 0, [0, 5000], [10.0, 100.0])
    _config(root / "walker2d/trpo/seed0", spec, v1)
    assert "trpo's code version 1 on walker2d (today 2)" in superseded(root / "walker2d/trpo/seed0")
    _config(root / "walker2d/trpo/seed0", spec, spec.result_hash())
    assert superseded(root / "walker2d/trpo/seed0") is None


@pytest.mark.heavy
def test_a_curve_with_fewer_seeds_on_some_panels_says_so_in_the_title(synthetic, tmp_path, monkeypatch):
    """Planted bug: the title gave each curve its most seeds on any panel (trpo "3" where
    halfcheetah's panel drew one)."""
    df = analysis.load_evals([synthetic])
    df = df[~((df["task"] == "halfcheetah") & (df["algo"] == "trpo") & (df["seed"] != df["seed"].min()))]
    titles = []
    real_save = plots._save
    monkeypatch.setattr(plots, "_save", lambda fig, stem: (titles.append(fig._suptitle.get_text()), real_save(fig, stem))[1])
    plots.draw(df, ["swimmer", "halfcheetah"], [("trpo", "trpo"), ("sac", "sac")], "test", tmp_path / "fig")
    assert "trpo 1-3 (by task)" in titles[-1] and "curves of one seed: no band" in titles[-1], titles[-1]


def test_five_panels_are_three_above_and_two_centred_below():
    """Planted bug that fails it: the short row left-aligned (an empty slot at its right)."""
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(10.8, 6.6))
    try:
        axes = plots._panels(fig, 5, 2, 3)
        boxes = [ax.get_position() for ax in axes]
        assert len({round(b.y0, 6) for b in boxes[:3]}) == 1 and boxes[3].y0 < boxes[0].y0
        above = (boxes[0].x0 + boxes[2].x1) / 2
        below = (boxes[3].x0 + boxes[4].x1) / 2
        assert below == pytest.approx(above, abs=1e-6)
        assert boxes[3].width == pytest.approx(boxes[0].width)
    finally:
        plt.close(fig)


def test_a_long_title_line_wraps_between_curves_never_inside_one():
    text = plots.describe({f"variant {i} of an algorithm": (1, 3) for i in range(8)}, "std", "stochastic", [10])
    wrapped = plots._wrap(text, 80)
    lines = wrapped.split("\n")
    assert len(lines) > 1 and all(len(line) <= 80 for line in lines)
    assert wrapped.replace("\n", " ") == text
    for i in range(8):  # each curve's name and seed range on one line
        assert sum(f"variant {i} of an algorithm 1-3 (by task)" in line for line in lines) == 1


def test_a_scaled_figures_title_counts_its_seeds_in_words():
    from harness.record import figures

    spec = figures.FIGURES["figure1"]
    assert figures.title(spec, spec.budget, spec.seeds, spec.tasks) == spec.title
    one = figures.title(spec, 100_000, 1, spec.tasks)
    assert "100,000 samples, 1 seed; full figure: 1,000,000 samples, 10 seeds)" in one, one
    assert "3 seeds;" in figures.title(spec, 100_000, 3, spec.tasks)


def test_a_figure_names_the_cells_it_has_no_finished_runs_for(tmp_path, monkeypatch):
    """Drawn from what exists: the missing cells (no runs, or runs short of the budget) are named in
    the figure's caption, in claims.md and on stderr. Planted bugs that fail it: a curve with no
    runs left out silently; an unfinished run's cell counted as there."""
    captions = []
    real = plots.draw
    monkeypatch.setattr(
        plots, "draw", lambda df, order, curves, title, *a, **k: captions.append(title) or real(df, order, curves, title, *a, **k)
    )
    folder = tmp_path / "figure1-10k"
    write_run(folder, "swimmer", "slbo", 0, [0, 5000, 10000], [0, 1, 3], eval_every=500, eval_episodes=10)
    write_run(folder, "swimmer", "trpo", 0, [0, 5000], [0, 1], budget=10000, eval_every=500, eval_episodes=10)  # on its way
    args = ["figure", "figure1", "--draw-only", "--envs", "swimmer", "--budget", "10k", "--eval-every", "500"]
    r = CliRunner().invoke(main, [*args, "--seeds", "1", "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    (caption,) = captions
    for said in (caption, (folder / "claims.md").read_text(), r.output):
        assert "slbo-mse: no runs on swimmer" in said and "trpo: unfinished on swimmer (at 5,000)" in said, said
        assert "slbo: " not in said.split("not drawn yet")[-1].split("without finished runs")[-1], said


def test_claim_1_is_judged_against_today_s_sac_too_where_its_runs_exist(tmp_path):
    """Figure 1's claims add a row against `sac` (the later SAC) beside `sac-v1`'s wherever `sac`
    runs of the figure's protocol lie in its folder; the figure does not draw them. Planted bugs
    that fail it: the `sac` runs ignored (no such row); drawn as a curve."""
    folder = tmp_path / "figure1-10k"
    for algo, end in (("slbo", 9), ("slbo-mse", 5), ("mb-trpo", 4), ("trpo", 3), ("sac-v1", 2), ("sac", 8)):
        write_run(folder, "swimmer", algo, 0, [0, 5000, 10000], [0, end / 2, end], eval_every=500, eval_episodes=10)
    args = ["figure", "figure1", "--draw-only", "--envs", "swimmer", "--budget", "10k", "--eval-every", "500"]
    r = CliRunner().invoke(main, [*args, "--seeds", "1", "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    claims_md = (folder / "claims.md").read_text()
    assert (
        "1 (faster, against today's SAC)" in claims_md and "SLBO learns faster than SAC, TRPO, MB-TRPO (today's SAC)" in claims_md
    )
    assert "sac: no runs" not in claims_md
    used = pd.read_csv(folder / "runs.csv")
    assert "sac" not in set(used["algo"]), used
