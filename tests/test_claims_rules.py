"""The rules the claims and the aggregate figure rest on, by hand: the exact test and its level,
the seeds that would decide, the bootstrap interval of P(X > Y), the verdicts and headlines, and
the normaliser. Cases sit exactly at each threshold and on lopsided data, where `>` and `>=`, or
rounding up and down, give different answers."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from scipy import stats
from test_analysis import write_run

from harness.cli import main
from harness.reading import analysis, assemble, claims


def _plain_exact_test(x, y) -> tuple[float, float]:
    """The exact test's plain twin: every split of the pooled runs, P(X > Y) by a double loop."""
    pooled = list(x) + list(y)

    def p(a, b):
        return sum((u > v) + 0.5 * (u == v) for u in a for v in b) / (len(a) * len(b))

    observed = p(x, y)
    splits = [
        p([pooled[i] for i in idx], [pooled[i] for i in range(len(pooled)) if i not in idx])
        for idx in itertools.combinations(range(len(pooled)), len(x))
    ]
    return (sum(s >= observed - 1e-12 for s in splits) / len(splits), sum(s <= observed + 1e-12 for s in splits) / len(splits))


def test_exact_test_by_hand_at_its_smallest_p_and_on_lopsided_samples():
    """3 against 3, every pair one way: the one split of 20 that is as extreme, p = 1/20 exactly;
    8 of 9 pairs: 2 of 20 (p = 0.10); lopsided 1 against 4 and 5 against 2; ties; scipy's exact
    Mann-Whitney and a plain twin as references. Planted bugs that fail it: `>` for `>=` in
    counting the splits as extreme (p = 0 for a full separation); ties counted 0 instead of 1/2;
    the groups' sizes swapped (len(y) runs taken as X: lopsided cases differ)."""
    assert analysis.exact_test([3, 4, 5], [0, 1, 2]) == (0.05, 1.0)
    assert analysis.exact_test([0, 1, 2], [3, 4, 5]) == (1.0, 0.05)
    assert analysis.exact_test([2, 4, 5], [0, 1, 3]) == (pytest.approx(0.10), pytest.approx(0.95))
    assert analysis.exact_test([10], [0, 1, 2, 3]) == (pytest.approx(0.2), 1.0)  # 1 of the 5 splits
    assert analysis.exact_test([5, 6, 7, 8, 9], [0, 1]) == (pytest.approx(1 / 21), 1.0)
    for x, y in (([2, 7], [0, 1, 3, 9, 11]), ([4, 1, 8, 6], [5, 2, 3]), ([0.5], [0.1, 0.9, 0.3])):
        greater = stats.mannwhitneyu(x, y, alternative="greater", method="exact").pvalue
        less = stats.mannwhitneyu(x, y, alternative="less", method="exact").pvalue
        assert analysis.exact_test(x, y) == (pytest.approx(greater), pytest.approx(less))
    for x, y in (([1, 2, 2], [0, 2, 3]), ([1, 1], [1, 1, 0]), ([5, 5, 5], [5, 5, 5]), ([3, 1], [1, 1, 1, 2])):
        assert analysis.exact_test(x, y) == pytest.approx(_plain_exact_test(x, y))
    assert analysis.exact_test([5, 5, 5], [5, 5, 5]) == (1.0, 1.0)  # all tied: nothing is extreme


def test_a_comparison_exactly_at_the_level_decides():
    """p = 0.05 is the level itself (3 seeds against 3, all 9 pairs one way): ahead; p = 0.10 (8 of
    9) is not. Planted bugs that fail it: `<` for `<=` against the level; a two-sided p compared
    with it (3 against 3 could never decide); the sides swapped."""
    assert claims.compare(np.array([3.0, 4, 5]), np.array([0.0, 1, 2])).side == "ahead"
    assert claims.compare(np.array([0.0, 1, 2]), np.array([3.0, 4, 5])).side == "behind"
    assert claims.compare(np.array([2.0, 4, 5]), np.array([0.0, 1, 3])).side == "undecided"
    assert claims.Comparison(1.0, (1.0, 1.0), claims.LEVEL, 1.0).side == "ahead"
    assert claims.Comparison(0.9, (0.5, 1.0), claims.LEVEL * 1.01, 1.0).side == "undecided"


