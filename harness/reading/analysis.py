"""Results as data: load evaluation CSVs, put runs on a common step grid, and the statistics.

No training imports: this module reads CSVs only (pandas + numpy).

Statistics (Agarwal et al. 2021, "Deep RL at the edge of the statistical precipice"):
- interquartile mean (IQM): the mean of the middle 50% of scores (25% trimmed from each end);
- stratified bootstrap: resample runs with replacement within each task, recompute, take the
  2.5 / 97.5 percentiles for a 95% confidence interval;
- probability of improvement P(X > Y): per task, the fraction of run pairs (x, y) with x > y
  (ties count 1/2), averaged over tasks; its interval by the same bootstrap, runs resampled
  within each method and task.

Between two methods on one task, with a few seeds each:
- the exact permutation test of P(X > Y) (the Mann-Whitney statistic): of every way of splitting
  the pooled runs into groups of the two sizes, the fraction whose P is at least (at most) the
  observed one is the one-sided p-value that X is ahead (behind). With n and m runs the smallest
  p is 1 / C(n + m, n): 0.05 with 3 against 3, so 3 seeds decide at the 5% level only when every
  seed pair agrees;
- the seeds per method that would decide it: Noether's (1987) sample size for that test, at the
  observed P taken as the true one, a one-sided level and 80% power.
"""

from __future__ import annotations

import csv
import io
import itertools
import math
import os
import statistics
from pathlib import Path
from typing import Callable, Iterable

import numpy as np
import pandas as pd

from harness.record import results
from harness.record.identity import run_label
from harness.record.results import NoResults  # noqa: F401 - raised here, caught by the readers

RUN_KEYS = ["task", "algo", "variant", "seed"]
MODES = {"stochastic": "return_mean", "deterministic": "det_return_mean"}


def label(algo: str, variant: str) -> str:
    """A run's label: its directory's name (`harness.record.identity.run_label`), e.g. trpo@tiny."""
    return run_label(algo, variant)


NUMERIC_COLUMNS = ["seed", "steps", "wall_time", "return_mean", "return_std", "det_return_mean", "det_return_std", "episodes"]


def read_eval(path: Path) -> tuple[pd.DataFrame | None, str | None]:
    """(one run's evaluation rows, None), or (None, why the file cannot be used). Strict: a damaged
    file is reported, never read as other numbers, and never crashes a whole comparison."""
    run_dir = path.parent
    status, _ = results.load_status(run_dir)
    problem = results.eval_problem(run_dir, status)
    if problem:
        return None, problem
    try:
        text = results.read_bytes(path).decode("utf-8")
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
    back = df.index[df["steps"].diff() <= 0]
    if len(back):  # a run's evaluations only move forward: such a file is not one run's record
        i = df.index.get_loc(back[0])
        return None, (
            f"{results.EVAL_CSV} goes back in steps at row {i + 2} ({int(df['steps'].iat[i]):,} after "
            f"{int(df['steps'].iat[i - 1]):,}): not one run's record, left out rather than interpolated"
        )
    return df.assign(run_dir=results.shown(run_dir)), None


SUPERSEDED = " (superseded)"
UNFINISHED = ("failed", "interrupted", "running", "stopped", "stalled")


def _names(dirs: list[str]) -> str:
    """Every one of them: a reader names each run it leaves out or marks."""
    return ", ".join(dirs)


def _run_dirs(d: Path) -> list[Path]:
    """Every directory below `d` holding an eval.csv or a config.json: every run, damaged or not.
    Runs replaced with --force are kept aside as seed<N>.replaced-<time>; they are history."""
    found = {p.parent for name in (results.EVAL_CSV, results.CONFIG) for p in d.glob(f"**/{name}")}
    return sorted(p for p in found if ".replaced-" not in p.name)


