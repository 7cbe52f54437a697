"""`harness`: run seed × task × algorithm grids and inspect their results."""

from __future__ import annotations

import dataclasses
import errno
import os
import signal
import sys
import tempfile
import typing
from pathlib import Path

import click

import algos
from harness import results, tasks
from harness.grid import MAX_SEED, GridError, build_grid, keep_legacy_names, parse_count, parse_overrides, superseded


def fail(message: str) -> typing.NoReturn:
    """Bad input: one line on stderr, exit code 2, nothing touched."""
    click.echo(f"harness: error: {message}", err=True)
    sys.exit(2)


def warn(message: str) -> None:
    click.echo(f"harness: warning: {message}", err=True)


def _csv_list(text: str | None) -> list[str]:
    return [x.strip() for x in (text or "").split(",") if x.strip()]


def _unique(values: list, option: str, notes: list[str]) -> list:
    """Each value once: a grid point given twice is one run, not two runs racing for one directory."""
    unique = list(dict.fromkeys(values))
    if len(unique) < len(values):
        notes.append(f"{option}: a value given twice is run once ({', '.join(map(str, unique))})")
    return unique


def _writable_dir(text: str, option: str) -> Path:
    """`text` as a directory that exists or can be made, checked before anything is written."""
    if not text.strip():
        fail(f"{option} is empty; give a directory, e.g. {option} results")
    path = Path(text)
    if path.exists() and not path.is_dir():
        fail(f"{option} {text}: exists and is not a directory")
    parent = path
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        fail(f"{option} {text}: {parent} is a file, not a directory")
    # os.access says yes to root and knows nothing of read-only mounts or /proc: try it.
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".harness-probe-", dir=parent))
    except OSError as e:
        fail(f"{option} {text}: cannot write in {parent} ({e.strerror})")
    return path


def _writable_file(text: str, option: str) -> Path:
    path = Path(text)
    if not text.strip():
        fail(f"{option} is empty; give a file path")
    if path.is_dir():
        fail(f"{option} {text} is a directory; give a file path")
    if path.parent.exists() and not path.parent.is_dir():
        fail(f"{option} {text}: {path.parent} is a file, not a directory")
    _writable_dir(str(path.parent), option)
    return path


class OneLineErrors(click.Group):
    """Click's usage errors as one line (`harness: error: ...`, exit 2), like the harness's own."""

    def main(self, *args, **kwargs):
        kwargs["standalone_mode"] = False
        try:
            code = super().main(*args, **kwargs)
        except click.exceptions.NoArgsIsHelpError as e:  # `harness` alone: the help, as click prints it
            click.echo(e.ctx.get_help(), err=True)
            sys.exit(2)
        except click.UsageError as e:
            hint = f" (see: {e.ctx.command_path} --help)" if e.ctx else ""
            fail(" ".join(e.format_message().split()) + hint)
        except click.ClickException as e:
            click.echo(f"harness: error: {' '.join(e.format_message().split())}", err=True)
            sys.exit(e.exit_code)
        except click.Abort:
            click.echo("aborted", err=True)
            sys.exit(1)
        sys.exit(code or 0)


@click.group(cls=OneLineErrors, context_settings={"help_option_names": ["-h", "--help"]})
def main() -> None:
    """Model-based and model-free RL side by side on the SLBO paper's tasks."""


@main.command("list")
def list_cmd() -> None:
    """Print the registered tasks, algorithms (with their settings) and figures."""
    click.echo("tasks:")
    click.echo(f"  {'name':<14} {'obs':>4} {'act':>4} {'dt':>6} {'horizon':>7}  {'reward fn':<9}  gymnasium id")
    for name in tasks.names():
        t = tasks.get_task(name)
        dt = f"{t.control_dt:.3f}" if t.control_dt else "-"
        fn = "yes" if t.reward_fn is not None else "no"
        click.echo(f"  {name:<14} {t.obs_dim:>4} {t.act_dim:>4} {dt:>6} {t.horizon:>7}  {fn:<9}  {t.env_id}")
    click.echo("algorithms:")
    for name in algos.names():
        try:
            _, settings = algos.get(name)
        except ImportError as e:
            click.echo(f"  {name:<10} (not importable: {e})")
            continue
        fields = dataclasses.fields(settings)
        click.echo(f"  {name}" + ("" if fields else "  (no settings)"))
        for f in fields:
            click.echo(f"      {f.name} = {getattr(settings, f.name)!r}  {f.metadata.get('help', '')}")
    from harness.figures import FIGURES

    click.echo("figures:")
    for name, fig in FIGURES.items():
        click.echo(f"  {name:<10} {fig.title}: {', '.join(fig.tasks)}; {len(fig.curves)} curves, "
                   f"{fig.budget:,} samples, {fig.seeds} seeds")


