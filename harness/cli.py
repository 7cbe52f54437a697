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
from harness import cli_readers, outputs, plan, plugins, results, stopping, tasks
from harness.cli_common import csv_list, fail, output_failed, warn
from harness.cli_options import execution, given, grid_options, request_of
from harness.grid import GridError, parse_count
from harness.threads import command_threads, configure_process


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
def list_cmd() -> None:
    """Print the registered tasks, algorithms (with their settings) and figures."""
    click.echo("tasks:")
    click.echo(f"  {'name':<14} {'obs':>4} {'act':>4} {'dt':>6} {'horizon':>7}  {'reward fn':<9}  gymnasium id")
    for name in tasks.names():
        t = tasks.get_task(name)
        dt = f"{t.control_dt:.3f}" if t.control_dt else "-"
        fn = "yes" if t.reward_fn is not None else "no"
        click.echo(
            f"  {name:<14} {t.obs_dim:>4} {t.act_dim:>4} {dt:>6} {t.horizon:>7}  {fn:<9}  {t.env_id}"
            + (f"  {t.description}" if t.description else "")
        )
        if t.differences:
            click.echo(f"  {'':<14} differs from rllab: {t.differences}")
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
        click.echo(
            f"  {name:<10} {fig.title}: {', '.join(fig.tasks)}; {len(fig.curves)} curves, "
            f"{fig.budget:,} samples, {fig.seeds} seeds"
        )


@main.command("check")
@click.argument("algo")
@click.option("--task", default="point", show_default=True, help="Task to check on (a registered one).")
@click.option("--budget", default=None, help="Samples per check (default: two updates under the tiny preset).")
def check_cmd(algo, task, budget) -> None:
    """Check that ALGO (e.g. a plugin's, via HARNESS_PLUGINS) meets the harness's interface:
    learn(n) takes exactly n samples, act works both ways, resume equals an uninterrupted run, and
    a finished run extended to a larger budget equals a run straight to it (where ALGO says so)."""
    from harness import checks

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
    outcome = checks.run_checks(algo, task, n)
    for label, problem in outcome:
        click.echo(f"{'ok  ' if problem is None else 'FAIL'} {label}" + (f": {problem}" if problem else ""))
    failed = sum(problem is not None for _, problem in outcome)
    click.echo(f"{algo} on {task}: {len(outcome) - failed} of {len(outcome)} checks passed")
    if failed:
        sys.exit(1)


def _confirm_cost(grid: "plan.Plan", how, yes: bool, dry_run: bool, what: str = "") -> None:
    """Print the estimate (core-hours, and hours on the runs that can run at once: never more
    than the runs there are or, on one machine, its cores; never less than the longest run) and
    ask before a grid above an hour. Without a terminal to ask on, a grid above an hour is not
    started (exit 2) unless --yes."""
    cores = plan.machine_cores() if how.backend != "dask" or how.address is None else None
    line = grid.cost_line(how.workers, cores, what)
    if line:
        click.echo(line)
    est = grid.estimate(how.workers, cores)
    if est is None or est.hours <= 1 or yes or dry_run:
        return
    if not sys.stdin.isatty():
        fail(f"not started: the grid is estimated at {est.hours:.1f} h (pass --yes to start it without asking)")
    if not click.confirm("start?", default=False):
        fail("not started (pass --yes to start without asking)")


def _execute(plans: list, how) -> list[str]:
    """Execute each plan (one output directory each); the failed runs' names. SIGTERM (kill, a
    scheduler's stop) is handled as Ctrl-C: runs marked interrupted, workers stopped."""
    from harness import dask_cluster, executor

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
    return failed