def load_evals(
    dirs: Iterable[str | Path],
    on_skip: Callable[[str], None] | None = None,
    judge: Callable[[Path], object] | None = None,
    want: set[str] | None = None,
    elsewhere: set[str] | None = None,
) -> pd.DataFrame:
    """Every evaluation row below `dirs`, one tidy frame, with `label`, `run_dir`, `state`, `hash`
    and `cell` columns. `on_skip` hears every run left out or marked, by name, and why.

    With `judge` (the CLI passes `harness.record.identity.judge`), runs are pooled only within one cell
    (the same result key but the seed): runs of one label on one task from cells of other settings
    are labelled apart (`label [what differs]`), superseded ones `label (superseded)`, and runs
    with no usable record of what they were are left out. The same run (its result hash) found in
    several directories is kept once: the copy that reached the most steps (the first directory's
    on a tie). `want`: only runs of these result hashes (a figure's); the others are left out,
    named where they would have shared a curve, but for those in `elsewhere` (asked for by another
    read). Runs that have not finished are kept up to where they stopped, and named."""
    frames, other_hash, refused = [], [], {}
    for d in map(Path, dirs):
        if not d.is_dir():
            raise NoResults(f"{d} is not a directory")
        frames += _read_runs_below(d, on_skip, judge, want, elsewhere, other_hash, refused)
    for why, names in refused.items():
        _say(on_skip, f"left out {names[0]}: {why}" if len(names) == 1 else f"left out {len(names)} runs: {why}: {_names(names)}")
    if not frames:
        raise NoResults(
            f"no results in {', '.join(map(str, dirs))} (expected run directories holding "
            f"{results.EVAL_CSV}{' of the result hashes asked for' if want is not None else ''})"
        )
    df = pd.concat(frames, ignore_index=True)
    df["variant"] = df["variant"].fillna("").astype(str)
    df["label"] = [label(a, v) + (SUPERSEDED if old else "") for a, v, old in zip(df["algo"], df["variant"], df["superseded"])]
    df = _one_copy_of_each_run(df, judge)
    if judge:
        df = _label_cells_apart(df, on_skip)
    if other_hash and want is not None:
        _name_other_hashes(df, other_hash, dirs, on_skip)
    runs = df.groupby("run_dir", sort=False).agg(state=("state", "first"), steps=("steps", "max"))
    unfinished = [f"{d} ({r.state} at {int(r.steps):,})" for d, r in runs.iterrows() if r.state != "finished"]
    if unfinished:  # counted once each, after duplicates are dropped
        _say(on_skip, f"{len(unfinished)} run(s) have not finished and count up to where they stopped: {_names(unfinished)}")
    return df.drop(columns=["_key", "_why"]).sort_values(RUN_KEYS + ["steps"]).reset_index(drop=True)


def _read_runs_below(d: Path, on_skip, judge, want, elsewhere, other_hash: list, refused: dict) -> list[pd.DataFrame]:
    """The usable runs below `d` as frames; those of other hashes into `other_hash`, those without a
    record of what they were into `refused` (by why); every other run left out is named."""
    found = []
    for run_dir in _run_dirs(d):
        ident = judge(run_dir) if judge else None
        kind = getattr(ident, "kind", "current")
        if kind == "refused":
            refused.setdefault(ident.why, []).append(results.shown(run_dir))
            continue
        if want is not None and getattr(ident, "hash", None) not in want:
            if getattr(ident, "hash", None) not in (elsewhere or ()):  # `elsewhere`: asked for by another read
                other_hash.append(run_dir)
            continue
        if not os.path.lexists(run_dir / results.EVAL_CSV):
            status, _ = results.load_status(run_dir)
            state = (status or {}).get("state", "unknown")
            _say(on_skip, f"left out {results.shown(run_dir)}: its {results.EVAL_CSV} is missing (state {state})")
            continue
        df, problem = read_eval(run_dir / results.EVAL_CSV)
        if problem:
            _say(on_skip, f"left out {results.shown(run_dir)}: {problem}")
            continue
        if df.empty:
            _say(on_skip, f"left out {results.shown(run_dir)}: no evaluation rows yet")
            continue
        status, _ = results.load_status(run_dir)
        state = (status or {}).get("state", "unknown")
        if state == "running" and not results.is_locked(run_dir):
            state = "stopped"
        if kind == "unjudged":
            _say(on_skip, f"{results.shown(run_dir)}: {ident.why}")
        found.append(
            df.assign(
                superseded=kind == "superseded",
                state=state,
                hash=getattr(ident, "hash", ""),
                cell=getattr(ident, "cell", ""),
                _key=[getattr(ident, "key", ())] * len(df),
                _why=getattr(ident, "why", ""),
            )
        )
    old = [f for f in found if f["superseded"].iat[0]]
    if old:
        _say(
            on_skip,
            f"{len(old)} run(s) below {d} are labelled{SUPERSEDED}: {old[0]['_why'].iat[0]} (e.g. {old[0]['run_dir'].iat[0]})",
        )
    return found


