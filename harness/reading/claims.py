"""The paper's claims 1 and 2, judged from results: per task, the numbers and a verdict with its
uncertainty.

1. At <= 1M samples SLBO learns faster than SAC, model-free TRPO and MB-TRPO on the five tasks,
   and at 1M reaches about what model-free TRPO reaches at 8M.
2. SLBO-MSE is clearly worse than SLBO on four of the five tasks.

"Learns faster" and "worse" are read from each run's learning curve up to the budget: its mean
return over the evaluations from 0 to the budget (the area under the curve, in return units), so
that a method that gets there sooner scores higher. Between two methods on a task the measure is
P(X > Y), the fraction of seed pairs in which X's run is ahead (ties 1/2), with its 95%
bootstrap interval (runs resampled within each method). The verdict rests on the exact
permutation test of P(X > Y) (p: its one-sided p-value in the direction of P): X is *ahead* where
p <= 0.05 that way, *behind* where p <= 0.05 the other way, *undecided* otherwise. With 3 seeds
against 3 the smallest p is 1/20 = 0.05: a comparison decides only when all 9 seed pairs agree
(8 of 9 gives p = 0.10), so 3 seeds can barely decide anything. The bootstrap interval is shown,
not used: resampling 3 runs cannot reach beyond them, so it is narrower than the evidence. An
inconclusive verdict says how many seeds per method would decide it at the observed P (Noether's
sample size for this test, one-sided 5%, 80% power; `harness.reading.analysis.seeds_to_decide`): for
claim 1, the fewest that decide one baseline ahead of SLBO where one is (that contradicts it),
else the most that any baseline needs (all must be behind SLBO).

Claim 1, per task: supported where SLBO is ahead of all three baselines, contradicted where it is
behind one of them, inconclusive otherwise. "About what TRPO reaches at 8M": SLBO's returns at the
budget against 0.9 times those of TRPO's runs after 8x the budget, by the same test: supported
where SLBO is ahead, contradicted where it is behind. Claim 2, per task: SLBO-MSE worse, better or
undecided; the claim is supported where it is worse on at least four tasks, contradicted where it
cannot be (worse, undecided and untested tasks together fewer than four). A headline is one word
only where every task's row says it, otherwise "mixed" with the count of each; judged at another
budget than the claim's (1M), it says so ("scaled to 100,000 samples"). Not testable: a method
has no runs on the task. Each comparison is at the 5% level on its own; over the fifteen of
claim 1 some decisions can be chance.
"""

from __future__ import annotations

import dataclasses
from fractions import Fraction

import numpy as np
import pandas as pd

from harness.reading import analysis

LEVEL = 0.05  # one-sided level of the exact test at which a comparison is decided
POWER = 0.8  # of the seeds-to-decide estimate
ABOUT = Fraction(9, 10)  # "about what TRPO reaches": at least this fraction of it (exact: a tie at it is a tie)
CLAIM_BUDGET = 1_000_000
BASELINES = ("sac-v1", "trpo", "mb-trpo")
# The same claim against today's SAC (automatic temperature), far stronger early than the paper's:
# judged beside it on the tasks where its runs exist.
TODAYS_BASELINES = ("sac", "trpo", "mb-trpo")
CLAIM2_TASKS = 4  # "worse on four of the five tasks"
_SLACK = 1e-12  # p-values are fractions of splits: one exactly at LEVEL decides


@dataclasses.dataclass(frozen=True)
class Comparison:
    """X's runs against Y's on one task: P(X > Y), its bootstrap interval and the exact test."""

    p: float
    ci: tuple[float, float]
    p_ahead: float  # one-sided p-value that X is ahead
    p_behind: float
    n: int = 0  # the fewer seeds of the two methods

    @property
    def side(self) -> str:
        if self.p_ahead <= LEVEL + _SLACK:
            return "ahead"
        if self.p_behind <= LEVEL + _SLACK:
            return "behind"
        return "undecided"

    @property
    def seeds(self) -> int | None:
        """Seeds per method that would decide it at the observed P (None: P = 1/2)."""
        return analysis.seeds_to_decide(self.p, LEVEL, POWER)

    def text(self, x: str, y: str) -> str:
        p_value = self.p_ahead if self.p >= 0.5 else self.p_behind
        shown = f"{p_value:.2f}" if p_value >= 0.01 else f"{p_value:.1g}"
        return f"P({x}>{y})={self.p:.2f} (95% CI {self.ci[0]:.2f}-{self.ci[1]:.2f}; exact p={shown})"


def compare(x: np.ndarray, y: np.ndarray) -> Comparison:
    p_ahead, p_behind = analysis.exact_test(x, y)
    return Comparison(
        analysis.probability_of_improvement([x], [y]),
        analysis.probability_of_improvement_ci([x], [y]),
        p_ahead,
        p_behind,
        min(len(np.ravel(x)), len(np.ravel(y))),
    )