def test_seeds_to_decide_by_hand():
    """Noether's N = (z_0.95 + z_0.8)^2 / (3 (P - 1/2)^2) = 6.1826 / (3 (P - 1/2)^2) runs in all.
    P = 7/9: 26.71, 13.35 a method, so 14 (rounded up, not to the nearest); P = 2/9 the same (the
    effect's size, either way); P = 8/9: 13.63, so 7; P = 0.6: 206.1, so 104. The fewest seeds that
    can decide at 5% are 3 (1/C(6, 3) = 0.05 is the level itself). Planted bugs that fail it: round
    or int for ceil; `>=` for `>` in the fewest seeds' loop (4); Noether's 3 as 12 (the
    variance of one rank, not of P); the power term dropped."""
    assert analysis.seeds_to_decide(7 / 9, 0.05) == 14
    assert analysis.seeds_to_decide(2 / 9, 0.05) == 14
    assert analysis.seeds_to_decide(8 / 9, 0.05) == 7
    assert analysis.seeds_to_decide(0.6, 0.05) == 104
    assert analysis.seeds_to_decide(0.5, 0.05) is None
    assert analysis.seeds_to_decide(1.0, 0.05) == 3  # every pair one way: the fewest that can decide do
    assert analysis.fewest_seeds_deciding(0.05) == 3
    assert analysis.fewest_seeds_deciding(1 / 6) == 2  # 1/C(4, 2) = 1/6 exactly
    assert analysis.fewest_seeds_deciding(0.1) == 3


def test_the_interval_of_p_resamples_each_method_with_its_own_size():
    """One run against four, {0, 2, 2, 2}: P = 1/4; a resample of the four holds k zeros,
    Binomial(4, 1/4), so P is k/4 with P(k >= 3) = 0.051 and the 95% interval is (0, 0.75).
    Separated runs give (1, 1): nothing to resample across. Planted bugs that fail it: the four
    resampled with the one's size (P in {0, 1}: (0, 1)); both drawn from the pooled runs (the
    separated case straddles); the percentiles at 5 / 95 (the level ignored)."""
    assert analysis.probability_of_improvement_ci([np.array([1.0])], [np.array([0.0, 2, 2, 2])]) == (0.0, 0.75)
    assert analysis.probability_of_improvement_ci([np.array([5.0, 6])], [np.array([0.0, 1, 2])]) == (1.0, 1.0)
    low, high = analysis.probability_of_improvement_ci([np.array([2.0, 4, 5])], [np.array([0.0, 1, 3])])
    assert (low, high) == (5 / 9, 1.0)
    assert analysis.probability_of_improvement_ci([np.array([2.0, 4, 5])], [np.array([0.0, 1, 3])], level=0.8) == (7 / 9, 1.0)


def _claims_frame(finals: dict[str, list[float]], task: str = "swimmer", steps: int = 100_000) -> pd.DataFrame:
    """Runs whose curves rise linearly to `finals` (so curve mean = final / 2)."""
    rows = []
    for lab, values in finals.items():
        for seed, final in enumerate(values):
            for frac in (0.0, 0.5, 1.0):
                rows.append({"task": task, "label": lab, "seed": seed, "steps": int(steps * frac), "return_mean": final * frac})
    return pd.DataFrame(rows)


BEHIND = {"sac-v1": [10, 20, 30], "trpo": [5, 6, 7], "mb-trpo": [50, 60, 70]}


def _verdicts(df, budget=100_000, dotted=None, tasks=("swimmer",)):
    table, overall = claims.judge(df, "return_mean", budget, dotted, list(tasks))
    return (
        {
            (
                row.claim.split(":")[0] + (" faster" if "faster" in row.claim else " trpo" if "TRPO at 8M" in row.claim else ""),
                row.task,
            ): row.verdict
            for row in table.itertuples()
        },
        overall,
        table,
    )