@main.command("check")
@click.argument("algo")
@click.option("--task", default="point", show_default=True, help="Task to check on (a registered one).")
@click.option("--budget", default=None, help="Samples per check (default: two updates under the tiny preset).")
def check_cmd(algo, task, budget) -> None:
    """Check that ALGO (e.g. a plugin's, via HARNESS_PLUGINS) meets the harness's interface:
    learn(n) takes exactly n samples, act works both ways, resume equals an uninterrupted run."""
    from algos import conformance

    if algo not in algos.names():
        fail(f"unknown algorithm {algo!r}; valid: {', '.join(algos.names())} "
             "(a plugin's module goes in HARNESS_PLUGINS)")
    if task not in tasks.names():
        fail(f"unknown task {task!r}; valid: {', '.join(tasks.names())}")
    try:
        n = parse_count(budget, "--budget") if budget else None
    except GridError as e:
        fail(str(e))
    if n is not None and n <= 0:
        fail(f"--budget must be positive, got {n}")
    outcome = conformance.run_checks(algo, task, n)
    for label, problem in outcome:
        click.echo(f"{'ok  ' if problem is None else 'FAIL'} {label}" + (f": {problem}" if problem else ""))
    failed = sum(problem is not None for _, problem in outcome)
    click.echo(f"{algo} on {task}: {len(outcome) - failed} of {len(outcome)} checks passed")
    if failed:
        sys.exit(1)


def _seed_list(seeds: str | None, seed_list: str | None) -> list[int]:
    if seed_list:
        try:
            values = [int(s) for s in _csv_list(seed_list)]
        except ValueError:
            fail(f"--seed-list {seed_list!r} must be comma-separated integers, e.g. 0,3,7")
        if any(v < 0 for v in values) or not values:
            fail(f"--seed-list {seed_list!r} must hold non-negative integers")
        return values
    try:
        n = int(seeds)
    except ValueError:
        fail(f"--seeds {seeds!r} must be a positive integer (seeds 0..N-1)")
    if n <= 0:
        fail(f"--seeds must be positive, got {n}")
    if n > MAX_SEED + 1:
        fail(f"--seeds {n} is too many; seeds are 0..{MAX_SEED}")
    return list(range(n))


@main.command("run")
@click.option("--algos", "algo_text", required=True, help="Comma-separated algorithms, e.g. slbo,sac (see `harness list`).")
@click.option("--envs", "env_text", default=",".join(tasks.PAPER_TASKS), show_default=True, help="Comma-separated tasks.")
@click.option("--seeds", default="1", show_default=True, help="Number of seeds N: runs seeds 0..N-1.")
@click.option("--seed-list", default=None, help="Explicit seeds instead of --seeds, e.g. 0,3,7.")
@click.option("--steps", default="1M", show_default=True, help="Real-sample budget per run: 1M, 200k, 50000.")
@click.option("--workers", type=int, default=os.cpu_count() or 1, show_default=True, help="Parallel runs.")
@click.option("--threads", type=int, default=1, show_default=True, help="Torch threads per worker.")
@click.option("--device", default="cpu", show_default=True, help="cpu, or cuda where present.")
@click.option("--out", default="results", show_default=True, type=click.Path(file_okay=False), help="Output directory.")
@click.option("--set", "sets", multiple=True, metavar="ALGO.FIELD=V[,V...]",
              help="Override a setting; several comma-separated values sweep it as another grid axis.")
@click.option("--eval-every", default="10k", show_default=True, help="Evaluate every this many real samples.")
@click.option("--eval-episodes", type=int, default=10, show_default=True, help="Episodes per evaluation (each mode).")
@click.option("--executor", "backend", type=click.Choice(["process", "serial", "dask"]), default="process",
              show_default=True, help="process: spawned process pool; serial: in this process (debugging); "
              "dask: a Dask cluster (local on 127.0.0.1, or --address).")
