"""Results as data: load evaluation CSVs, put runs on a common step grid, and the statistics.

No training imports: this module reads CSVs only (pandas + numpy).

Statistics (Agarwal et al. 2021, "Deep RL at the edge of the statistical precipice"):
- interquartile mean (IQM): the mean of the middle 50% of scores (25% trimmed from each end);
- stratified bootstrap: resample runs with replacement within each task, recompute, take the
  2.5 / 97.5 percentiles for a 95% confidence interval;
- probability of improvement P(X > Y): per task, the fraction of run pairs (x, y) with x > y
  (ties count 1/2), averaged over tasks.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Callable, Iterable

import numpy as np
import pandas as pd

from harness import results

RUN_KEYS = ["task", "algo", "variant", "seed"]
MODES = {"stochastic": "return_mean", "deterministic": "det_return_mean"}


class NoResults(ValueError):
    """A directory without results, or a request the results cannot answer (CLI: exit 2)."""


def label(algo: str, variant: str) -> str:
    return f"{algo} {variant}" if isinstance(variant, str) and variant else algo


NUMERIC_COLUMNS = ["seed", "steps", "wall_time", "return_mean", "return_std", "det_return_mean",
                   "det_return_std", "episodes"]


def read_eval(path: Path) -> tuple[pd.DataFrame | None, str | None]:
    """(one run's evaluation rows, None), or (None, why the file cannot be used). Strict: a damaged
    file is reported, never read as other numbers, and never crashes a whole comparison."""
    run_dir = path.parent
    status, _ = results.load_status(run_dir)
    problem = results.eval_problem(run_dir, status)
    if problem:
        return None, problem
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError:
        return None, f"{results.EVAL_CSV} is not text"
    except OSError as e:
        return None, f"{results.EVAL_CSV} is unreadable ({e.strerror})"
    rows = list(csv.reader(io.StringIO(text)))
    if not rows:
        return None, f"{results.EVAL_CSV} is empty"
    header = rows[0]
    missing = [c for c in results.EVAL_COLUMNS if c not in header]
    if missing:
        return None, f"{results.EVAL_CSV} lacks the column(s) {', '.join(missing)}"
    bad = [i + 2 for i, r in enumerate(rows[1:]) if len(r) != len(header)]
    if bad:
        return None, f"{results.EVAL_CSV} line {bad[0]} has another number of fields than its header"
    df = pd.read_csv(io.StringIO(text), dtype={"variant": str}, keep_default_na=False)
    try:
        for c in NUMERIC_COLUMNS:
            df[c] = pd.to_numeric(df[c])
    except (ValueError, TypeError):
        return None, f"{results.EVAL_CSV} column {c!r} holds something that is not a number"
    if df.empty and status and status.get("state") == "finished":
        return None, f"{results.EVAL_CSV} of a finished run has no rows"
    return df.assign(run_dir=str(run_dir)), None


SUPERSEDED = " (superseded)"


def load_evals(dirs: Iterable[str | Path], on_skip: Callable[[str], None] | None = None,
               superseded: Callable[[Path], str | None] | None = None) -> pd.DataFrame:
    """Every evaluation row below `dirs`, one tidy frame, with `label` and `run_dir` columns.

    The same run (task, algo, variant, seed) found in several directories is kept once: the copy
    that reached the most steps. A run whose eval.csv is damaged is skipped, and `on_skip` hears
    which and why. `superseded(run_dir)` (the CLI passes `harness.grid.superseded`) says why a run
    was made by code that has since changed what it computes; such runs keep their rows under the
    label "<label> (superseded)", never pooled with today's, and `on_skip` hears how many."""
    frames = []
    for d in map(Path, dirs):
        if not d.is_dir():
            raise NoResults(f"{d} is not a directory")
        # Runs replaced with --force are kept aside as seed<N>.replaced-<time>; they are history.
        paths = [p for p in sorted(d.glob(f"**/{results.EVAL_CSV}")) if ".replaced-" not in p.parent.name]
        found = []
        for p in paths:
            df, problem = read_eval(p)
            if problem and on_skip:
                on_skip(f"skipped {p.parent}: {problem}")
            if df is not None and not df.empty:
                found.append(df.assign(superseded=bool(superseded and superseded(p.parent))))
        if not found:
            raise NoResults(f"no results in {d} (expected run directories holding {results.EVAL_CSV})")
        old = [f for f in found if f["superseded"].iat[0]]
        if old and on_skip:
            why = superseded(Path(old[0]["run_dir"].iat[0]))
            on_skip(f"{len(old)} run(s) below {d} are labelled{SUPERSEDED}: {why} (e.g. {old[0]['run_dir'].iat[0]})")
        frames += found
    df = pd.concat(frames, ignore_index=True)
    df["variant"] = df["variant"].fillna("").astype(str)
    df["label"] = [label(a, v) + (SUPERSEDED if old else "")
                   for a, v, old in zip(df["algo"], df["variant"], df["superseded"])]
    keys = RUN_KEYS + ["superseded"]
    last = df.groupby(keys + ["run_dir"])["steps"].max().reset_index()
    keep = last.sort_values("steps").groupby(keys).tail(1)["run_dir"]
    return df[df["run_dir"].isin(set(keep))].sort_values(RUN_KEYS + ["steps"]).reset_index(drop=True)


def on_grid(df: pd.DataFrame, column: str, grid: np.ndarray | None = None) -> pd.DataFrame:
    """Each run's `column` linearly interpolated onto a common step grid (per task), NaN beyond
    the steps a run reached; never smoothed across seeds. Columns: task, label, seed, steps, value."""
    out = []
    for task, task_df in df.groupby("task"):
        steps = grid if grid is not None else np.unique(task_df["steps"].to_numpy())
        for (lab, seed), run in task_df.groupby(["label", "seed"]):
            x, y = run["steps"].to_numpy(float), run[column].to_numpy(float)
            values = np.interp(steps, x, y, left=np.nan, right=np.nan)
            out.append(pd.DataFrame({"task": task, "label": lab, "seed": seed, "steps": steps, "value": values}))
    return pd.concat(out, ignore_index=True)


def band(values: np.ndarray, kind: str, rng: np.random.Generator | None = None) -> tuple[float, float]:
    """(low, high) around the mean of `values`: std (±1 std, the paper's), se, or ci95 (bootstrap)."""
    values = values[np.isfinite(values)]
    if len(values) == 0:
        return np.nan, np.nan
    mean = values.mean()
    if kind == "std":
        half = values.std()
    elif kind == "se":
        half = values.std(ddof=1) / np.sqrt(len(values)) if len(values) > 1 else 0.0
    elif kind == "ci95":
        rng = rng or np.random.default_rng(0)
        means = rng.choice(values, size=(2000, len(values)), replace=True).mean(1)
        return float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))
    else:
        raise ValueError(f"unknown band {kind!r}; valid: std, se, ci95")
    return float(mean - half), float(mean + half)


