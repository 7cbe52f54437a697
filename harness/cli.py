"""`harness`: run seed × task × algorithm grids and inspect their results."""

from __future__ import annotations

import dataclasses
import errno
import signal
import sys
import typing
from pathlib import Path

import click

import algos
from harness import cli_readers, tasks
from harness.cli_common import csv_list, fail, output_failed, warn
from harness.cli_options import execution, grid_options, parse_duration, request_of, say_notes
from harness.record import outputs, plugins, results
from harness.record.figures import FigureSpec
from harness.record.threads import command_threads, configure_process
from harness.running import plan, stopping
from harness.running.grid import GridError, parse_count
from harness.running.stopping import CHECK_TIMEOUT


class OneLineErrors(click.Group):
    """Click's usage errors as one line (`harness: error: ...`, exit 2), like the harness's own."""

    def main(self, *args, **kwargs):
        kwargs["standalone_mode"] = False
        try:
            plugins.check()  # a broken $HARNESS_PLUGINS: one line for every command
        except plugins.PluginError as e:
            fail(str(e))
        try:
            code = super().main(*args, **kwargs)
        except click.exceptions.NoArgsIsHelpError as e:  # `harness` alone: the help, as click prints it
            click.echo(e.ctx.get_help(), err=True)
            sys.exit(2)
        except (GridError, outputs.OutputError) as e:
            fail(str(e))
        except OSError as e:
            if e.errno != errno.ENAMETOOLONG:
                raise
            # a path longer than the system takes, wherever it is met: one line, the path cut short
            where = results.shown(e.filename or "")
            fail(f"a path is too long for this system ({e.strerror}): {where[:60]}{'...' if len(where) > 60 else ''}")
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
@click.version_option(__import__("harness").__version__, "--version", prog_name="harness", message="%(prog)s %(version)s")
def main() -> None:
    """Model-based and model-free RL side by side on the SLBO paper's tasks."""
    configure_process(command_threads())  # this process's threads, inherited by the workers it spawns


@main.command("list")
@click.argument("name", required=False)
def list_cmd(name) -> None:
    """The registered tasks, algorithms, presets and figures, one line each; with NAME (a task, an
    algorithm, a preset or a figure) that one in full: an algorithm's every setting with its
    default and meaning, a variant's settings that differ from the algorithm it varies."""
    from harness.record.figures import FIGURES

    if name is None:
        _list_all(FIGURES)
    elif name in tasks.names():
        click.echo(_TASK_HEADER)
        _list_task(name, full=True)
    elif name in algos.names():
        _list_algorithm(name)
    elif name in algos.PRESETS or name in FIGURES:  # `demo` is both
        _list_preset_or_figure(name, FIGURES)
    else:
        kinds = {"tasks": tasks.names(), "algorithms": algos.names(), "presets": list(algos.PRESETS), "figures": list(FIGURES)}
        fail(f"{name!r} is no task, algorithm, preset or figure; " + "; ".join(f"{k}: {', '.join(v)}" for k, v in kinds.items()))


def _list_preset_or_figure(name: str, figures) -> None:
    if name in algos.PRESETS:
        click.echo(f"preset {name}" + (f": {algos.preset_run(name)}" if algos.preset_run(name) else ""))
        for algo, values in algos.PRESETS[name].items():
            click.echo(f"  {algo}: " + ", ".join(f"{k}={v!r}" for k, v in values.items()))
    if name in figures:
        fig = figures[name]
        click.echo(f"figure {name}: {fig.title}; {fig.budget:,} samples, {fig.seeds} seeds, {fig.n_runs} runs")
        click.echo(f"  tasks: {', '.join(fig.tasks)}")
        for curve in fig.curves + ((fig.dotted,) if fig.dotted else ()):
            click.echo(f"  {curve.name or curve.algo}: {curve.algo}" + "".join(f" {k}={v!r}" for k, v in curve.overrides))