def test_claim_1_verdicts_at_the_level_and_on_lopsided_samples():
    """All 9 pairs ahead of each baseline (p = 0.05, the level): supported. One pair of one baseline
    reversed (8 of 9, p = 0.10; its bootstrap interval (0.56, 1) clear of 1/2): inconclusive, 7
    seeds per method would decide it, because the verdict rests on the test, not the interval.
    Lopsided: 4 SLBO runs against 2 of a baseline cannot decide (smallest p 1/15 = 0.067), 5 against
    2 can (1/21 = 0.048). Planted bugs that fail it: a verdict from the bootstrap interval (the 8 of
    9 case supported); `<` for `<=` at the level; the seeds as the fewest over the undecided ones."""
    verdicts, _, table = _verdicts(_claims_frame({"slbo": [100, 110, 120], **BEHIND}))
    assert verdicts[("1 faster", "swimmer")] == "supported"
    one_reversed = {**BEHIND, "mb-trpo": [50, 60, 105]}  # 105 > SLBO's 100: 8 of 9 pairs
    verdicts, _, table = _verdicts(_claims_frame({"slbo": [100, 110, 120], **one_reversed}))
    assert verdicts[("1 faster", "swimmer")] == "inconclusive (about 7 seeds per method would decide it)"
    assert "P(SLBO>mb-trpo)=0.89 (95% CI 0.56-1.00; exact p=0.10)" in table["numbers"].iat[0]
    lopsided = {"sac-v1": [10, 20], "trpo": [5, 6, 7], "mb-trpo": [50, 60, 70]}
    verdicts, _, _ = _verdicts(_claims_frame({"slbo": [100, 110, 120, 130], **lopsided}))
    assert verdicts[("1 faster", "swimmer")].startswith("inconclusive")
    verdicts, _, _ = _verdicts(_claims_frame({"slbo": [100, 110, 120, 130, 140], **lopsided}))
    assert verdicts[("1 faster", "swimmer")] == "supported"
    two = {**BEHIND, "sac-v1": [10, 20, 105], "mb-trpo": [50, 60, 115]}  # 8 of 9 (7 seeds) and 7 of 9 (14)
    verdicts, _, _ = _verdicts(_claims_frame({"slbo": [100, 110, 120], **two}))
    assert verdicts[("1 faster", "swimmer")] == "inconclusive (about 14 seeds per method would decide it)"


def test_one_baseline_ahead_decides_how_many_seeds_would_contradict():
    """Humanoid's shape: one baseline ahead of SLBO in 7 of 9 pairs (P = 2/9, 14 seeds decide it)
    and one just behind (P = 5/9, 334 seeds): one baseline ahead is enough to contradict, so 14.
    All 9 pairs of one baseline ahead: contradicted. Planted bugs that fail it: the most seeds over
    every undecided comparison (334); contradicted only where every baseline is ahead of SLBO."""
    slbo = [100, 110, 120]
    split = {"sac-v1": [10, 20, 30], "trpo": [95, 105, 130], "mb-trpo": [105, 125, 130]}  # P = 5/9 and 2/9
    verdicts, _, _ = _verdicts(_claims_frame({"slbo": slbo, **split}))
    assert verdicts[("1 faster", "swimmer")] == "inconclusive (about 14 seeds per method would decide it)"
    verdicts, _, _ = _verdicts(_claims_frame({"slbo": slbo, **BEHIND, "mb-trpo": [200, 210, 220]}))
    assert verdicts[("1 faster", "swimmer")] == "contradicted"