def _to_decide(undecided: list[tuple[str, Comparison]]) -> str:
    """Seeds per method that would decide a verdict resting on the undecided comparisons, at their
    observed P: one of them behind decides it (the fewest seeds of those with P < 1/2); else every
    one must be ahead (the most seeds of them)."""
    one = "one seed decides nothing; " if any(c.n == 1 for _, c in undecided) else ""
    behind = [c.seeds for _, c in undecided if c.p < 0.5]
    flat = [name for name, c in undecided if c.seeds is None]
    if not behind and flat:
        return f"{one}{', '.join(flat)} at P = 0.50: no number of seeds decides it"
    n = min(behind) if behind else max(c.seeds for _, c in undecided)
    return f"{one}about {n} seeds per method would decide it"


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


def kind(verdict: str) -> str:
    """A row's verdict without its parenthesis: supported, contradicted, inconclusive, not testable."""
    return verdict.split(" (", 1)[0]


def headline(verdicts: list[str]) -> str:
    """One word only where every task's row says it; otherwise "mixed" with the count of each."""
    if not verdicts:
        return "not testable"
    kinds = [kind(v) for v in verdicts]
    order = ("supported", "contradicted", "inconclusive", "not testable")
    counts = {k: kinds.count(k) for k in order if k in kinds}
    counts.update({k: kinds.count(k) for k in kinds if k not in counts})
    if len(counts) == 1:
        only = kinds[0]
        return only if only == "not testable" else f"{only} ({len(kinds)} of {len(kinds)} tasks)"
    return "mixed (" + ", ".join(f"{n} {k}" for k, n in counts.items()) + ")"


def scaled(budget: int, against: str = "") -> str:
    """What a headline judged at another budget than the claim's says."""
    if budget == CLAIM_BUDGET:
        return ""
    verb = "scaled to" if budget < CLAIM_BUDGET else "judged at"
    return f"; {verb} {budget:,} samples{against} (the claim is at {CLAIM_BUDGET:,})"


def judge(
    df: pd.DataFrame, column: str, budget: int, dotted: dict[str, np.ndarray] | None, tasks: list[str]
) -> tuple[pd.DataFrame, dict[str, str]]:
    """(one row per claim and task: numbers and verdict, {claim: headline}). `dotted`: per task,
    the final returns of TRPO's runs after 8x the budget (one value per run)."""
    means = curve_means(df, column, budget)
    at = analysis.returns_at(df, column, budget)
    final = {k: g["value"].to_numpy() for k, g in at.groupby(["task", "label"])}
    rows: list[dict[str, str]] = []
    overall = {
        "1 (faster)": _claim1_faster(means, budget, tasks, rows),
        "1 (SLBO at 1M ≈ TRPO at 8M)": _claim1_about_trpo8x(final, dotted, budget, tasks, rows),
        "2": _claim2_mse_worse(means, budget, tasks, rows),
    }
    with_sac = [t for t in tasks if (t, "sac") in means]
    if with_sac:
        overall["1 (faster, against today's SAC)"] = _claim1_faster(means, budget, with_sac, rows, TODAYS_BASELINES)
    return pd.DataFrame(rows), overall


def _fmt(values: np.ndarray | None) -> str:
    return "-" if values is None or not len(values) else f"{values.mean():.0f} (n={len(values)})"


def _claim1_faster(means: dict, budget: int, tasks: list[str], rows: list, baselines=BASELINES) -> str:
    """Claim 1, first half, per task (rows) and its headline: SLBO's curve above every baseline's."""
    verdicts = []
    name = "1: SLBO learns faster than SAC, TRPO, MB-TRPO" + ("" if baselines == BASELINES else " (today's SAC)")
    for task in tasks:
        slbo = means.get((task, "slbo"))
        found = {b: means.get((task, b)) for b in baselines}
        missing = [b for b, other in found.items() if other is None]
        parts = [f"{b}: no runs" for b in missing]
        if slbo is None or missing:
            verdict = "not testable"
        else:
            comparisons = {b: compare(slbo, other) for b, other in found.items()}
            parts = [f"{b} {_fmt(found[b])}, {c.text('SLBO', b)}" for b, c in comparisons.items()]
            sides = [c.side for c in comparisons.values()]
            if "behind" in sides:
                verdict = "contradicted"
            elif all(s == "ahead" for s in sides):
                verdict = "supported"
            else:
                undecided = [(f"P(SLBO>{b})", c) for b, c in comparisons.items() if c.side == "undecided"]
                verdict = f"inconclusive ({_to_decide(undecided)})"
        verdicts.append(verdict)
        rows.append(
            {
                "claim": name,
                "task": task,
                "numbers": f"curve mean to {budget:,}: SLBO {_fmt(slbo)}; " + "; ".join(parts),
                "verdict": verdict,
            }
        )
    return headline(verdicts) + scaled(budget)