def _list_all(figures) -> None:
    click.echo("tasks:")
    click.echo(_TASK_HEADER)
    for task in tasks.names():
        _list_task(task)
    click.echo("algorithms (`harness list ALGO`: its settings):")
    for algo in algos.names():
        base = _varies(algo)
        try:
            _, settings = algos.get(algo)
        except ImportError as e:
            click.echo(f"  {algo:<16} (not importable: {e})")
            continue
        what = f"{base} with {_changes(algo, base)}" if base else f"{len(dataclasses.fields(settings))} settings"
        click.echo(f"  {algo:<16} {what}")
    click.echo("presets (`harness list PRESET`: what each sets):")
    for preset, values in algos.PRESETS.items():
        own = algos.preset_run(preset)
        click.echo(f"  {preset:<16} for {', '.join(values)}" + (f"; {own}" if own else ""))
    click.echo("figures (`harness list FIGURE`: its curves):")
    for fig_name, fig in figures.items():
        click.echo(f"  {fig_name:<16} {fig.title}: {len(fig.curves)} curves, {fig.budget:,} samples, {fig.seeds} seeds")


_TASK_HEADER = f"  {'name':<14} {'obs':>4} {'act':>4} {'dt':>6} {'horizon':>7}  {'reward fn':<9}  gymnasium id"


def _list_task(name: str, full: bool = False) -> None:
    t = tasks.get_task(name)
    dt = f"{t.control_dt:.3f}" if t.control_dt else "-"
    fn = "yes" if t.reward_fn is not None else "no"
    click.echo(
        f"  {name:<14} {t.obs_dim:>4} {t.act_dim:>4} {dt:>6} {t.horizon:>7}  {fn:<9}  {t.env_id}"
        + (f"  {t.description}" if t.description else "")
    )
    if t.differences and full:
        click.echo(f"  {'':<14} differs from rllab: {t.differences}")


def _varies(algo: str) -> str | None:
    """The algorithm `algo` is a variant of (the first registered with its class), or None."""
    module, cls_name, _ = algos.REGISTRY[algo]
    first = next(n for n in algos.names() if algos.REGISTRY[n][:2] == (module, cls_name))
    return None if first == algo else first


def _changes(algo: str, base: str) -> str:
    (_, mine), (_, theirs) = algos.get(algo), algos.get(base)
    changed = [f.name for f in dataclasses.fields(mine) if getattr(mine, f.name) != getattr(theirs, f.name)]
    return ", ".join(f"{k}={getattr(mine, k)!r}" for k in changed) or "the same settings"


def _list_algorithm(algo: str) -> None:
    base = _varies(algo)
    try:
        _, settings = algos.get(algo)
    except ImportError as e:
        fail(f"{algo} is registered but not importable: {e}")
    if base:
        click.echo(f"{algo}: {base} with {_changes(algo, base)} (its other settings: `harness list {base}`)")
        return
    fields = dataclasses.fields(settings)
    click.echo(f"{algo}" + ("" if fields else "  (no settings)"))
    for f in fields:
        click.echo(f"    {f.name} = {getattr(settings, f.name)!r}  {f.metadata.get('help', '')}")


@main.command("check")
@click.argument("algo")
@click.option("--task", default="point", show_default=True, help="Task to check on (a registered one).")
@click.option("--budget", default=None, help="Samples per check (default: two updates under the tiny preset).")
@click.option(
    "--timeout",
    default=None,
    metavar="DURATION",
    help="Each check runs in a process of its own; one that takes longer (90s, 30m) fails.  [default: "
    f"{CHECK_TIMEOUT / 60:.0f}m]",
)
def check_cmd(algo, task, budget, timeout) -> None:
    """Check that ALGO (e.g. a plugin's, via HARNESS_PLUGINS) meets the harness's interface:
    learn(n) takes exactly n samples, act works both ways, resume equals an uninterrupted run, and
    a finished run extended to a larger budget equals a run straight to it, on and off the
    evaluation grid (where ALGO says so). Each check runs in its own process: one whose algorithm
    hangs, exits or is killed fails with a line that says so."""
    from harness.running import checks

    if algo not in algos.names():
        fail(f"unknown algorithm {algo!r}; valid: {', '.join(algos.names())} (a plugin's module goes in HARNESS_PLUGINS)")
    if task not in tasks.names():
        fail(f"unknown task {task!r}; valid: {', '.join(tasks.names())}")
    try:
        n = parse_count(budget, "--budget") if budget else None
    except GridError as e:
        fail(str(e))
    if n is not None and n <= 0:
        fail(f"--budget must be positive, got {n}")
    limit = CHECK_TIMEOUT if timeout is None else parse_duration(timeout, "--timeout")
    outcome = checks.run_checks(algo, task, n, limit)
    for label, problem in outcome:
        click.echo(f"{'ok  ' if problem is None else 'FAIL'} {label}" + (f": {problem}" if problem else ""))
    failed = sum(problem is not None for _, problem in outcome)
    click.echo(f"{algo} on {task}: {len(outcome) - failed} of {len(outcome)} checks passed")
    if failed:
        sys.exit(1)


