"""The CLI's readers of results: `compare`, `plot`, `collect` and `evaluate` (registered on the
`harness` group in harness/cli.py). They read runs and write their outputs outside run
directories; they never change a run."""

from __future__ import annotations

import math
from pathlib import Path

import click

from harness import tasks
from harness.cli_common import csv_list, fail, output_failed, warn
from harness.record import outputs, results
from harness.running.grid import MAX_SEED, GridError, parse_count


@click.command("compare")
@click.argument("directories", nargs=-1, required=True)
@click.option("--at", "at_text", default=None, help="Budgets to compare at, e.g. 100k,200k (default: the last common one).")
@click.option("--mode", type=click.Choice(["stochastic", "deterministic"]), default="stochastic", show_default=True)
@click.option(
    "--normalise-by",
    "--reference",
    "reference",
    default="trpo",
    show_default=True,
    help="Algorithm whose score is 1 in normalised scores (random's is 0).",
)
@click.option(
    "--reach",
    "reach_items",
    multiple=True,
    metavar="TASK=RETURN",
    help="Samples needed to reach RETURN on TASK (default: the reference's final mean return).",
)
@click.option(
    "--out",
    default=str(Path(results.DEFAULT_OUT) / "compare"),
    show_default=True,
    help="Folder to write compare_*.csv and compare.md into (never into a run directory).",
)
def compare_cmd(directories, at_text, mode, reference, reach_items, out) -> None:
    """Compare algorithms across result directories: per-task returns, IQM, P(improvement).
    Runs are pooled only with runs of the same settings (result hash but the seed): others are
    labelled apart, and every run left out or unfinished is named."""
    from harness.reading import compare
    from harness.record import identity

    try:
        budgets = [parse_count(b, "--at") for b in csv_list(at_text)] or None
        if budgets and min(budgets) < 0:
            fail(f"--at {at_text}: budgets are sample counts >= 0, e.g. 0,100k")
        reach = None
        if reach_items:
            reach = {}
            for item in reach_items:
                task, _, value = item.partition("=")
                try:
                    reach[task] = float(value)
                except ValueError:
                    fail(f"--reach {item!r} must be TASK=RETURN, e.g. halfcheetah=1000")
                if not math.isfinite(reach[task]):
                    fail(f"--reach {item!r}: the return must be a finite number, e.g. halfcheetah=1000")
                if task not in tasks.names():
                    fail(f"--reach {item!r}: unknown task {task!r}; valid: {', '.join(tasks.names())}")
        out_dir = outputs.writable_dir(out, "--out")
        outputs.refuse_unsafe([out_dir / f for f in compare.OUTPUT_FILES])
        tables = compare.compare(list(directories), budgets, mode, reference, reach, warn, identity.judge)
    except (GridError, compare.NoResults) as e:
        fail(str(e))
    click.echo(compare.format_terminal(tables))
    try:
        paths = compare.write(tables, out_dir)
    except OSError as e:
        output_failed(e)
    for p in paths:
        click.echo(f"wrote {p}")