@click.option("--address", default=None, help="With --executor dask: an existing scheduler, tcp://HOST:PORT.")
@click.option("--dashboard", default=None, metavar="HOST:PORT",
              help="With --executor dask (local cluster): serve Dask's dashboard there; default: none.")
@click.option("--dry-run", is_flag=True, help="Print the grid and what would be skipped; run nothing.")
@click.option("--force", is_flag=True, help="Also replace finished runs made with other settings (old ones are kept aside).")
@click.option("--yes", is_flag=True, help="Do not ask before starting a grid estimated above an hour.")
@click.option("--preset", default=None, metavar="NAME",
              help="Named settings for every algorithm (tiny: seconds a run, for trying things; demo: make demo's); "
                   "--set wins over them.")
def run_cmd(algo_text, env_text, seeds, seed_list, steps, workers, threads, device, out, sets, eval_every,
            eval_episodes, backend, address, dashboard, dry_run, force, yes, preset) -> None:
    """Run a grid of algorithms × tasks × seeds (× swept settings); finished runs are skipped."""
    from harness import executor
    from harness.grid import estimate_seconds

    if workers <= 0:
        fail(f"--workers must be positive, got {workers}")
    if threads <= 0:
        fail(f"--threads must be positive, got {threads}")
    if address and backend != "dask":
        fail("--address needs --executor dask")
    if dashboard and (backend != "dask" or address):
        fail("--dashboard needs --executor dask without --address (a scheduler you start serves its own)")
    if address and executor.check_address(address):
        fail(executor.check_address(address))
    if backend == "dask":
        try:
            import distributed  # noqa: F401
        except ImportError:
            fail("--executor dask needs the optional Dask extra: pip install -e '.[dask]'")
    if device not in ("cpu", "cuda") and not device.startswith("cuda:"):
        fail(f"--device {device!r} is not valid; accepted: cpu, cuda, cuda:N")
    if device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            fail(f"--device {device}: no CUDA device is available here; use --device cpu")
    notes: list[str] = []
    algo_names = _unique(_csv_list(algo_text), "--algos", notes)
    env_names = _unique(_csv_list(env_text), "--envs", notes)
    if not algo_names:
        fail("--algos is empty; valid: " + ", ".join(algos.names()))
    if not env_names:
        fail("--envs is empty; valid: " + ", ".join(tasks.names()))
    try:
        budget = parse_count(steps, "--steps")
        every = parse_count(eval_every, "--eval-every")
        overrides = parse_overrides(sets, algo_names, notes) if sets else {}
        named = {a: set(fields) for a, fields in overrides.items()}  # what the user set: in run names
        if preset is not None:
            if preset not in algos.PRESETS:
                fail(f"unknown preset {preset!r}; valid: {', '.join(algos.PRESETS)}")
            for a in algo_names:
                if a in algos.names():
                    for key, value in algos.preset(a, preset).items():
                        overrides.setdefault(a, {}).setdefault(key, [value])
        seed_values = _unique(_seed_list(seeds, seed_list), "--seed-list", notes)
        specs = build_grid(algo_names, env_names, seed_values, budget, overrides, every,
                           eval_episodes, device, threads, preset=preset, named=named)
    except GridError as e:
        fail(str(e))
    out_path = _writable_dir(out, "--out")
    specs, legacy = keep_legacy_names(specs, out_path)
    if legacy:
        notes.append(f"{legacy} run(s) begun before run names were shortened keep their directories "
                     "(named with every setting)")
    for note in notes:
        click.echo(f"harness: note: {note}", err=True)
    todo, done, conflicts = executor.plan(specs, out_path)
    resumed = {s.run_name: executor.samples_done(s, out_path) for s in todo}
    hours = estimate_seconds(todo, resumed) / 3600
    if hours >= 0.05:  # a grid of minutes needs no estimate
        click.echo(f"{len(todo)} run(s) to run: estimated {hours:.1f} core-hours at the measured speeds, "
                   f"about {hours / max(workers, 1):.1f} h on {workers} worker(s)")
    if hours / max(workers, 1) > 1 and not (yes or dry_run) and not click.confirm("start?", default=False):
        fail("not started (pass --yes to start without asking)")
    if dry_run:
        marks = {s.run_name: "skip (finished)" for s in done}
        marks.update({s.run_name: f"resume ({resumed[s.run_name]:,} of {s.budget:,} done)" for s in todo
                      if resumed[s.run_name]})
        marks.update({s.run_name: "run (unfinished one, other settings: kept aside)" for s in todo
                      if executor.begun_with_other_settings(s, out_path)})
        marks.update({s.run_name: "CONFLICT (finished with other settings)" for s, _ in conflicts})
        for s in specs:
            click.echo(f"{marks.get(s.run_name, 'run'):<48} {out_path / s.run_name}")
        click.echo(f"{len(specs)} runs: {len(todo)} to run, {len(done)} finished, {len(conflicts)} conflicting")
        return
    if conflicts and not force:
        first = conflicts[0][0].run_name
        fail(f"{len(conflicts)} finished run(s) in {out} were made with other settings or an older settings "
             f"schema (e.g. {first}); "
             "use another --out, or --force to replace them (the old runs are kept aside)")
    # SIGTERM (kill, a scheduler's stop) is handled as Ctrl-C: runs marked interrupted, workers stopped.
    signal.signal(signal.SIGTERM, _terminate)
    try:
        outcome = executor.run_grid(specs, out_path, workers=workers, threads=threads, backend=backend,
                                    force=force, echo=click.echo, address=address, dashboard=dashboard)
    except KeyboardInterrupt as e:
        terminated = isinstance(e, executor.Terminated)
        click.echo(f"{'terminated' if terminated else 'interrupted'}; rerun the same command to resume", err=True)
        sys.exit(143 if terminated else 130)
    except executor.DaskUnavailable as e:
        fail(str(e))
    except OSError as e:
        _stop_on_disk_full(e)
    if outcome["busy"]:
        click.echo(f"{len(outcome['busy'])} run(s) were running in another process and were left to it", err=True)
    if outcome["failed"]:
        click.echo(f"{len(outcome['failed'])} run(s) failed: " + ", ".join(outcome["failed"]), err=True)
        click.echo("see each run's status.json and run.log; rerun the same command to retry them", err=True)
        sys.exit(1)