def _admit(grid: "plan.Plan", how, opts: dict, what: str = "", force_offered: bool = True) -> bool:
    """The plan's admission (`Plan.admission`, as every door has it): its cost line; the dry run
    (True: nothing more to do); else its refusal (one line, exit 2), or the question before a grid
    above an hour (without a terminal to ask on, not started unless --yes)."""
    admission = grid.admission(how, opts["yes"] or opts["dry_run"], what=what, force_offered=force_offered)
    if admission.cost:
        click.echo(admission.cost)
    if opts["dry_run"]:
        for line in admission.dry_run:
            click.echo(line)
        return True
    if admission.refusal:
        fail(admission.refusal)
    if admission.ask:
        if not sys.stdin.isatty():
            fail(admission.not_started("pass --yes to start it without asking"))
        if not click.confirm("start?", default=False):
            fail("not started (pass --yes to start without asking)")
    return False


def _execute(plans: list, how) -> list[str]:
    """Execute each plan (one output directory each); the failed runs' names. SIGTERM (kill, a
    scheduler's stop) is handled as Ctrl-C: runs marked interrupted, workers stopped."""
    from harness.running import dask_cluster, executor

    signal.signal(signal.SIGTERM, _terminate)
    failed, busy = [], []
    try:
        for grid in plans:
            if not grid.entries:
                continue
            outcome = executor.execute(grid, how, click.echo)
            failed += outcome.failed
            busy += outcome.busy
    except KeyboardInterrupt as e:
        terminated = isinstance(e, stopping.Terminated)
        click.echo(f"{'terminated' if terminated else 'interrupted'}; rerun the same command to resume", err=True)
        sys.exit(143 if terminated else 130)
    except (executor.DaskUnavailable, executor.UnsafeRunDir, executor.Conflict) as e:
        fail(str(e))
    except dask_cluster.SchedulerLost as e:
        click.echo(
            f"harness: error: {e}; the runs in flight were interrupted; rerun the same command "
            "against a running scheduler to resume them",
            err=True,
        )
        sys.exit(1)
    except OSError as e:
        _stop_on_disk_full(e)
    if busy:
        click.echo(f"{len(busy)} run(s) were running in another process and were left to it", err=True)
    _say_kept(plans)
    return failed


def _say_kept(plans: list) -> None:
    """One line on what the grid's finished runs keep so that a larger --steps grows them."""
    kept = results.kept_checkpoints(e.run_dir for grid in plans for e in grid.entries if e.action is not plan.Action.REUSE)
    if kept:
        where = " ".join(sorted({str(e.out) for grid in plans for e in grid.entries}))
        click.echo(
            f"{len(kept)} finished run(s) keep their whole checkpoint ({results.size_text(sum(n for _, n in kept))}), "
            f"so that a larger --steps grows them; `harness prune {where}` drops them"
        )


def _grid_file(ctx: click.Context, param, value):
    """`--config FILE`: a TOML file of `harness run`'s options (its keys the options' names, lists
    for lists), read before the others as their defaults: an option on the command line wins."""
    import tomllib

    if value is None:
        return None
    try:
        data = tomllib.loads(results.read_bytes(Path(value)).decode("utf-8"))
    except (OSError, UnicodeDecodeError) as e:
        fail(f"--config {value}: cannot read it ({getattr(e, 'strerror', None) or e})")
    except tomllib.TOMLDecodeError as e:
        fail(f"--config {value}: not TOML ({str(e).splitlines()[0]})")
    table = data.get("run", data) if isinstance(data.get("run", data), dict) else {}
    params = {o.lstrip("-").replace("-", "_"): p for p in ctx.command.params for o in p.opts if o.startswith("--")}
    given = {}
    for key, v in table.items():
        p = params.get(str(key).replace("-", "_"))
        if p is None or p.name in ("config", "dry_run", "yes"):
            usable = ", ".join(sorted(k for k, q in params.items() if q.name not in ("config", "dry_run", "yes")))
            fail(f"--config {value}: no option {key!r} (the keys are the options' names: {usable})")
        if isinstance(v, list) and not p.multiple:
            v = ",".join(map(str, v))
        elif not isinstance(v, (list, bool)) and isinstance(p.type, click.types.StringParamType):
            v = str(v)
        given[p.name] = v
    ctx.default_map = {**(ctx.default_map or {}), **given}
    return value