@click.command("plot")
@click.argument("directories", nargs=-1, required=True)
@click.option("--out", "out_stem", required=True, help="Output file stem: writes STEM.png and STEM.pdf.")
@click.option("--envs", "env_text", default=None, help="Only these tasks (default: every task found).")
@click.option("--algos", "algo_text", default=None, help="Only these algorithms (default: every one found).")
@click.option("--title", default="Learning curves", show_default=True)
@click.option("--band", type=click.Choice(["std", "se", "ci95"]), default="std", show_default=True)
@click.option("--mode", type=click.Choice(["stochastic", "deterministic"]), default="stochastic", show_default=True)
@click.option(
    "--dotted",
    "dotted_dir",
    default=None,
    metavar="DIR",
    help="Draw the mean final return of the runs below DIR as a dotted line on each panel (e.g. TRPO after 8x the samples).",
)
@click.option("--dotted-label", default=None, help="The dotted line's legend (default: its runs' algorithm and budget).")
def plot_cmd(directories, out_stem, env_text, algo_text, title, band, mode, dotted_dir, dotted_label) -> None:
    """Learning curves (one panel per task, in the paper's order) of whatever runs lie below DIRECTORIES."""
    from harness.reading import analysis, plots
    from harness.record import identity

    stem = outputs.writable_file(out_stem, "--out")
    outputs.refuse_unsafe([stem.with_suffix(".png"), stem.with_suffix(".pdf")])
    try:
        df = analysis.load_evals(list(directories), warn, identity.judge)
        ref = analysis.load_evals([dotted_dir], warn, identity.judge) if dotted_dir else None
    except analysis.NoResults as e:
        fail(str(e))
    for column, text, name in (("task", env_text, "--envs"), ("algo", algo_text, "--algos")):
        wanted = csv_list(text)
        found = sorted(df[column].unique())
        unknown = [w for w in wanted if w not in found]
        if unknown:
            fail(f"{name}: {', '.join(unknown)} not in the results; found: {', '.join(found)}")
        if wanted:
            df = df[df[column].isin(wanted)]
    curves = list(df[["label", "algo"]].drop_duplicates().itertuples(index=False, name=None))
    dotted = None
    if ref is not None:
        final = ref.sort_values("steps").groupby("run_dir").tail(1)
        if final["label"].nunique() > 1:
            fail(
                f"--dotted {dotted_dir}: holds runs of {final['label'].nunique()} curves "
                f"({', '.join(sorted(final['label'].unique()))}); give a folder of one"
            )
        dotted = final.groupby("task")[analysis.MODES[mode]].mean().to_dict()
        if dotted_label is None:
            dotted_label = f"{final['label'].iat[0]} at {int(final['steps'].max()):,} samples"
    try:
        for p in plots.draw(df, plots.paper_order(list(df["task"])), curves, title, stem, band, mode, dotted, dotted_label or ""):
            click.echo(f"wrote {p}")
    except OSError as e:
        output_failed(e)


@click.command("collect")
@click.argument("directory")
@click.option(
    "--out",
    "--output",
    "output",
    default=str(Path(results.DEFAULT_OUT) / "evaluations.csv"),
    show_default=True,
    help="CSV path (never inside a run directory).",
)
def collect_cmd(directory, output) -> None:
    """One tidy CSV of every evaluation row below DIRECTORY, with each run's state and result hash."""
    from harness.reading import analysis
    from harness.record import identity

    path = outputs.writable_file(output, "--out")
    outputs.refuse_unsafe([path])
    try:
        df = analysis.load_evals([directory], warn, identity.judge)
    except analysis.NoResults as e:
        fail(str(e))
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with results.atomic_file(path, newline="") as f:
            df.drop(columns=["label", "cell"]).to_csv(f, index=False)
    except OSError as e:
        output_failed(e)
    click.echo(f"wrote {path}: {len(df)} rows from {df['run_dir'].nunique()} runs")


def _evaluate_outputs(out_csv: str | None, video: str | None):
    """`evaluate`'s --out CSV (new, or one of its own rows to append to) and --video MP4 (new),
    checked before anything is evaluated."""
    import csv

    from harness import api

    out_path = outputs.writable_file(out_csv, "--out") if out_csv is not None else None
    if out_path is not None:
        outputs.refuse_unsafe([out_path])  # a link, a FIFO, a file of a run directory, a file linked elsewhere
    if out_path is not None and out_path.exists():
        with results.open_regular(out_path, newline="") as f:
            header = next(csv.reader(f), None)
        if header != api.EVALUATE_COLUMNS:
            fail(
                f"--out {out_csv} exists with other columns; give a new file (rows are only appended "
                f"to a file of `harness evaluate` rows)"
            )
    video_path = None
    if video is not None:
        video_path = outputs.writable_file(video, "--video")
        outputs.refuse_unsafe([video_path])  # as --out: never a link, never into a run directory
        if video_path.suffix.lower() != ".mp4":
            fail(f"--video {video}: give a file name ending in .mp4")
        if video_path.exists() or video_path.is_symlink():
            fail(f"--video {video} exists; give a new file name")
    return out_path, video_path


