"""A paper figure assembled from exactly the runs it asks for: the finished runs it can reuse
from other directories (by result hash), then the figure, its aggregate figure, the compare
tables, the claims and `runs.csv` (every run drawn, where it lies)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pandas as pd

from harness.reading import analysis, claims, compare, plots
from harness.record import figures, identity, results

OUTPUTS = (
    "{name}.png",
    "{name}.pdf",
    "{name}_aggregate.png",
    "{name}_aggregate.pdf",
    "{name}_aggregate.csv",
    "claims.md",
    "runs.csv",
    *compare.OUTPUT_FILES,
)
# The aggregate's 1 per task: TRPO after the dotted line's budget (the paper's yardstick), or TRPO
# at the figure's own budget; random is 0 either way.
NORMALISERS = ("dotted", "same-budget")


@dataclasses.dataclass
class _Drawing:
    """What every output of one figure is drawn with."""

    spec: Any
    name: str
    folder: Path
    names: dict[str, str]  # the label its curves' runs carry -> the curve's legend
    steps: int
    task_names: tuple[str, ...]
    title: str
    band: str
    mode: str
    normaliser: str
    warn: Callable[[str], None]
    echo: Callable[[str], None]
    dotted: dict[str, float] | None = None  # per task, the dotted line's mean final return
    dotted_label: str = ""
    dotted_finals: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)  # per task, each run's
    dotted_budget: int | None = None
    missing: str = ""  # the cells without finished runs, named in the caption and claims.md
    also: Any = None  # the runs judged beside the curves (the figure's `also`), not drawn

    @property
    def column(self) -> str:
        return analysis.MODES[self.mode]


def draw(
    spec,
    name: str,
    folder: Path,
    sources: list[Path],
    curve_runs: list,
    dotted_runs: list,
    names: dict[str, str],
    steps: int,
    n_seeds: int,
    task_names: tuple[str, ...],
    band: str,
    mode: str,
    warn: Callable[[str], None],
    echo: Callable[[str], None],
    normaliser: str = "dotted",
    also_runs: list | None = None,
) -> None:
    """The figure, its aggregate figure, compare tables, claims and runs.csv in `folder`, from exactly
    the runs it asks for (in `folder` or below `sources`). Raises analysis.NoResults when none is
    there; OSError when an output cannot be written (no partial file is left)."""
    d = _Drawing(
        spec,
        name,
        folder,
        names,
        steps,
        task_names,
        figures.title(spec, steps, n_seeds, task_names),
        band,
        mode,
        normaliser,
        warn,
        echo,
        dotted_budget=dotted_runs[0].budget if dotted_runs else None,
    )
    curve_hashes, dotted_hashes = {s.result_hash() for s in curve_runs}, {s.result_hash() for s in dotted_runs}
    also_hashes = {s.result_hash() for s in also_runs or ()}
    dirs = [p for p in [folder] if p.is_dir()] + sources
    # the curves and the dotted line apart: their runs must not be labelled apart from each other
    df = analysis.load_evals(dirs, warn, identity.judge, want=curve_hashes | also_hashes, elsewhere=dotted_hashes)
    d.also = df[df["hash"].isin(also_hashes)]
    df = df.drop(d.also.index)
    try:
        ref = analysis.load_evals(dirs, None, identity.judge, want=dotted_hashes) if dotted_hashes else df.iloc[:0]
    except analysis.NoResults:
        ref = df.iloc[:0]
    ref = _dotted_line(d, ref) if len(ref) else ref
    if dotted_runs and not d.dotted:
        warn(f"no finished runs for the dotted line ({spec.dotted.name}) yet: drawn without it")
    folder.mkdir(parents=True, exist_ok=True)
    _write_runs_used(folder / "runs.csv", df, ref if d.dotted else None, echo)
    drawn = df[df["label"].isin(names)]
    d.title = figures.title(spec, steps, _most_seeds(drawn, n_seeds), task_names, asked=n_seeds)
    d.missing = missing_cells(d, drawn)
    if d.missing:
        warn(f"cells of the figure without finished runs: {d.missing}")
    _draw_outputs(d, df)


def _most_seeds(drawn: pd.DataFrame, asked: int) -> int:
    """The most seeds any curve has on any task: what the title says was drawn."""
    return int(drawn.groupby(["label", "task"])["seed"].nunique().max()) if len(drawn) else asked


def missing_cells(d: "_Drawing", drawn: pd.DataFrame) -> str:
    """The cells (curve x task, and the dotted line's tasks) that have no run, or whose runs have
    not reached the budget, as the caption and claims.md name them; '' when every cell is there."""
    tasks = list(d.task_names)
    reached = drawn.groupby(["label", "task"])["steps"].max().to_dict() if len(drawn) else {}
    said = []
    for label, legend in d.names.items():
        absent = [t for t in tasks if (label, t) not in reached]
        short = [f"{t} (at {reached[label, t]:,})" for t in tasks if reached.get((label, t), d.steps) < d.steps]
        if absent:
            said.append(f"{legend}: no runs on {'any task' if len(absent) == len(tasks) > 1 else ', '.join(absent)}")
        if short:
            said.append(f"{legend}: unfinished on {', '.join(short)}")
    if d.spec.dotted is not None:
        absent = [t for t in tasks if t not in (d.dotted or {})]
        if absent:
            said.append(f"{d.spec.dotted.name}: no finished run on {', '.join(absent)}")
    return "; ".join(said)


def _dotted_line(d: _Drawing, ref: pd.DataFrame) -> pd.DataFrame:
    """The dotted line from its runs that reached their budget (a run still on its way would put
    the line where it stopped): into `d`; the rows of the runs it is drawn from."""
    final = ref.sort_values("steps").groupby("run_dir").tail(1)
    short = final[final["steps"] < d.dotted_budget]
    if len(short):
        d.warn(
            f"the dotted line leaves out {len(short)} run(s) that have not reached {d.dotted_budget:,}: "
            + ", ".join(short["run_dir"])
        )
    final = final[final["steps"] >= d.dotted_budget]
    d.dotted = final.groupby("task")[d.column].mean().to_dict() or None
    d.dotted_finals = {task: g[d.column].to_numpy(dtype=float) for task, g in final.groupby("task")}
    if d.dotted:
        n = final.groupby("task").size()
        n_text = f"{n.min()}" if n.min() == n.max() else f"{n.min()}-{n.max()}"
        d.dotted_label = f"{d.spec.dotted.name}: mean final return of {n_text} {'run' if n.max() == 1 else 'runs'}"
    return ref[ref["run_dir"].isin(set(final["run_dir"]))]


def _write_runs_used(path: Path, curves, dotted, echo: Callable[[str], None]) -> None:
    """runs.csv: every run the figure drew, where it lies, its result hash, state and steps."""
    frames = [(curves, "curve")] + ([(dotted, "dotted line")] if dotted is not None else [])
    rows = pd.concat(
        [
            df.groupby("run_dir", sort=False)
            .agg(
                task=("task", "first"),
                algo=("algo", "first"),
                variant=("variant", "first"),
                seed=("seed", "first"),
                hash=("hash", "first"),
                state=("state", "first"),
                steps=("steps", "max"),
            )
            .reset_index()
            .assign(role=role)
            for df, role in frames
        ],
        ignore_index=True,
    )
    with results.atomic_file(path, newline="") as f:
        rows[["role", "task", "algo", "variant", "seed", "hash", "state", "steps", "run_dir"]].sort_values(
            ["role", "task", "algo", "seed"]
        ).to_csv(f, index=False)
    echo(f"wrote {path}: the {len(rows)} runs drawn")


def aggregate_tables(
    at: pd.DataFrame, dotted: dict[str, float] | None, dotted_budget: int | None, steps: int
) -> dict[str, tuple[dict[str, list[np.ndarray]], dict[str, str], str]]:
    """Per normaliser: (normalised scores per label and task, {task left out: why}, what the 1 is).
    The dotted normaliser is the dotted line's mean final return where a task has one; a task
    without it is left out (named), never given the same-budget 1 in its place."""
    same = at[at["label"] == "trpo"].groupby("task")["value"].mean().to_dict()
    out = {}
    for normaliser, one, what in (
        ("dotted", dotted or {}, f"TRPO after {dotted_budget or 0:,} samples (the dotted line's mean final return)"),
        ("same-budget", same, f"TRPO at {steps:,} samples"),
    ):
        no_one = (
            (f"no TRPO run reached {dotted_budget:,}" if dotted_budget else "no dotted line")
            if normaliser == "dotted"
            else f"no TRPO runs at {steps:,}"
        )
        out[normaliser] = (*analysis.normalised_scores(at, one, no_one), what)
    return out


def aggregate_table(
    normalised: dict[str, tuple[dict[str, list[np.ndarray]], dict[str, str], str]], drawn: str, legend: dict[str, str]
) -> pd.DataFrame:
    """`{name}_aggregate.csv`: per normaliser and curve, the IQM of normalised scores and its 95%
    stratified-bootstrap CI (the values the aggregate figure draws for the normaliser `drawn`)."""
    rows = []
    for normaliser, (scores, left_out, what) in normalised.items():
        for lab, by_task in scores.items():
            low, high = analysis.stratified_bootstrap_ci(by_task)
            rows.append(
                {
                    "normaliser": normaliser,
                    "drawn": normaliser == drawn,
                    "one": what,
                    "algorithm": legend.get(lab, lab),
                    "iqm": analysis.iqm(np.concatenate(by_task)),
                    "ci_low": low,
                    "ci_high": high,
                    "tasks": len(by_task),
                    "runs": sum(len(s) for s in by_task),
                    "left_out": "; ".join(f"{t}: {why}" for t, why in left_out.items()),
                }
            )
    columns = ["normaliser", "drawn", "one", "algorithm", "iqm", "ci_low", "ci_high", "tasks", "runs", "left_out"]
    return pd.DataFrame(rows, columns=columns)


def _draw_outputs(d: _Drawing, df: pd.DataFrame) -> None:
    order = plots.paper_order(list(d.task_names))
    curves = [(figures.curve_label(c), c.algo) for c in d.spec.curves]
    drawn = df[df["label"].isin(d.names)]
    for p in plots.draw(
        drawn.assign(label=lambda x: x["label"].map(d.names)),
        order,
        curves,
        d.title + (f"\nnot drawn yet: {_wrapped(d.missing)}" if d.missing else ""),
        d.folder / d.name,
        d.band,
        d.mode,
        d.dotted,
        d.dotted_label,
    ):
        d.echo(f"wrote {p}")
    algos_drawn = [c.algo for c in d.spec.curves]
    if len(set(algos_drawn)) == len(algos_drawn):  # one curve per algorithm (Figure 1's): tables name algorithms
        drawn = drawn.assign(label=lambda x: x["algo"])
        legend = {c.algo: figures.curve_label(c) for c in d.spec.curves}
    else:
        legend = d.names
    _draw_aggregate(d, drawn, curves, legend)
    reached = int(drawn["steps"].max())
    tables = compare.tables(drawn, [b for b in (0, d.steps // 2, d.steps) if b <= reached], d.mode, "trpo", None)
    for p in compare.write(tables, d.folder):
        d.echo(f"wrote {p}")
    if {"slbo", "slbo-mse", "trpo"} <= set(algos_drawn) and legend is not d.names:
        judged = pd.concat([drawn, d.also.assign(label=lambda x: x["algo"])]) if len(d.also) else drawn
        table, overall = claims.judge(judged, d.column, d.steps, d.dotted_finals, order)
        path = d.folder / "claims.md"
        with results.atomic_file(path) as f:
            header = f"From the runs of `{d.title}` ({d.mode} evaluation)."
            if d.missing:
                header += f" Cells without finished runs, judged as not testable: {d.missing}."
            f.write(claims.markdown(table, overall, header))
        d.echo(f"wrote {path}")
        for claim, verdict in overall.items():
            d.echo(f"claim {claim}: {verdict}")


def _wrapped(text: str, width: int = 150) -> str:
    """A long caption in lines of about `width` characters, broken after its semicolons."""
    lines, line = [], ""
    for part in text.split("; "):
        if line and len(line) + len(part) + 2 > width:
            lines.append(line + ";")
            line = part
        else:
            line = f"{line}; {part}" if line else part
    return "\n".join(lines + [line])


def _draw_aggregate(d: _Drawing, drawn: pd.DataFrame, curves: list, legend: dict[str, str]) -> None:
    """The aggregate figure by the chosen normaliser (TRPO at the figure's budget where no task
    has the dotted line's runs) and `{name}_aggregate.csv` with both."""
    normalised = aggregate_tables(analysis.returns_at(drawn, d.column, d.steps), d.dotted, d.dotted_budget, d.steps)
    used = d.normaliser
    if d.normaliser == "dotted" and not normalised["dotted"][0]:
        used = "same-budget"
        d.warn(
            f"the aggregate figure normalises by TRPO at {d.steps:,} samples: no task has both the dotted line's "
            f"runs and random runs"
        )
    scores, left_out, what = normalised[used]
    if not scores:
        why = "; ".join(f"{t}: {w}" for t, w in left_out.items()) or "no algorithm has runs on every task"
        d.warn(f"no aggregate figure: {why}")
        return
    if left_out:
        d.warn("the aggregate figure leaves out " + "; ".join(f"{t} ({w})" for t, w in left_out.items()))
    note = f"; left out: {', '.join(f'{t} ({w})' for t, w in left_out.items())}" if left_out else ""
    if used != d.normaliser:
        note += "; no dotted-line runs to normalise by"
    title = f"{d.title}\nscores normalised per task: random 0, {what} 1; scores at {d.steps:,} samples, {d.mode} evaluation{note}"
    for p in plots.draw_aggregate({legend[lab]: s for lab, s in scores.items()}, curves, title, d.folder / f"{d.name}_aggregate"):
        d.echo(f"wrote {p}")
    path = d.folder / f"{d.name}_aggregate.csv"
    with results.atomic_file(path, newline="") as f:
        aggregate_table(normalised, used, legend).to_csv(f, index=False)
    d.echo(f"wrote {path}")
