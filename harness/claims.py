"""The paper's claims 1 and 2, judged from results: per task, the numbers and a verdict.

1. At <= 1M samples SLBO learns faster than SAC, model-free TRPO and MB-TRPO on the five tasks,
   and at 1M reaches about what model-free TRPO reaches at 8M.
2. SLBO-MSE is clearly worse than SLBO on four of the five tasks.

"Learns faster" and "worse" are read from each run's learning curve up to the budget: its mean
return over the evaluations from 0 to the budget (the area under the curve, in return units), so
that a method that gets there sooner scores higher. Between two methods on a task the measure is
P(X > Y), the fraction of seed pairs in which X's run is ahead (ties 1/2): X is *ahead* at
P >= 0.75 (with 3 seeds each, 7 of 9 pairs), *behind* at P <= 0.25, *undecided* between. "About
what TRPO reaches at 8M" is SLBO's mean return at 1M at least 0.9 times TRPO's mean final return
after 8x the samples. Verdicts: supported, contradicted, inconclusive (the seeds do not decide),
or not testable (a method has no runs, or the budget is not the claim's).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from harness import analysis

AHEAD = 0.75  # P(X > Y) from which X counts as ahead of Y (and Y behind at 1 - AHEAD)
ABOUT = 0.9  # "about what TRPO reaches": at least this fraction of it
CLAIM_BUDGET = 1_000_000
BASELINES = ("sac-v1", "trpo", "mb-trpo")


def curve_means(df: pd.DataFrame, column: str, budget: int) -> dict[tuple[str, str], np.ndarray]:
    """(task, label) -> per run, the mean return over the evaluations from 0 to `budget` (runs
    that reached it), interpolated onto the task's evaluation steps."""
    out = {}
    for task, task_df in df.groupby("task"):
        steps = np.unique(task_df["steps"].to_numpy(float))
        steps = steps[steps <= budget]
        grid = analysis.on_grid(task_df, column, steps)
        for lab, runs in grid.groupby("label"):
            wide = runs.pivot_table(index="steps", columns="seed", values="value", dropna=False)
            complete = wide.loc[:, wide.notna().all()]
            if complete.shape[1]:
                out[(task, lab)] = complete.to_numpy().mean(axis=0)
    return out


def _p(x: np.ndarray, y: np.ndarray) -> float:
    return analysis.probability_of_improvement([x], [y])


def _side(p: float) -> str:
    return "ahead" if p >= AHEAD else "behind" if p <= 1 - AHEAD else "undecided"