def _terminate(signum, frame) -> None:
    from harness import executor

    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # once: the clean-up that follows must not be cut short
    raise executor.Terminated()


def _stop_on_disk_full(e: OSError) -> typing.NoReturn:
    """A full disk stops the whole grid (every run would hit it) with one line; the runs resume."""
    from harness import executor

    if not isinstance(e, executor.DiskFull) and e.errno != errno.ENOSPC:
        raise e
    click.echo(f"harness: error: the grid stopped: {e.args[0] if isinstance(e, executor.DiskFull) else e}; "
               "free some space and rerun the same command to resume", err=True)
    sys.exit(1)


@main.command("figure")
@click.argument("name")
@click.option("--budget", default=None, help="Scale the budget down (e.g. 100k); the title says so.")
@click.option("--seeds", type=int, default=None, help="Fewer seeds than the paper's 10; the title says so.")
@click.option("--envs", "env_text", default=None,
              help="These tasks instead of the figure's (others are allowed; the title says so).")
@click.option("--out", default="results", show_default=True, help="Experiments land in OUT/NAME.")
@click.option("--workers", type=int, default=os.cpu_count() or 1, show_default=True)
@click.option("--eval-every", default=None, help="Default: budget / 20, at most 10k.")
@click.option("--eval-episodes", type=int, default=10, show_default=True)
@click.option("--band", type=click.Choice(["std", "se", "ci95"]), default="std", show_default=True)
@click.option("--mode", type=click.Choice(["stochastic", "deterministic"]), default="stochastic", show_default=True)
@click.option("--draw-only", is_flag=True, help="Draw from the runs that exist; run nothing.")
@click.option("--yes", is_flag=True, help="Do not ask before starting a grid estimated above an hour.")
def figure_cmd(name, budget, seeds, env_text, out, workers, eval_every, eval_episodes, band, mode, draw_only, yes) -> None:
    """Run the missing runs of a paper figure, then draw it (PNG + PDF in OUT/NAME)."""
    from harness import analysis, executor, figures, plots

    if name not in figures.FIGURES:
        fail(f"unknown figure {name!r}; valid: {', '.join(figures.FIGURES)}")
    spec = figures.FIGURES[name]
    try:
        steps = parse_count(budget, "--budget") if budget else spec.budget
        n_seeds = seeds if seeds is not None else spec.seeds
        if steps <= 0 or n_seeds <= 0:
            fail("--budget and --seeds must be positive")
        task_names = tuple(_csv_list(env_text)) or spec.tasks
        unknown = [t for t in task_names if t not in tasks.names()]
        if unknown:
            fail(f"unknown task {unknown[0]!r}; valid: {', '.join(tasks.names())} ({name}'s own: {', '.join(spec.tasks)})")
        beyond = [t for t in task_names if t not in spec.tasks]  # allowed (a scaled-down try); the title says so
        every = parse_count(eval_every, "--eval-every") if eval_every else max(min(10_000, steps // 20), 1)
        curve_runs, ref_runs = figures.runs_for(spec, steps, n_seeds, every, eval_episodes, task_names)
    except GridError as e:
        fail(str(e))
    folder = _writable_dir(out, "--out") / name
    curve_runs = keep_legacy_names(curve_runs, folder)[0]
    ref_runs = keep_legacy_names(ref_runs, folder / "reference")[0]
    scaled = steps != spec.budget or n_seeds != spec.seeds or task_names != spec.tasks
    title = spec.title + (f" (scaled down: {steps:,} samples, {n_seeds} seed(s); full figure: {spec.budget:,}, "
                          f"{spec.seeds})" if scaled else "")
    if beyond:
        title += f"; {', '.join(beyond)} not in the paper's figure"
    if not draw_only:
        todo = [s for group, sub in ((curve_runs, folder), (ref_runs, folder / "reference"))
                for s in executor.plan(group, sub)[0]]
        hours = figures.estimate_seconds(todo) / 3600
        click.echo(f"{name}: {len(curve_runs) + len(ref_runs)} runs, {len(todo)} to run; estimated "
                   f"{hours:.1f} core-hours, about {hours / max(workers, 1):.1f} h on {workers} worker(s)")
        if hours / max(workers, 1) > 1 and not yes and not click.confirm("start?", default=False):
            sys.exit(1)
        failed = []
        for group, sub in ((curve_runs, folder), (ref_runs, folder / "reference")):
            if not group:
                continue
            if executor.plan(group, sub)[2]:
                fail(f"finished runs in {sub} were made with other settings; use another --out")
            try:
                failed += executor.run_grid(group, sub, workers=workers, echo=click.echo)["failed"]
            except OSError as e:
                _stop_on_disk_full(e)
        if failed:
            click.echo(f"{len(failed)} run(s) failed; the figure shows the others", err=True)
    try:
        df = analysis.load_evals([folder], warn, superseded)
    except analysis.NoResults as e:
        fail(str(e))
    df = df[~df["run_dir"].str.contains("/reference/")]
    names = {data: figures.curve_label(c) for c in spec.curves for data in figures.data_labels(c)}
    df = df[df["label"].isin(names)].assign(label=lambda d: d["label"].map(names))
    reference = None
    if spec.reference and (folder / "reference").is_dir():
        ref = analysis.load_evals([folder / "reference"], warn, superseded)
        column = analysis.MODES[mode]
        final = ref.sort_values("steps").groupby(analysis.RUN_KEYS).tail(1)
        reference = final.groupby("task")[column].mean().to_dict()
    curves = [(figures.curve_label(c), c.algo) for c in spec.curves]
    paths = plots.draw(df, list(task_names), curves, title, folder / name, band, mode, reference,
                       spec.reference.name if spec.reference else "")
    for p in paths:
        click.echo(f"wrote {p}")


@main.command("compare")
@click.argument("directories", nargs=-1, required=True)
@click.option("--at", "at_text", default=None, help="Budgets to compare at, e.g. 100k,200k (default: the last common one).")
@click.option("--mode", type=click.Choice(["stochastic", "deterministic"]), default="stochastic", show_default=True)
@click.option("--reference", default="trpo", show_default=True, help="Algorithm whose score is 1 in normalised scores.")
@click.option("--reach", "reach_items", multiple=True, metavar="TASK=RETURN",
              help="Samples needed to reach RETURN on TASK (default: the reference's final mean return).")
@click.option("--out", default=None, help="Where to write compare_*.csv and compare.md (default: the first directory).")
def compare_cmd(directories, at_text, mode, reference, reach_items, out) -> None:
    """Compare algorithms across result directories: per-task returns, IQM, P(improvement)."""
    from harness import compare

    try:
        budgets = [parse_count(b, "--at") for b in _csv_list(at_text)] or None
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
        out_dir = _writable_dir(out or directories[0], "--out")
        tables = compare.compare(list(directories), budgets, mode, reference, reach, warn, superseded)
    except (GridError, compare.NoResults) as e:
        fail(str(e))
    click.echo(compare.format_terminal(tables))
    for p in compare.write(tables, out_dir):
        click.echo(f"wrote {p}")


@main.command("plot")
@click.argument("directories", nargs=-1, required=True)
@click.option("--out", "out_stem", required=True, help="Output file stem: writes STEM.png and STEM.pdf.")
@click.option("--envs", "env_text", default=None, help="Only these tasks (default: every task found).")
@click.option("--algos", "algo_text", default=None, help="Only these algorithms (default: every one found).")
@click.option("--title", default="Learning curves", show_default=True)
@click.option("--band", type=click.Choice(["std", "se", "ci95"]), default="std", show_default=True)
@click.option("--mode", type=click.Choice(["stochastic", "deterministic"]), default="stochastic", show_default=True)
def plot_cmd(directories, out_stem, env_text, algo_text, title, band, mode) -> None:
    """Learning curves (one panel per task) of whatever runs lie below DIRECTORIES."""
    from harness import analysis, plots

    _writable_file(out_stem, "--out")
    try:
        df = analysis.load_evals(list(directories), warn, superseded)
    except analysis.NoResults as e:
        fail(str(e))
    for column, text, name in (("task", env_text, "--envs"), ("algo", algo_text, "--algos")):
        wanted = _csv_list(text)
        found = sorted(df[column].unique())
        unknown = [w for w in wanted if w not in found]
        if unknown:
            fail(f"{name}: {', '.join(unknown)} not in the results; found: {', '.join(found)}")
        if wanted:
            df = df[df[column].isin(wanted)]
    curves = list(df[["label", "algo"]].drop_duplicates().itertuples(index=False, name=None))
    tasks = list(dict.fromkeys(df["task"]))
    for p in plots.draw(df, tasks, curves, title, Path(out_stem), band, mode):
        click.echo(f"wrote {p}")


@main.command("collect")
@click.argument("directory")
@click.option("--output", default=None, help="CSV path (default: DIRECTORY/evaluations.csv).")
def collect_cmd(directory, output) -> None:
    """One tidy CSV of every evaluation row below DIRECTORY."""
    from harness import analysis

    path = _writable_file(output or str(Path(directory) / "evaluations.csv"), "--output")
    try:
        df = analysis.load_evals([directory], warn, superseded)
    except analysis.NoResults as e:
        fail(str(e))
    df.drop(columns=["label"]).to_csv(path, index=False)
    click.echo(f"wrote {path}: {len(df)} rows from {df.groupby(analysis.RUN_KEYS).ngroups} runs")


@main.command("status")
@click.argument("directory", type=click.Path())
def status_cmd(directory: str) -> None:
    """One row per run: state, steps, last return, wall time.

    A run whose status says running but whose lock no process holds was stopped mid-way (killed,
    machine restarted): it shows as "stopped"; `harness run` with the same grid resumes it."""
    runs = results.find_runs(Path(directory))
    if not runs:
        fail(f"no runs found in {directory} (a run directory holds {results.CONFIG})")
    rows = []
    for run in runs:
        st, problem = results.load_status(run)
        st = st or {}
        if problem:  # one damaged file must not hide the rest of the grid
            st = {"state": "unknown", "error": f"status.json unusable: {problem}"}
        elif results.eval_problem(run, st):
            st = {**st, "state": "damaged", "error": results.eval_problem(run, st)}
        if st.get("state") == "running" and not results.is_locked(run):
            st["state"] = "stopped"
        ret = st.get("last_return")
        wall = st.get("wall_time")
        rows.append((str(run.relative_to(directory)), st.get("state", "unknown"), str(st.get("steps", 0)),
                     f"{ret:.1f}" if ret is not None else "-", f"{wall:.0f}s" if wall else "-",
                     (st.get("error") or "")[:100]))
    widths = [max(len(r[i]) for r in rows + [("run", "state", "steps", "return", "wall", "error")]) for i in range(6)]
    for r in [("run", "state", "steps", "return", "wall", "error")] + rows:
        click.echo("  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip())


if __name__ == "__main__":
    main()