def _claim1_about_trpo8x(final: dict, dotted: dict | None, budget: int, tasks: list[str], rows: list) -> str:
    """Claim 1, second half: SLBO at the budget reaches about TRPO after 8x the budget."""
    verdicts = []
    for task in tasks:
        slbo, ref = final.get((task, "slbo")), (dotted or {}).get(task)
        ref = None if ref is None else np.asarray(ref, dtype=float).ravel()
        if slbo is None or ref is None or not len(ref):
            trpo = f" {_fmt(ref)}" if ref is not None and len(ref) else ": no runs"
            numbers, verdict = f"SLBO at {budget:,} {_fmt(slbo)}; TRPO at {8 * budget:,}{trpo}", "not testable"
        elif ref.mean() <= 0:
            numbers = f"SLBO at {budget:,} {_fmt(slbo)}; TRPO at {8 * budget:,} {_fmt(ref)}"
            verdict = "not testable (TRPO's mean return is not positive: no fraction of it to reach)"
        else:
            # SLBO x against ABOUT y as x * 10 against y * 9: 0.9 * 100 is not 90 in floating point
            c = compare(slbo * ABOUT.denominator, ref * ABOUT.numerator)
            about = f"{float(ABOUT):g} TRPO"
            numbers = (
                f"SLBO at {budget:,} {_fmt(slbo)}; TRPO at {8 * budget:,} {_fmt(ref)}; ratio of means "
                f"{slbo.mean() / ref.mean():.2f}; {c.text('SLBO', about)}"
            )
            verdict = {"ahead": "supported", "behind": "contradicted"}.get(
                c.side
            ) or f"inconclusive ({_to_decide([(f'P(SLBO>{about})', c)])})"
        verdicts.append(verdict)
        rows.append({"claim": "1: SLBO at 1M reaches about TRPO at 8M", "task": task, "numbers": numbers, "verdict": verdict})
    return headline(verdicts) + scaled(budget, f" against TRPO at {8 * budget:,}")


def _claim2_mse_worse(means: dict, budget: int, tasks: list[str], rows: list) -> str:
    """Claim 2: SLBO-MSE clearly worse than SLBO (on CLAIM2_TASKS of the tasks)."""
    worse = better = undecided = testable = 0
    for task in tasks:
        slbo, mse = means.get((task, "slbo")), means.get((task, "slbo-mse"))
        if slbo is None or mse is None:
            rows.append(
                {
                    "claim": "2: SLBO-MSE clearly worse than SLBO",
                    "task": task,
                    "numbers": f"SLBO {_fmt(slbo)}; SLBO-MSE {_fmt(mse)}",
                    "verdict": "not testable",
                }
            )
            continue
        testable += 1
        c = compare(slbo, mse)
        worse += c.side == "ahead"
        better += c.side == "behind"
        undecided += c.side == "undecided"
        verdict = {"ahead": "SLBO-MSE worse", "behind": "SLBO-MSE better"}.get(
            c.side
        ) or f"undecided ({_to_decide([('P(SLBO>SLBO-MSE)', c)])})"
        rows.append(
            {
                "claim": "2: SLBO-MSE clearly worse than SLBO",
                "task": task,
                "numbers": f"curve mean to {budget:,}: SLBO {_fmt(slbo)}; SLBO-MSE {_fmt(mse)}; {c.text('SLBO', 'SLBO-MSE')}",
                "verdict": verdict,
            }
        )
    counts = f"worse on {worse} of {testable} tasks, better on {better}, undecided on {undecided}; the claim needs {CLAIM2_TASKS}"
    if testable < CLAIM2_TASKS:
        return f"not testable ({counts})"
    return f"{claim2(worse, undecided, len(tasks) - testable)} ({counts})" + scaled(budget)


def claim2(worse: int, undecided: int, untested: int) -> str:
    """Supported where SLBO-MSE is worse on four tasks; contradicted where it cannot be."""
    if worse >= CLAIM2_TASKS:
        return "supported"
    return "inconclusive" if worse + undecided + untested >= CLAIM2_TASKS else "contradicted"


def markdown(table: pd.DataFrame, overall: dict[str, str], header: str) -> str:
    lines = ["# The paper's claims, judged from these runs\n", header, "", "| claim | verdict |", "|---|---|"]
    lines += [f"| {claim} | {verdict} |" for claim, verdict in overall.items()]
    lines += ["", table.to_markdown(index=False), "", __doc__.split("\n\n", 1)[1].strip(), ""]
    return "\n".join(lines)