def judge(df: pd.DataFrame, column: str, budget: int, dotted: dict[str, float] | None,
          tasks: list[str]) -> tuple[pd.DataFrame, dict[str, str]]:
    """(one row per claim and task: numbers and verdict, {claim: overall verdict})."""
    means = curve_means(df, column, budget)
    at = analysis.returns_at(df, column, budget)
    final = {k: g["value"].to_numpy() for k, g in at.groupby(["task", "label"])}
    rows, overall = [], {}

    def fmt(values: np.ndarray | None) -> str:
        return "-" if values is None or not len(values) else f"{values.mean():.0f} (n={len(values)})"

    verdicts = []
    for task in tasks:
        slbo = means.get((task, "slbo"))
        sides, parts = [], []
        for b in BASELINES:
            other = means.get((task, b))
            if slbo is None or other is None:
                parts.append(f"{b}: no runs")
                sides.append("missing")
                continue
            p = _p(slbo, other)
            sides.append(_side(p))
            parts.append(f"{b} {other.mean():.0f}, P(SLBO>{b})={p:.2f}")
        if "missing" in sides:
            verdict = "not testable"
        elif "behind" in sides:
            verdict = "contradicted"
        elif all(s == "ahead" for s in sides):
            verdict = "supported"
        else:
            verdict = "inconclusive"
        verdicts.append(verdict)
        rows.append({"claim": "1: SLBO learns faster than SAC, TRPO, MB-TRPO", "task": task,
                     "numbers": f"curve mean to {budget:,}: SLBO {fmt(slbo)}; " + "; ".join(parts),
                     "verdict": verdict})
    overall["1 (faster)"] = _combine(verdicts)

    verdicts = []
    for task in tasks:
        slbo, ref = final.get((task, "slbo")), (dotted or {}).get(task)
        if slbo is None or ref is None or not np.isfinite(ref):
            numbers, verdict = f"SLBO at {budget:,} {fmt(slbo)}; TRPO at {8 * budget:,}: no runs", "not testable"
        else:
            ratio = slbo.mean() / ref if ref > 0 else np.nan
            numbers = (f"SLBO at {budget:,} {fmt(slbo)}; TRPO at {8 * budget:,} {ref:.0f}; "
                       f"ratio {ratio:.2f}" if np.isfinite(ratio) else f"TRPO's return {ref:.0f} is not positive")
            if budget != CLAIM_BUDGET:
                verdict = (f"not testable at this budget (the claim is at 1M); scaled: "
                           f"{'holds' if ratio >= ABOUT else 'does not hold'}")
            else:
                verdict = "supported" if ratio >= ABOUT else "contradicted"
        verdicts.append(verdict)
        rows.append({"claim": "1: SLBO at 1M reaches about TRPO at 8M", "task": task, "numbers": numbers,
                     "verdict": verdict})
    scaled = [v for v in verdicts if v.startswith("not testable at this budget")]
    overall["1 (SLBO at 1M ≈ TRPO at 8M)"] = (
        f"not testable at this budget (the claim is at 1M); scaled to {budget:,} vs {8 * budget:,}, it holds on "
        f"{sum(v.endswith(' holds') for v in scaled)} of {len(scaled)} tasks with runs"
        if scaled else _combine(verdicts))

    worse = undecided = testable = 0
    for task in tasks:
        slbo, mse = means.get((task, "slbo")), means.get((task, "slbo-mse"))
        if slbo is None or mse is None:
            rows.append({"claim": "2: SLBO-MSE clearly worse than SLBO", "task": task,
                         "numbers": f"SLBO {fmt(slbo)}; SLBO-MSE {fmt(mse)}", "verdict": "not testable"})
            continue
        testable += 1
        p = _p(slbo, mse)
        side = _side(p)
        worse += side == "ahead"
        undecided += side == "undecided"
        verdict = {"ahead": "SLBO-MSE worse", "behind": "SLBO-MSE better", "undecided": "undecided"}[side]
        rows.append({"claim": "2: SLBO-MSE clearly worse than SLBO", "task": task,
                     "numbers": f"curve mean to {budget:,}: SLBO {fmt(slbo)}; SLBO-MSE {fmt(mse)}; "
                                f"P(SLBO>SLBO-MSE)={p:.2f}", "verdict": verdict})
    overall["2"] = "not testable" if testable < 4 else _claim2(worse, undecided)
    overall["2"] += f" ({worse} of {testable} tasks worse, {undecided} undecided)"
    return pd.DataFrame(rows), overall


def _claim2(worse: int, undecided: int) -> str:
    if worse >= 4:
        return "supported"
    return "inconclusive" if worse + undecided >= 4 else "contradicted"


def _combine(verdicts: list[str]) -> str:
    if not verdicts or all(v == "not testable" for v in verdicts):
        return "not testable"
    if "contradicted" in verdicts:
        return "contradicted"
    if all(v == "supported" for v in verdicts):
        return "supported"
    if "not testable" in verdicts:
        return "not testable on every task"
    return "inconclusive"


def markdown(table: pd.DataFrame, overall: dict[str, str], header: str) -> str:
    lines = ["# The paper's claims, judged from these runs\n", header, "",
             "| claim | verdict |", "|---|---|"]
    lines += [f"| {claim} | {verdict} |" for claim, verdict in overall.items()]
    lines += ["", table.to_markdown(index=False), "", __doc__.split("\n\n", 1)[1].strip(), ""]
    return "\n".join(lines)