def _keep_grid_file(config: str, out: Path) -> None:
    """The grid's config file, kept beside its runs as OUT/grids/<digest>.toml (never overwritten)."""
    from harness.record.identity import digest

    text = results.read_bytes(Path(config)).decode("utf-8")
    path = out / "grids" / f"{digest(text)}.toml"
    outputs.refuse_linked_dirs([out / "grids"])
    outputs.refuse_unsafe([path])
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        with results.atomic_file(path) as f:
            f.write(text)
    click.echo(f"the grid's --config is kept as {path}")


@main.command("run")
@click.option(
    "--config",
    default=None,
    metavar="FILE.toml",
    is_eager=True,
    expose_value=True,
    callback=_grid_file,
    help='Options from a TOML file (keys: the options\' names, e.g. algos = ["slbo", "sac"], steps = "200k", '
    'set = ["slbo.multi_step=1,2"]); options on the command line win. Kept in OUT/grids/.',
)
@click.option("--algos", "algo_text", required=True, help="Comma-separated algorithms, e.g. slbo,sac (see `harness list`).")
@click.option("--envs", "env_text", default=",".join(tasks.PAPER_TASKS), show_default=True, help="Comma-separated tasks.")
@click.option("--seeds", default=str(plan.DEFAULT_SEEDS), show_default=True, help="Number of seeds N: runs seeds 0..N-1.")
@click.option("--seed-list", default=None, help="Explicit seeds instead of --seeds, e.g. 0,3,7.")
@click.option(
    "--steps",
    default=None,
    show_default=plan.count_text(plan.DEFAULT_BUDGET),
    help="Real-sample budget per run: 1M, 200k, 50000 (a preset may set its own).",
)
@click.option("--out", default=results.DEFAULT_OUT, show_default=True, type=click.Path(file_okay=False), help="Output directory.")
@click.option(
    "--set",
    "sets",
    multiple=True,
    metavar="ALGO.FIELD=V[,V...]",
    help="Override a setting; several comma-separated values sweep it as another grid axis.",
)
@click.option(
    "--eval-every",
    default=None,
    help=f"Evaluate every this many real samples (default: {plan.count_text(plan.DEFAULT_EVAL_EVERY)}, or a tenth "
    "of a smaller budget; a preset may set its own).",
)
@click.option("--force", is_flag=True, help="Also replace finished runs made with other settings (old ones are kept aside).")
@grid_options
def run_cmd(config, algo_text, env_text, seeds, seed_list, steps, out, sets, eval_every, force, **opts) -> None:
    """Run a grid of algorithms × tasks × seeds (× swept settings); finished runs are skipped."""
    how = execution(opts, force)
    request = request_of(algo_text, env_text, seeds, seed_list, steps, eval_every, sets, opts)
    out_path = outputs.writable_dir(out, "--out")
    grid = plan.Plan.of(request.specs(), out_path)
    if _admit(grid, how, opts):
        return
    if config is not None:
        _keep_grid_file(config, out_path)
    failed = _execute([grid], how)
    if failed:
        click.echo(f"{len(failed)} run(s) failed: " + ", ".join(failed), err=True)
        click.echo("see each run's status.json and run.log; rerun the same command to retry them", err=True)
        sys.exit(1)


def _terminate(signum, frame) -> None:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # once: the clean-up that follows must not be cut short
    raise stopping.Terminated()


def _stop_on_disk_full(e: OSError) -> typing.NoReturn:
    """A full disk stops the whole grid (every run would hit it) with one line; the runs resume."""
    if not isinstance(e, stopping.DiskFull) and e.errno != errno.ENOSPC:
        raise e
    click.echo(
        f"harness: error: the grid stopped: {e.args[0] if isinstance(e, stopping.DiskFull) else e}; "
        "free some space and rerun the same command to resume",
        err=True,
    )
    sys.exit(1)