def iqm(scores: np.ndarray) -> float:
    """Interquartile mean: drop the lowest and highest 25% (int(0.25 n) values each), average the rest."""
    x = np.sort(np.asarray(scores, dtype=float).ravel())
    cut = int(0.25 * len(x))
    return float(x[cut : len(x) - cut].mean())


def stratified_bootstrap_ci(scores_by_task: list[np.ndarray], statistic: Callable[[np.ndarray], float] = iqm,
                            reps: int = 2000, seed: int = 0, level: float = 0.95) -> tuple[float, float]:
    """Percentile CI of `statistic` over runs resampled with replacement within each task."""
    rng = np.random.default_rng(seed)
    stats = np.empty(reps)
    for r in range(reps):
        sample = [s[rng.integers(len(s), size=len(s))] for s in scores_by_task]
        stats[r] = statistic(np.concatenate(sample))
    alpha = (1 - level) / 2 * 100
    return float(np.percentile(stats, alpha)), float(np.percentile(stats, 100 - alpha))


def probability_of_improvement(x_by_task: list[np.ndarray], y_by_task: list[np.ndarray]) -> float:
    """P(X > Y): per task the fraction of pairs with x > y (ties 1/2), averaged over tasks."""
    per_task = []
    for x, y in zip(x_by_task, y_by_task):
        x, y = np.asarray(x)[:, None], np.asarray(y)[None, :]
        per_task.append(float(((x > y) + 0.5 * (x == y)).mean()))
    return float(np.mean(per_task))


def returns_at(df: pd.DataFrame, column: str, budget: int) -> pd.DataFrame:
    """Each run's return at `budget` real samples (interpolated), for runs that reached it."""
    grid = on_grid(df, column, np.array([budget], dtype=float))
    return grid.dropna(subset=["value"])


def last_common_step(df: pd.DataFrame) -> int:
    """The largest step every run reached."""
    return int(df.groupby(RUN_KEYS)["steps"].max().min())


def samples_to_reach(df: pd.DataFrame, column: str, threshold: float) -> pd.Series:
    """Per run, the first evaluation step whose return is ≥ threshold (NaN if never)."""
    def first(run: pd.DataFrame) -> float:
        hit = run.loc[run[column] >= threshold, "steps"]
        return float(hit.iloc[0]) if len(hit) else np.nan

    return df.groupby(["label", "seed"]).apply(first, include_groups=False)
