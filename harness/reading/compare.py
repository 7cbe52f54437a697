"""`harness compare`: which algorithm is better, by how much, and how sure we are.

Per task and algorithm: return at chosen budgets (mean, sample std and standard error over seeds), samples
needed to reach a return, wall time per run. Across tasks: scores normalised between `random`
(0) and a reference algorithm (1), their IQM with a stratified-bootstrap 95% CI, and the
probability that one algorithm improves on another.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd

from harness.reading import analysis
from harness.reading.analysis import NoResults
from harness.record import results


def per_task_table(df: pd.DataFrame, column: str, budgets: list[int]) -> pd.DataFrame:
    rows = []
    for budget in budgets:
        at = analysis.returns_at(df, column, budget)
        for (task, lab), g in at.groupby(["task", "label"]):
            v = g["value"].to_numpy()
            rows.append(
                {
                    "task": task,
                    "algorithm": lab,
                    "budget": budget,
                    "seeds": len(v),
                    "mean": v.mean(),
                    "std": v.std(ddof=1) if len(v) > 1 else np.nan,  # the sample std: one seed has none
                    "se": v.std(ddof=1) / np.sqrt(len(v)) if len(v) > 1 else np.nan,
                }
            )
    return pd.DataFrame(rows)


def wall_times(df: pd.DataFrame) -> pd.DataFrame:
    last = df.sort_values("steps").groupby(analysis.RUN_KEYS + ["label"]).tail(1)
    last = last.assign(samples_per_s=last["steps"] / last["wall_time"].clip(lower=1e-9))
    return (
        last.groupby(["task", "label"])
        .agg(runs=("seed", "count"), wall_time_s=("wall_time", "mean"), samples_per_s=("samples_per_s", "mean"))
        .reset_index()
        .rename(columns={"label": "algorithm"})
    )


def normalised_scores(at: pd.DataFrame, reference: str) -> dict[str, list[np.ndarray]] | str:
    """Per algorithm, per task, (score − random) / (reference − random) of every run; or why not."""
    tasks = sorted(at["task"].unique())
    out: dict[str, list[np.ndarray]] = {}
    for task in tasks:
        t = at[at["task"] == task]
        if "random" not in set(t["label"]):
            return f"no `random` runs on {task} to anchor normalised scores (add --algos random to the grid)"
        if reference not in set(t["label"]):
            return (
                f"no `{reference}` runs on {task} for the normalised score's 1 (labels there: "
                f"{', '.join(sorted(set(t['label'])))}; choose --reference)"
            )
        lo = t.loc[t["label"] == "random", "value"].mean()
        hi = t.loc[t["label"] == reference, "value"].mean()
        if np.isclose(hi, lo):
            return f"{reference} scores the same as random on {task}; normalised scores are undefined"
        for lab, g in t.groupby("label"):
            out.setdefault(lab, []).append((g["value"].to_numpy() - lo) / (hi - lo))
    return {lab: s for lab, s in out.items() if len(s) == len(tasks)}


def aggregate(scores: dict[str, list[np.ndarray]]) -> tuple[pd.DataFrame, pd.DataFrame]:
    agg = []
    for lab, by_task in scores.items():
        low, high = analysis.stratified_bootstrap_ci(by_task)
        agg.append(
            {
                "algorithm": lab,
                "iqm": analysis.iqm(np.concatenate(by_task)),
                "ci_low": low,
                "ci_high": high,
                "tasks": len(by_task),
                "runs": sum(len(s) for s in by_task),
            }
        )
    pairs = []
    labs = sorted(scores)
    for x in labs:
        for y in labs:
            if x != y:
                pairs.append(
                    {"algorithm": x, "versus": y, "p_improvement": analysis.probability_of_improvement(scores[x], scores[y])}
                )
    return pd.DataFrame(agg).sort_values("iqm", ascending=False), pd.DataFrame(pairs)


def reach_table(df: pd.DataFrame, column: str, thresholds: dict[str, float]) -> pd.DataFrame:
    rows = []
    for task, threshold in thresholds.items():
        steps = analysis.samples_to_reach(df[df["task"] == task], column, threshold)
        for lab, s in steps.groupby(level="label"):
            v = s.to_numpy()
            rows.append(
                {
                    "task": task,
                    "algorithm": lab,
                    "threshold": threshold,
                    "reached": f"{np.isfinite(v).sum()}/{len(v)}",
                    "median_samples": float(np.nanmedian(v)) if np.isfinite(v).any() else np.nan,
                }
            )
    return pd.DataFrame(rows)


def compare(
    dirs: list[str],
    budgets: list[int] | None,
    mode: str,
    reference: str,
    reach: dict[str, float] | None,
    on_skip: Callable[[str], None] | None = None,
    judge: Callable[[Path], object] | None = None,
) -> dict[str, pd.DataFrame | str]:
    """The tables of the runs below `dirs` (see `analysis.load_evals` for which runs count). The
    reference is the label `reference`, or, where no run has it, the one label of its algorithm
    there is (`trpo@tiny` for `trpo`), said through `on_skip`."""
    df = analysis.load_evals(dirs, on_skip, judge)
    picked = pick_reference(set(df["label"]), reference)
    if picked != reference and on_skip is not None:
        on_skip(
            f"the reference (the normalised score's 1) is {picked}, the one {reference} run label here (--reference to choose)"
        )
    return tables(df, budgets, mode, picked, reach)


def pick_reference(labels: set[str], reference: str) -> str:
    """`reference` where a run has that label, else the one label of the algorithm `reference`
    (labels `ALGO@SETTINGS`), else `reference` (the tables then say it has no runs)."""
    if reference in labels:
        return reference
    like = sorted(label for label in labels if label.split("@", 1)[0] == reference)
    return like[0] if len(like) == 1 else reference


def tables(
    df: pd.DataFrame, budgets: list[int] | None, mode: str, reference: str, reach: dict[str, float] | None
) -> dict[str, pd.DataFrame | str]:
    """Per-task returns at `budgets` (default: the last step every finished run reached), the
    aggregate of normalised scores, samples to reach a return, wall times."""
    column = analysis.MODES[mode]
    reached = int(df["steps"].max())
    if budgets:
        too_far = [b for b in budgets if b > reached]
        if too_far:
            raise NoResults(f"budget {too_far[0]} was not reached by any run (the longest run reached {reached})")
    else:
        budgets = [analysis.last_common_step(df)]
    out: dict[str, pd.DataFrame | str] = {"returns": per_task_table(df, column, budgets)}
    at = analysis.returns_at(df, column, budgets[-1])
    scores = normalised_scores(at, reference)
    if isinstance(scores, str):
        out["aggregate"] = scores
    elif not scores:
        out["aggregate"] = f"no algorithm has runs on every task at {budgets[-1]} samples"
    else:
        out["aggregate"], out["improvement"] = aggregate(scores)
    if reach is None:  # default: the reference algorithm's mean final return per task
        ref = at[at["label"] == reference].groupby("task")["value"].mean()
        reach = ref.to_dict()
        if not reach:
            out["samples_to_reach"] = (
                f"no `{reference}` runs at {budgets[-1]} samples to set the returns to "
                f"reach (labels here: {', '.join(sorted(at['label'].unique()))}); "
                "choose --reference or give --reach TASK=RETURN"
            )
    if reach:
        out["samples_to_reach"] = reach_table(df, column, reach)
    out["wall_time"] = wall_times(df)
    return out


TABLES = ("returns", "aggregate", "improvement", "samples_to_reach", "wall_time")
# What a table's statistics are, said above it in compare.md.
STATS_NOTES = {
    "returns": "std: the sample standard deviation over seeds (ddof 1); se: the standard error, std / √seeds; "
    "one seed has neither."
}

# Every file `write` may write (checked before anything is: none may be a link).
OUTPUT_FILES = tuple(f"compare_{name}.csv" for name in TABLES) + ("compare.md",)


def write(tables: dict[str, pd.DataFrame | str], out_dir: Path) -> list[Path]:
    """compare_<table>.csv and compare.md in `out_dir`, each through a temp file renamed over it,
    so a full disk leaves no partial file."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths, md = [], []
    for name, table in tables.items():
        md.append(f"## {name.replace('_', ' ')}\n")
        if name in STATS_NOTES:
            md.append(f"{STATS_NOTES[name]}\n")
        if isinstance(table, str):
            md.append(f"_{table}_\n")
            continue
        path = out_dir / f"compare_{name}.csv"
        with results.atomic_file(path, newline="") as f:
            table.to_csv(f, index=False)
        paths.append(path)
        md.append(table.to_markdown(index=False, floatfmt=".4g"))
        md.append("")
    md_path = out_dir / "compare.md"
    with results.atomic_file(md_path) as f:
        f.write("\n".join(md) + "\n")
    return paths + [md_path]


def format_terminal(tables: dict[str, pd.DataFrame | str]) -> str:
    parts = []
    for name, table in tables.items():
        parts.append(f"== {name.replace('_', ' ')} ==")
        if name in STATS_NOTES and not isinstance(table, str):
            parts.append(STATS_NOTES[name])
        parts.append(table if isinstance(table, str) else table.to_string(index=False, float_format=lambda x: f"{x:.4g}"))
        parts.append("")
    return "\n".join(parts)