@main.command("figure")
@click.argument("name")
@click.option("--budget", default=None, help="Scale the budget down (e.g. 100k); the title says so.")
@click.option("--seeds", default=None, help="Fewer seeds than the figure's (the paper's 10); the title says so.")
@click.option(
    "--envs", "env_text", default=None, help="These tasks instead of the figure's (others are allowed; the title says so)."
)
@click.option(
    "--out",
    default=results.DEFAULT_OUT,
    show_default=True,
    help="Experiments land in OUT/NAME, a scaled-down figure's in OUT/NAME-BUDGET (e.g. results/figure1-100k).",
)
@click.option(
    "--from",
    "from_dirs",
    multiple=True,
    metavar="DIR",
    help="Reuse the finished runs below DIR (curated or cluster results) whose result hash is the one "
    "the figure needs; runs of other hashes are never pooled. Repeatable.",
)
@click.option(
    "--eval-every",
    default=None,
    help=f"Default: the figure's own interval ({plan.count_text(FigureSpec.eval_every)} for the paper's) where the "
    "budget holds ten of them, else a tenth of the budget.",
)
@click.option("--band", type=click.Choice(["std", "se", "ci95"]), default="std", show_default=True)
@click.option("--mode", type=click.Choice(["stochastic", "deterministic"]), default="stochastic", show_default=True)
@click.option("--draw-only", is_flag=True, help="Draw from the runs that exist; run nothing.")
@click.option(
    "--normaliser",
    type=click.Choice(["dotted", "same-budget"]),
    default="dotted",
    show_default=True,
    help="The aggregate figure's 1 per task: TRPO after the dotted line's budget (the paper's), or TRPO "
    "at the figure's budget; random is 0.",
)
@grid_options
def figure_cmd(name, budget, seeds, env_text, out, from_dirs, eval_every, band, mode, draw_only, normaliser, **opts) -> None:
    """Run the missing runs of a paper figure (`harness run` with the figure's grid), then draw it:
    OUT/NAME/NAME.png and .pdf (OUT/NAME-BUDGET/ for a scaled-down budget), the aggregate figure,
    the compare tables and, for figure1, claims.md."""
    from harness.reading import analysis, assemble
    from harness.record import figures
    from harness.running import figure_runs

    how = execution(opts)
    spec, runs = _figure_runs(name, env_text, seeds, budget, eval_every, opts)
    curve_runs, dotted_runs = runs.curve_runs, runs.dotted_runs
    sources = []
    for d in from_dirs:
        if not Path(d).is_dir():
            fail(f"--from {d}: not a directory (give a folder of runs, e.g. results/curated/figure1-100k/runs)")
        sources.append(Path(d))
    folder = outputs.writable_dir(out, "--out") / figure_runs.folder_name(spec, runs.budget)
    outputs.refuse_linked_dirs([folder, folder / figures.DOTTED_DIR])
    reusable = plan.Reusable.below(sources)
    plans = [
        plan.Plan.of(curve_runs, folder, reusable.by_hash),
        plan.Plan.of(dotted_runs, folder / figures.DOTTED_DIR, reusable.by_hash),
    ]
    # runs that differ from the wanted ones in one setting only (below --from or in the figure's folder)
    near = plan.Reusable.below(sources + [folder]).near_misses((curve_runs, 1), (dotted_runs, spec.dotted_factor))
    for line in near:
        warn(line)
    if not draw_only and _run_figure(name, plans, how, opts):
        return  # a dry run
    outputs.refuse_unsafe([folder / f.format(name=name) for f in assemble.OUTPUTS])
    try:
        assemble.draw(
            spec,
            name,
            folder,
            sources,
            curve_runs,
            dotted_runs,
            runs.labels,
            runs.budget,
            len(runs.seeds),
            runs.tasks,
            band,
            mode,
            warn,
            click.echo,
            normaliser,
            runs.also_runs,
        )
    except analysis.NoResults as e:
        fail(str(e) + (f"; {near[0]}" if near else ""))
    except OSError as e:
        output_failed(e)


def _figure_runs(name: str, env_text, seeds, budget, eval_every, opts: dict):
    """(the figure, its runs): each curve a request of the figure's tasks (or those given), seeds,
    budget and evaluation, checked as `harness run` checks a grid (one line, exit 2)."""
    from harness.record import figures
    from harness.running import figure_runs

    if name not in figures.FIGURES:
        fail(f"unknown figure {name!r}; valid: {', '.join(figures.FIGURES)}")
    spec = figures.FIGURES[name]
    try:
        runs = figure_runs.requests_for(
            spec,
            csv_list(env_text) if env_text is not None else None,
            seeds,
            budget,
            eval_every,
            opts["eval_episodes"],
            opts["preset"],
            opts["device"],
            opts["threads"],
        )
    except GridError as e:
        fail(str(e))
    say_notes(runs.notes)
    return spec, runs