@main.command("run")
@click.option("--algos", "algo_text", required=True, help="Comma-separated algorithms, e.g. slbo,sac (see `harness list`).")
@click.option("--envs", "env_text", default=",".join(tasks.PAPER_TASKS), show_default=True, help="Comma-separated tasks.")
@click.option("--seeds", default="1", show_default=True, help="Number of seeds N: runs seeds 0..N-1.")
@click.option("--seed-list", default=None, help="Explicit seeds instead of --seeds, e.g. 0,3,7.")
@click.option("--steps", default="1M", show_default=True, help="Real-sample budget per run: 1M, 200k, 50000.")
@click.option("--out", default="results", show_default=True, type=click.Path(file_okay=False), help="Output directory.")
@click.option(
    "--set",
    "sets",
    multiple=True,
    metavar="ALGO.FIELD=V[,V...]",
    help="Override a setting; several comma-separated values sweep it as another grid axis.",
)
@click.option("--eval-every", default="10k", show_default=True, help="Evaluate every this many real samples.")
@click.option("--force", is_flag=True, help="Also replace finished runs made with other settings (old ones are kept aside).")
@grid_options
def run_cmd(algo_text, env_text, seeds, seed_list, steps, out, sets, eval_every, force, **opts) -> None:
    """Run a grid of algorithms × tasks × seeds (× swept settings); finished runs are skipped."""
    how = execution(opts, force)
    request = request_of(
        algo_text, env_text, seeds, seed_list, given("steps", steps), given("eval_every", eval_every), sets, opts
    )
    out_path = outputs.writable_dir(out, "--out")
    grid = plan.Plan.of(request.specs(), out_path)
    _confirm_cost(grid, how, opts["yes"], opts["dry_run"])
    if opts["dry_run"]:
        grid.show(click.echo)
        return
    if grid.conflicts and not force:
        fail(grid.conflict_message())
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
@click.option("--seeds", type=int, default=None, help="Fewer seeds than the paper's 10; the title says so.")
@click.option(
    "--envs", "env_text", default=None, help="These tasks instead of the figure's (others are allowed; the title says so)."
)
@click.option("--out", default="results", show_default=True, help="Experiments land in OUT/NAME.")
@click.option(
    "--from",
    "from_dirs",
    multiple=True,
    metavar="DIR",
    help="Reuse the finished runs below DIR (curated or cluster results) whose result hash is the one "
    "the figure needs; runs of other hashes are never pooled. Repeatable.",
)
@click.option("--eval-every", default=None, help="Default: budget / 20, at most 10k.")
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
    OUT/NAME/NAME.png and .pdf, the aggregate figure, the compare tables and, for figure1, claims.md."""
    from harness import analysis, assemble, figures

    how = execution(opts)
    spec, request = _figure_request(name, env_text, seeds, budget, eval_every, opts)
    try:
        curve_runs, dotted_runs, names = figures.runs_for(spec, request)
    except GridError as e:
        fail(str(e))
    sources = []
    for d in from_dirs:
        if not Path(d).is_dir():
            fail(f"--from {d}: not a directory (give a folder of runs, e.g. results/curated/figure1-100k/runs)")
        sources.append(Path(d))
    folder = outputs.writable_dir(out, "--out") / name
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
            names,
            request.budget,
            len(request.seeds),
            request.tasks,
            band,
            mode,
            warn,
            click.echo,
            normaliser,
        )
    except analysis.NoResults as e:
        fail(str(e) + (f"; {near[0]}" if near else ""))
    except OSError as e:
        output_failed(e)


def _figure_request(name: str, env_text, seeds, budget, eval_every, opts: dict):
    """(the figure, its request): its tasks (or those given), seeds, budget and evaluation."""
    from harness import figures

    if name not in figures.FIGURES:
        fail(f"unknown figure {name!r}; valid: {', '.join(figures.FIGURES)}")
    spec = figures.FIGURES[name]
    task_names = tuple(csv_list(env_text)) or spec.tasks
    unknown = [t for t in task_names if t not in tasks.names()]
    if unknown:
        fail(f"unknown task {unknown[0]!r}; valid: {', '.join(tasks.names())} ({name}'s own: {', '.join(spec.tasks)})")
    if seeds is not None and seeds <= 0:
        fail("--budget and --seeds must be positive")
    algos_of_curves = list(dict.fromkeys(c.algo for c in spec.curves))
    request = request_of(
        algos_of_curves,
        task_names,
        seeds if seeds is not None else spec.seeds,
        None,
        budget,
        eval_every,
        (),
        opts,
        default_budget=spec.budget,
        default_eval_every=spec.eval_every_at,
        default_eval_episodes=spec.eval_episodes,
        budget_flag="--budget",
    )
    return spec, request


def _run_figure(name: str, plans: list, how, opts: dict) -> bool:
    """The figure's runs that are not there yet (its curves' plan and its dotted line's): the dry
    run (True), or the runs (False: the figure is drawn from what finished)."""
    both = plans[0] + plans[1]
    total, reused = len(both.entries), len(both.reused)
    click.echo(
        f"{name}: {total} runs ({len(plans[0].entries)} curve runs, {len(plans[1].entries)} for the dotted line); "
        f"{reused} reused from --from, {len(both.to_run())} to run"
    )
    _confirm_cost(both, how, opts["yes"], opts["dry_run"], f"{name}: ")
    if opts["dry_run"]:
        for line in both.lines():
            click.echo(line)
        todo = len(both.to_run())
        at_once = (
            f"as many runs at once as the cluster at {how.address} has workers (the estimate above "
            f"assumes --workers {how.workers})"
            if how.address
            else f"{min(how.workers, todo)} worker(s)"
            if todo
            else "no run to start"
        )
        click.echo(f"executor: {how.backend}, {at_once}; nothing was run or written")
        return True
    for grid in plans:
        if grid.conflicts:
            fail(grid.conflict_message(force_offered=False))
    failed = _execute(plans, how)
    if failed:
        click.echo(f"{len(failed)} run(s) failed; the figure shows the others", err=True)
    return False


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
        st = results.told_status(run)
        ret = st.get("last_return")
        wall = st.get("wall_time")
        rows.append(
            (
                str(run.relative_to(directory)),
                st.get("state", "unknown"),
                str(st.get("steps", 0)),
                f"{ret:.1f}" if ret is not None else "-",
                f"{wall:.0f}s" if wall else "-",
                (st.get("error") or "") if st.get("state") == results.State.DAMAGED else (st.get("error") or "")[:100],
            )
        )
    widths = [max(len(r[i]) for r in rows + [("run", "state", "steps", "return", "wall", "error")]) for i in range(6)]
    for r in [("run", "state", "steps", "return", "wall", "error")] + rows:
        click.echo("  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip())


for command in cli_readers.COMMANDS:
    main.add_command(command)


if __name__ == "__main__":
    main()