def _one_copy_of_each_run(df: pd.DataFrame, judge) -> pd.DataFrame:
    """One copy of each run (its hash; without `judge`, its coordinates): the one that reached the
    most steps, the first directory given on a tie."""
    keys = ["hash"] if judge else RUN_KEYS + ["superseded"]
    order = {d: i for i, d in enumerate(dict.fromkeys(df["run_dir"]))}
    last = df.groupby(keys + ["run_dir"], sort=False)["steps"].max().reset_index()
    last["order"] = last["run_dir"].map(order)
    keep = last.sort_values(["steps", "order"], ascending=[False, True]).groupby(keys).head(1)["run_dir"]
    return df[df["run_dir"].isin(set(keep))]


def _name_other_hashes(df: pd.DataFrame, other_hash: list, dirs, on_skip) -> None:
    """Name the runs of other hashes where one would have joined a curve (same task and label)."""
    wanted = set(zip(df["task"], df["label"]))
    clash = []
    for run_dir in other_hash:
        try:
            row = pd.read_csv(
                io.BytesIO(results.read_bytes(run_dir / results.EVAL_CSV)), nrows=1, dtype={"variant": str}, keep_default_na=False
            )
            if (row["task"].iat[0], label(row["algo"].iat[0], row["variant"].iat[0])) in wanted:
                clash.append(results.shown(run_dir))
        except (OSError, ValueError, KeyError, IndexError, pd.errors.ParserError):
            pass
    if clash:
        _say(
            on_skip,
            f"left out {len(clash)} run(s) of another result hash than the one asked for "
            f"(other settings, budget or evaluation protocol; never pooled): {_names(clash)}",
        )
    rest = len(other_hash) - len(clash)
    if rest:
        _say(on_skip, f"left out {rest} other run(s) below {', '.join(map(str, dirs))} that are not asked for")


def _say(on_skip: Callable[[str], None] | None, message: str) -> None:
    if on_skip:
        on_skip(message)


def _label_cells_apart(df: pd.DataFrame, on_skip: Callable[[str], None] | None) -> pd.DataFrame:
    """Runs of one label on one task from several cells: the cell with the most runs keeps the
    label, the others get `label [how their settings differ]`: never pooled."""
    from harness.record.identity import difference  # noqa: PLC0415 (imports the registry: only when judging)

    df = df.copy()
    for (task, lab), group in df.groupby(["task", "label"], sort=True):
        runs = group.drop_duplicates("run_dir")
        if runs["cell"].nunique() < 2:
            continue
        counts = runs.groupby("cell", sort=False).size().sort_values(ascending=False, kind="stable")
        base = runs.loc[runs["cell"] == counts.index[0], "_key"].iat[0]
        for cell in counts.index[1:]:
            key = runs.loc[runs["cell"] == cell, "_key"].iat[0]
            new = f"{lab} [{difference(key, base)}]"
            df.loc[(df["task"] == task) & (df["label"] == lab) & (df["cell"] == cell), "label"] = new
            _say(
                on_skip,
                f"{task} {lab}: {counts[cell]} run(s) of other settings are labelled {new!r}, not pooled "
                f"(e.g. {runs.loc[runs['cell'] == cell, 'run_dir'].iat[0]})",
            )
    return df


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
    """(low, high) around the mean of `values`: std (±1 sample std, ddof 1, as papers print it), se
    (the standard error, sample std / √n), or ci95 (bootstrap). One value: no band (low = high)."""
    values = values[np.isfinite(values)]
    if len(values) == 0:
        return np.nan, np.nan
    mean = values.mean()
    if kind == "std":
        half = values.std(ddof=1) if len(values) > 1 else 0.0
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