def test_a_headline_is_never_stronger_than_its_rows():
    """Five tasks, 2 supported, 1 contradicted, 2 inconclusive: "mixed (2 supported, 1 contradicted,
    2 inconclusive)", and at 100k it says "scaled to 100,000 samples"; all supported: one word.
    Planted bugs that fail it: the old rule (contradicted where one task is); "supported" where
    most tasks are; the scaled note left out below the claim's budget (or written at 1M)."""
    shapes = {
        "swimmer": BEHIND,
        "halfcheetah": BEHIND,
        "ant": {**BEHIND, "mb-trpo": [200, 210, 220]},
        "walker2d": {**BEHIND, "mb-trpo": [50, 60, 105]},
        "humanoid": {**BEHIND, "trpo": [50, 60, 105]},
    }
    df = pd.concat([_claims_frame({"slbo": [100, 110, 120], **others}, task) for task, others in shapes.items()])
    _, overall, _ = _verdicts(df, tasks=shapes)
    assert overall["1 (faster)"] == (
        "mixed (2 supported, 1 contradicted, 2 inconclusive); scaled to 100,000 samples (the claim is at 1,000,000)"
    )
    assert claims.headline(["supported"] * 3) == "supported (3 of 3 tasks)"
    assert (
        claims.headline(["supported", "supported", "inconclusive (about 7 seeds per method would decide it)"])
        == "mixed (2 supported, 1 inconclusive)"
    )
    assert claims.headline(["not testable", "not testable"]) == "not testable"
    assert claims.headline(["supported", "not testable"]) == "mixed (1 supported, 1 not testable)"
    full = pd.concat([_claims_frame({"slbo": [100, 110, 120], **BEHIND}, t, steps=1_000_000) for t in shapes])
    _, overall, _ = _verdicts(full, budget=1_000_000, tasks=shapes)
    assert overall["1 (faster)"] == "supported (5 of 5 tasks)"


def test_slbo_at_1m_against_nine_tenths_of_trpo_at_8m():
    """SLBO at exactly 0.9 times TRPO's returns: ties (P = 1/2), not behind: inconclusive, no
    number of seeds decides it; 3 SLBO runs above 0.9 x 3 TRPO runs: supported; below:
    contradicted; against one TRPO run (3 against 1: smallest p 1/4) inconclusive. Planted bugs
    that fail it: 0.9 * TRPO in floating point (0.9 * 13 = 11.700000000000001 > 11.7: all behind,
    contradicted); the ratio of means against 0.9 without the test (the 1-run case supported)."""
    df = _claims_frame({"slbo": [11.7, 11.7, 11.7]}, steps=1_000_000)
    verdicts, _, _ = _verdicts(df, 1_000_000, {"swimmer": np.array([13.0, 13, 13])})
    assert verdicts[("1 trpo", "swimmer")] == ("inconclusive (P(SLBO>0.9 TRPO) at P = 0.50: no number of seeds decides it)")
    df = _claims_frame({"slbo": [95, 96, 97]}, steps=1_000_000)
    verdicts, overall, _ = _verdicts(df, 1_000_000, {"swimmer": np.array([100.0, 102, 104])})
    assert verdicts[("1 trpo", "swimmer")] == "supported"
    assert overall["1 (SLBO at 1M ≈ TRPO at 8M)"] == "supported (1 of 1 tasks)"
    verdicts, _, _ = _verdicts(df, 1_000_000, {"swimmer": np.array([110.0, 120, 130])})
    assert verdicts[("1 trpo", "swimmer")] == "contradicted"
    verdicts, _, _ = _verdicts(df, 1_000_000, {"swimmer": np.array([100.0])})
    # one TRPO run: said to decide nothing, with the seeds that would
    assert verdicts[("1 trpo", "swimmer")] == "inconclusive (one seed decides nothing; about 3 seeds per method would decide it)"
    verdicts, overall, _ = _verdicts(_claims_frame({"slbo": [95, 96, 97]}), 100_000, {"swimmer": np.array([100.0])})
    assert overall["1 (SLBO at 1M ≈ TRPO at 8M)"].endswith(
        "; scaled to 100,000 samples against TRPO at 800,000 (the claim is at 1,000,000)"
    )
    verdicts, _, _ = _verdicts(df, 1_000_000, None)
    assert verdicts[("1 trpo", "swimmer")] == "not testable"