def _run_figure(name: str, plans: list, how, opts: dict) -> bool:
    """The figure's runs that are not there yet (its curves' plan and its dotted line's): the dry
    run (True), or the runs (False: the figure is drawn from what finished)."""
    both = plans[0] + plans[1]
    total, reused = len(both.entries), len(both.reused)
    click.echo(
        f"{name}: {total} runs ({len(plans[0].entries)} curve runs, {len(plans[1].entries)} for the dotted line); "
        f"{reused} reused from --from, {len(both.to_run())} to run"
    )
    if _admit(both, how, opts, f"{name}: ", force_offered=False):
        return True
    failed = _execute(plans, how)
    if failed:
        click.echo(f"{len(failed)} run(s) failed; the figure shows the others", err=True)
    return False


@main.command("prune")
@click.argument("directory", type=click.Path())
@click.option("--dry-run", is_flag=True, help="Say what would be dropped; drop nothing.")
def prune_cmd(directory: str, dry_run: bool) -> None:
    """Drop the whole checkpoints that finished runs below DIRECTORY keep (each keeps its agent,
    agent.pt, and every record); such a run can then no longer grow to a larger --steps.
    Unfinished runs keep theirs: they resume from them."""
    runs = results.find_runs(Path(directory))
    if not runs:
        fail(f"no runs found in {directory} (a run directory holds {results.CONFIG})")
    kept = results.kept_checkpoints(runs)
    for run_dir, size in kept:
        if not dry_run:
            lock = results.RunLock(run_dir)
            if not lock.acquire():
                warn(f"{results.shown(run_dir)} is running in another process; left as it is")
                continue
            try:
                (run_dir / results.CHECKPOINT).unlink(missing_ok=True)
            finally:
                lock.release()
        verb = "would drop" if dry_run else "dropped"
        click.echo(f"{verb} {results.shown(run_dir / results.CHECKPOINT)} ({results.size_text(size)})")
    total = results.size_text(sum(n for _, n in kept))
    click.echo(f"{len(kept)} checkpoint(s) of finished runs, {total}: {'nothing dropped (--dry-run)' if dry_run else 'dropped'}")


@main.command("status")
@click.argument("directory", type=click.Path())
def status_cmd(directory: str) -> None:
    """One row per run: state, steps, last return, wall time.

    A run whose status says running but whose lock no process holds was stopped mid-way (killed,
    machine restarted): it shows as "stopped"; `harness run` with the same grid resumes it."""
    runs = results.find_runs(Path(directory))
    if not runs:
        fail(f"no runs found in {directory} (a run directory holds {results.CONFIG})")
    from harness.record.identity import misplaced
    from harness.running import checkpoints

    rows = []
    for run in runs:
        st = results.told_status(run)
        elsewhere = misplaced(run)
        if elsewhere:  # as `run` and the readers say it
            st = {**st, "state": "misplaced", "error": elsewhere}
        told = st.get("state") in (results.State.DAMAGED, results.State.UNKNOWN, "misplaced")
        unusable = None if told else checkpoints.status_problem(run, st)
        if unusable:  # as the plan's dry run and the run that finds it say it, and the run's last error after it
            st = {**st, "error": unusable + (f" (its last error: {st['error'][:100]})" if st.get("error") else "")}
        ret = st.get("last_return")
        wall = st.get("wall_time")
        rows.append(
            (
                str(run.relative_to(directory)),
                st.get("state", "unknown"),
                str(st.get("steps", 0)),
                f"{ret:.1f}" if ret is not None else "-",
                f"{wall:.0f}s" if wall else "-",
                (st.get("error") or "")
                if st.get("state") in (results.State.DAMAGED, "misplaced") or unusable
                else (st.get("error") or "")[:100],
            )
        )
    widths = [max(len(r[i]) for r in rows + [("run", "state", "steps", "return", "wall", "error")]) for i in range(6)]
    for r in [("run", "state", "steps", "return", "wall", "error")] + rows:
        click.echo("  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip())


for command in cli_readers.COMMANDS:
    main.add_command(command)


if __name__ == "__main__":
    main()