def _episodes(n) -> str:
    n = int(n)
    return f"{n} episode" + "s" * (n != 1)


@click.command("evaluate")
@click.argument("run_dirs", nargs=-1, required=True)
@click.option(
    "--episodes", type=int, default=None, help="Episodes per run (default: the run's own --eval-episodes; the paper's: 20)."
)
@click.option("--seed", type=int, default=None, help="Seed of the episodes' start states (default: the run's).")
@click.option("--deterministic", is_flag=True, help="Act with the mean action instead of sampled actions.")
@click.option(
    "--out", "out_csv", default=None, metavar="CSV", help="Append one tidy row per run to this CSV (created if missing)."
)
@click.option(
    "--video",
    default=None,
    metavar="FILE.mp4",
    help="Also film one episode of the (one) run as an MP4 (MuJoCo's offscreen renderer; MUJOCO_GL=egl needs no display).",
)
def evaluate_cmd(run_dirs, episodes, seed, deterministic, out_csv, video) -> None:
    """Evaluate the saved agents of finished runs (RUN_DIR: a run, a grid's directory, or an agent.pt)
    through the harness's evaluation, printing each return beside the run's eval.csv value."""

    from harness import api
    from harness.reading import video as video_module

    if episodes is not None and episodes <= 0:
        fail(f"--episodes must be positive, got {episodes}")
    if seed is not None and not 0 <= seed <= MAX_SEED:
        fail(f"--seed {seed} is out of range; seeds are 0..{MAX_SEED}")
    out_path, video_path = _evaluate_outputs(out_csv, video)
    try:
        agents = api.agent_paths(run_dirs, warn)
    except api.AgentError as e:
        fail(str(e))
    if not agents:
        fail("no saved agents found in " + ", ".join(run_dirs) + " (runs keep agent.pt when they finish)")
    if video_path is not None and len(agents) > 1:
        fail(f"--video films one run's episode; {len(agents)} runs were given")

    def show(row) -> None:
        run = row["run_dir"]
        protocol = f"{_episodes(row['episodes'])}, seed {row['eval_seed']}, {row['mode']}"
        line = f"{run}  {row['steps']:,} samples  return {row['return_mean']:.2f} ± {row['return_std']:.2f} ({protocol})"
        if row["run_return_mean"] == row["run_return_mean"]:  # not NaN
            line += f"  eval.csv: {row['run_return_mean']:.2f} ({_episodes(row['run_episodes'])}, seed {row['seed']})"
        click.echo(line)

    try:
        frame = api.evaluate(*agents, episodes=episodes, seed=seed, deterministic=deterministic, each=show)
    except api.AgentError as e:
        fail(str(e))
    if out_path is not None:
        # the old rows and the new into a temp file, renamed over the old: a full disk leaves the old
        # file as it was (or none), never a partial or an empty one
        old = results.read_bytes(out_path) if out_path.exists() else b""
        try:
            with results.atomic_file(out_path, "wb") as f:
                f.write(old + frame.to_csv(header=not old, index=False).encode())
        except OSError as e:
            output_failed(e)
        click.echo(f"wrote {len(frame)} row(s) to {out_path}")
    if video_path is not None:
        try:
            shot = video_module.record(agents[0], video_path, seed, deterministic)
        except (video_module.NoGL, video_module.VideoError) as e:
            fail(f"--video: {e}")
        click.echo(
            f"wrote {video_path}: one episode, return {shot['return']:.2f}, {shot['frames']} frames at "
            f"{shot['fps']:.1f} fps (MUJOCO_GL={shot['gl']})"
        )


COMMANDS = (compare_cmd, plot_cmd, collect_cmd, evaluate_cmd)