def test_claim_2_counts_exactly_four_of_five():
    """Worse on exactly 4: supported; 3 worse and 1 undecided: inconclusive; 3 worse, 2 better:
    contradicted; an untested task could still be worse. Through `judge` on five tasks: worse
    where all 9 pairs are (p = 0.05), undecided at 8 of 9. Planted bugs that fail it: `>` for `>=`
    at four; undecided tasks left out of what could still be worse; 8 of 9 pairs counted worse."""
    assert claims.claim2(4, 0, 0) == "supported"
    assert claims.claim2(3, 1, 0) == "inconclusive"
    assert claims.claim2(3, 0, 0) == "contradicted"
    assert claims.claim2(3, 0, 1) == "inconclusive"
    tasks = ["swimmer", "halfcheetah", "ant", "walker2d", "humanoid"]
    mse = {t: [10, 20, 30] for t in tasks} | {"humanoid": [10, 20, 105]}  # 8 of 9 pairs worse there
    df = pd.concat([_claims_frame({"slbo": [100, 110, 120], "slbo-mse": mse[t]}, t) for t in tasks])
    verdicts, overall, _ = _verdicts(df, tasks=tasks)
    assert verdicts[("2", "humanoid")] == "undecided (about 7 seeds per method would decide it)"
    assert overall["2"] == (
        "supported (worse on 4 of 5 tasks, better on 0, undecided on 1; the claim needs 4); "
        "scaled to 100,000 samples (the claim is at 1,000,000)"
    )
    mse |= {"ant": [10, 20, 105]}
    df = pd.concat([_claims_frame({"slbo": [100, 110, 120], "slbo-mse": mse[t]}, t) for t in tasks])
    assert _verdicts(df, tasks=tasks)[1]["2"].startswith("inconclusive (worse on 3 of 5 tasks")
    one = _claims_frame({"slbo": [100, 110, 120], "slbo-mse": [10, 20, 30]})
    assert _verdicts(one)[1]["2"].startswith("not testable")  # one task: the claim is about four of five


def _at(values: dict[tuple[str, str], list[float]]) -> pd.DataFrame:
    return pd.DataFrame([{"task": t, "label": lab, "value": v} for (t, lab), vs in values.items() for v in vs])


def test_the_dotted_normaliser_and_a_task_without_dotted_runs():
    """swimmer: random 10, TRPO at the budget 30, TRPO after 8x 110: SLBO's 60 is 0.5 by the dotted
    normaliser and 2.5 by the same-budget one; a score below random's stays negative. halfcheetah
    has no dotted runs: left out of the dotted aggregate, by name, never given the same-budget 1.
    Planted bugs that fail it: the same-budget TRPO as the 1 where the dotted one is missing (the
    task kept); the normaliser's 0 at 0 instead of random's mean; scores clipped at 0."""
    at = _at(
        {
            ("swimmer", "random"): [8, 12],
            ("swimmer", "trpo"): [30],
            ("swimmer", "slbo"): [60, 0],
            ("halfcheetah", "random"): [0],
            ("halfcheetah", "trpo"): [50],
            ("halfcheetah", "slbo"): [100],
        }
    )
    tables = assemble.aggregate_tables(at, {"swimmer": 110.0}, 800_000, 100_000)
    scores, left_out, what = tables["dotted"]
    np.testing.assert_allclose(scores["slbo"][0], [0.5, -0.1])
    assert len(scores["slbo"]) == 1 and left_out == {"halfcheetah": "no TRPO run reached 800,000"}
    assert what.startswith("TRPO after 800,000 samples")
    scores, left_out, _ = tables["same-budget"]
    np.testing.assert_allclose(scores["slbo"][1], [2.5, -0.5])  # tasks sorted: halfcheetah (its 2.0) first
    np.testing.assert_allclose(scores["slbo"][0], [2.0])
    assert left_out == {}
    table = assemble.aggregate_table(tables, "dotted", {"slbo": "SLBO"}).set_index(["normaliser", "algorithm"])
    assert table.loc[("dotted", "SLBO"), "left_out"] == "halfcheetah: no TRPO run reached 800,000"
    assert table.loc[("dotted", "SLBO"), "tasks"] == 1 and bool(table.loc[("dotted", "SLBO"), "drawn"])
    assert table.loc[("same-budget", "SLBO"), "iqm"] == pytest.approx(np.mean([2.0, 2.5, -0.5]))  # int(0.75) = 0 cut