def stratified_bootstrap_ci(
    scores_by_task: list[np.ndarray],
    statistic: Callable[[np.ndarray], float] = iqm,
    reps: int = 2000,
    seed: int = 0,
    level: float = 0.95,
) -> tuple[float, float]:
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


def probability_of_improvement_ci(
    x_by_task: list[np.ndarray], y_by_task: list[np.ndarray], reps: int = 2000, seed: int = 0, level: float = 0.95
) -> tuple[float, float]:
    """Percentile CI of P(X > Y) over runs resampled with replacement within each method and task
    (the stratified bootstrap of the IQM's interval, with the two methods as strata too)."""
    rng = np.random.default_rng(seed)
    per_task = []
    for x, y in zip(x_by_task, y_by_task):
        x, y = np.asarray(x, dtype=float).ravel(), np.asarray(y, dtype=float).ravel()
        xs = x[rng.integers(len(x), size=(reps, len(x)))][:, :, None]
        ys = y[rng.integers(len(y), size=(reps, len(y)))][:, None, :]
        per_task.append(((xs > ys) + 0.5 * (xs == ys)).mean(axis=(1, 2)))
    stats = np.mean(per_task, axis=0)
    alpha = (1 - level) / 2 * 100
    return float(np.percentile(stats, alpha)), float(np.percentile(stats, 100 - alpha))


EXACT_SPLITS = 200_000  # above this many splits of the pooled runs, a random sample of them
SAMPLED_SPLITS = 20_000