def _figure_runs(root, dotted_tasks):
    """slbo, trpo and random on two tasks at 10k (2 seeds; swimmer: slbo 100, trpo 50, random 0 at
    the end) and the dotted line's TRPO to 80k on `dotted_tasks` (200)."""
    for task in ("swimmer", "halfcheetah"):
        for seed in range(2):
            for algo, final in (("slbo", 100), ("trpo", 50), ("random", 0)):
                write_run(
                    root, task, algo, seed, [0, 5000, 10000], [0, final / 2, final + seed], eval_every=500, eval_episodes=10
                )
    for task in dotted_tasks:
        write_run(root / "dotted", task, "trpo", 0, [0, 40000, 80000], [0, 100, 200], eval_every=4000, eval_episodes=10)


@pytest.mark.heavy  # two figures drawn each (about 1.5 s)
@pytest.mark.parametrize("dotted_tasks", [("swimmer",), ()])
def test_the_figure_names_its_normaliser_and_what_it_leaves_out(tmp_path, dotted_tasks):
    """The aggregate table beside the figure, read back: by the dotted line's runs where a task has
    them (swimmer: slbo (100.5 - 0.5) / (200 - 0.5) = 0.501), halfcheetah left out and said so;
    without any dotted run, the same-budget normaliser, said so; `--normaliser same-budget` draws
    by it. Planted bugs that fail it: the option ignored; the fallback drawn without a word; the
    same-budget 1 used for a task without dotted runs."""
    _figure_runs(tmp_path / "r", dotted_tasks)
    args = [
        "figure",
        "figure1",
        "--draw-only",
        "--envs",
        "swimmer,halfcheetah",
        "--budget",
        "10k",
        "--seeds",
        "2",
        "--eval-every",
        "500",
        "--from",
        str(tmp_path / "r"),
    ]
    r = CliRunner().invoke(main, args + ["--out", str(tmp_path / "a")])
    assert r.exit_code == 0, r.output
    table = pd.read_csv(tmp_path / "a/figure1-10k/figure1_aggregate.csv").set_index(["normaliser", "algorithm"])
    drawn = table[table["drawn"]]
    if dotted_tasks:
        assert set(drawn.index.get_level_values(0)) == {"dotted"}
        assert drawn.loc[("dotted", "slbo"), "iqm"] == pytest.approx(100 / 199.5)
        assert drawn.loc[("dotted", "slbo"), "left_out"] == "halfcheetah: no TRPO run reached 80,000"
        assert "the aggregate figure leaves out halfcheetah (no TRPO run reached 80,000)" in r.output
    else:
        assert set(drawn.index.get_level_values(0)) == {"same-budget"}
        assert "the aggregate figure normalises by TRPO at 10,000 samples" in r.output
    assert table.loc[("same-budget", "slbo"), "iqm"] == pytest.approx(2.0)  # (100.5 - 0.5) / (50.5 - 0.5)
    r = CliRunner().invoke(main, args + ["--out", str(tmp_path / "b"), "--normaliser", "same-budget"])
    assert r.exit_code == 0, r.output
    table = pd.read_csv(tmp_path / "b/figure1-10k/figure1_aggregate.csv")
    assert set(table.loc[table["drawn"], "normaliser"]) == {"same-budget"}
    used = pd.read_csv(tmp_path / "b/figure1-10k/runs.csv")
    assert (used["role"] == "dotted line").sum() == len(dotted_tasks)
    assert json.loads((tmp_path / "r/swimmer/slbo/seed0/status.json").read_text())["state"] == "finished"


def test_the_numbers_beside_a_verdict_and_an_untested_task():
    """Curves rising linearly to 100, 110, 120 over evaluations at 0, 50k and 100k: their mean
    to 100k is 55, the budget's own evaluation included (27.5 without it); a baseline ahead
    shows the p of its side (0.05), not the other's (1.00); all-tied runs give the interval
    (0.5, 0.5); claim 2 with 3 tasks worse, 1 better and 1 without SLBO-MSE runs could still hold. Planted
    bugs that fail it (found surviving the fast tier before this test): the curve mean cut at
    `<` the budget; the ahead side's p shown for P < 1/2; ties counting 1 in the interval; an
    untested task not counted as possibly worse."""
    _, _, table = _verdicts(_claims_frame({"slbo": [100, 110, 120], **BEHIND, "mb-trpo": [200, 210, 220]}))
    numbers = table["numbers"].iat[0]
    assert numbers.startswith("curve mean to 100,000: SLBO 55 (n=3); ")
    assert "P(SLBO>mb-trpo)=0.00 (95% CI 0.00-0.00; exact p=0.05)" in numbers
    assert analysis.probability_of_improvement_ci([np.array([1.0, 1])], [np.array([1.0, 1, 1])]) == (0.5, 0.5)
    tasks = ["swimmer", "halfcheetah", "ant", "walker2d", "humanoid"]
    mse = {"swimmer": [10, 20, 30], "halfcheetah": [10, 20, 30], "ant": [10, 20, 30], "walker2d": [200, 210, 220]}
    df = pd.concat(
        [_claims_frame({"slbo": [100, 110, 120], "slbo-mse": v}, t) for t, v in mse.items()]
        + [_claims_frame({"slbo": [100, 110, 120]}, "humanoid")]
    )  # humanoid: no SLBO-MSE runs
    _, overall, _ = _verdicts(df, tasks=tasks)
    assert overall["2"].startswith("inconclusive (worse on 3 of 4 tasks, better on 1, undecided on 0")


def test_normalised_scores_anchor_at_random_s_mean_and_improvement_points_the_right_way():
    """Planted bugs that fail it: random's median as the 0 (lopsided random runs: mean 3, median 0);
    the improvement table's P(X > Y) written as P(Y > X)."""
    import pandas as pd

    from harness.reading import compare

    rows = [("t", "random", v) for v in (0.0, 0.0, 9.0)] + [("t", "trpo", v) for v in (13.0, 13.0, 13.0)]
    rows += [("t", "slbo", v) for v in (8.0, 8.0, 8.0)]
    at = pd.DataFrame(rows, columns=["task", "label", "value"])
    scores = compare.normalised_scores(at, "trpo")
    assert scores["trpo"][0].tolist() == [1.0, 1.0, 1.0]
    assert scores["slbo"][0] == pytest.approx([0.5, 0.5, 0.5])  # (8 - 3) / (13 - 3)
    _, pairs = compare.aggregate(scores)
    p = pairs.set_index(["algorithm", "versus"])["p_improvement"]
    assert p[("trpo", "slbo")] == 1.0 and p[("slbo", "trpo")] == 0.0


def test_a_reference_as_good_as_random_to_rounding_has_no_normalised_scores():
    """Planted bug that fails it: `hi == lo` where the two means differ only in their last bit
    (0.1 and 0.2 average to 0.15000000000000002): scores of 1e16 instead of a refusal."""
    import pandas as pd

    from harness.reading import compare

    at = pd.DataFrame([("t", "random", 0.1), ("t", "random", 0.2), ("t", "trpo", 0.15)], columns=["task", "label", "value"])
    assert "scores the same as random" in compare.normalised_scores(at, "trpo")


def test_the_sampled_exact_test_never_gives_p_zero():
    """Planted bug that fails it: the sampled branch (above EXACT_SPLITS splits) without the
    observed split counted in (`extra` 0): 12 runs all above 12 others give p = 0, a certainty no
    sample of splits can give. Its smallest p is 1 / (SAMPLED_SPLITS + 1)."""
    from harness.reading import analysis

    x, y = np.arange(12.0) + 100, np.arange(12.0)
    assert math.comb(24, 12) > analysis.EXACT_SPLITS  # the sampled branch
    ahead, behind = analysis.exact_test(x, y)
    assert ahead == pytest.approx(1 / (analysis.SAMPLED_SPLITS + 1)) and behind == 1.0