def exact_test(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """(p that X is ahead, p that X is behind): one-sided p-values of the permutation test of
    P(X > Y) over every split of the pooled runs into groups of len(x) and len(y) (ties count 1/2,
    exactly: in halves, as integers). Above EXACT_SPLITS splits, SAMPLED_SPLITS random ones (seed
    0) and the observed split, so that no p is 0."""
    x, y = np.asarray(x, dtype=float).ravel(), np.asarray(y, dtype=float).ravel()
    if not len(x) or not len(y):
        raise ValueError("exact_test needs at least one run of each method")
    pooled = np.concatenate([x, y])
    n, total = len(x), len(pooled)
    # twice each pair's part of the statistic: 2 where the first is above, 1 on a tie
    twice = 2 * (pooled[:, None] > pooled[None, :]) + (pooled[:, None] == pooled[None, :])
    if math.comb(total, n) <= EXACT_SPLITS:
        members = np.array(list(itertools.combinations(range(total), n)))
        extra = 0
    else:
        rng = np.random.default_rng(0)
        members = np.argsort(rng.random((SAMPLED_SPLITS, total)), axis=1)[:, :n]
        extra = 1
    in_x = np.zeros((len(members), total), dtype=np.int64)
    np.put_along_axis(in_x, members, 1, axis=1)
    stat = np.einsum("ki,ij,kj->k", in_x, twice.astype(np.int64), 1 - in_x)
    observed = int(twice[:n, n:].sum())
    splits = len(stat) + extra
    return float(((stat >= observed).sum() + extra) / splits), float(((stat <= observed).sum() + extra) / splits)


def fewest_seeds_deciding(level: float) -> int:
    """The fewest seeds per method with which the exact test can decide at `level` at all
    (every seed pair one way: p = 1 / C(2n, n))."""
    n = 1
    while 1 / math.comb(2 * n, n) > level:
        n += 1
    return n


def seeds_to_decide(p: float, level: float, power: float = 0.8) -> int | None:
    """Seeds per method with which the exact test of P(X > Y) would decide at `level`
    (one-sided) with probability `power`, if `p` were the true P(X > Y): Noether's sample size
    for the Mann-Whitney test with equal groups, N = (z_level + z_power)^2 / (3 (p - 1/2)^2) runs
    in all, half of them each; never fewer than the test needs to decide at all. At p = 0 or 1
    every seed pair agrees, so the fewest that can decide do; None at p = 1/2 (nothing to decide)."""
    if p == 0.5:
        return None
    if p in (0.0, 1.0):
        return fewest_seeds_deciding(level)
    z = statistics.NormalDist().inv_cdf
    total = (z(1 - level) + z(power)) ** 2 / (3 * (p - 0.5) ** 2)
    return max(math.ceil(total / 2), fewest_seeds_deciding(level))


def normalised_scores(
    at: pd.DataFrame, one: dict[str, float], no_one: str = "no runs for the score's 1"
) -> tuple[dict[str, list[np.ndarray]], dict[str, str]]:
    """(per label, per task, (score - random's mean) / (one[task] - random's mean) of every run;
    {task: why it is left out}). A task without `random` runs, without a finite `one`, or whose
    `one` is random's, is left out (named), never given another yardstick; the labels kept are
    those with runs on every task kept."""
    out: dict[str, list[np.ndarray]] = {}
    left_out: dict[str, str] = {}
    tasks = sorted(at["task"].unique())
    kept = []
    for task in tasks:
        t = at[at["task"] == task]
        lo = t.loc[t["label"] == "random", "value"].mean() if (t["label"] == "random").any() else np.nan
        hi = one.get(task, np.nan)
        if not np.isfinite(lo):
            left_out[task] = "no random runs"
        elif hi is None or not np.isfinite(hi):
            left_out[task] = no_one
        elif np.isclose(hi, lo):
            left_out[task] = "its 1 is random's score"
        else:
            kept.append(task)
            for lab, g in t.groupby("label"):
                out.setdefault(lab, []).append((g["value"].to_numpy(dtype=float) - lo) / (hi - lo))
    return {lab: s for lab, s in out.items() if len(s) == len(kept)}, left_out


def returns_at(df: pd.DataFrame, column: str, budget: int) -> pd.DataFrame:
    """Each run's return at `budget` real samples (interpolated), for runs that reached it."""
    grid = on_grid(df, column, np.array([budget], dtype=float))
    return grid.dropna(subset=["value"])


def last_common_step(df: pd.DataFrame) -> int:
    """The largest step every finished run reached (every run, when none has finished): a failed
    or interrupted run does not pull the default budget down to where it stopped."""
    runs = (
        df.groupby("run_dir").agg(steps=("steps", "max"), state=("state", "first"))
        if "state" in df
        else df.groupby("run_dir").agg(steps=("steps", "max")).assign(state="unknown")
    )
    finished = runs[runs["state"] == "finished"]
    return int((finished if len(finished) else runs)["steps"].min())


def samples_to_reach(df: pd.DataFrame, column: str, threshold: float) -> pd.Series:
    """Per run, the first evaluation step whose return is ≥ threshold (NaN if never)."""

    def first(run: pd.DataFrame) -> float:
        hit = run.loc[run[column] >= threshold, "steps"]
        return float(hit.iloc[0]) if len(hit) else np.nan

    return df.groupby(["label", "seed"]).apply(first, include_groups=False)
