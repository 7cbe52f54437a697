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
from harness.grid import MAX_SEED, GridError, build_grid, parse_count, parse_overrides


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
            algos.check_plugins()  # a broken $HARNESS_PLUGINS: one line for every command
        except algos.PluginError as e:
            fail(str(e))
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
@click.version_option(__import__("harness").__version__, "--version", prog_name="harness",
                      message="%(prog)s %(version)s")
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
        click.echo(f"  {name:<14} {t.obs_dim:>4} {t.act_dim:>4} {dt:>6} {t.horizon:>7}  {fn:<9}  {t.env_id}"
                   + (f"  {t.description}" if t.description else ""))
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


def grid_options(f):
    """The options `harness run` and `harness figure` share: one meaning, one set of checks."""
    options = [
        click.option("--workers", type=int, default=os.cpu_count() or 1, show_default=True,
                     help="Runs in parallel (one process each)."),
        click.option("--threads", type=int, default=1, show_default=True,
                     help="Torch threads per worker (other than 1: part of the result hash, since the returns change)."),
        click.option("--device", default="cpu", show_default=True, help="cpu, or cuda where present."),
        click.option("--eval-episodes", type=int, default=10, show_default=True, help="Episodes per evaluation (each mode)."),
        click.option("--executor", "backend", type=click.Choice(["process", "serial", "dask", "slurm"]), default="process",
                     show_default=True, help="process: spawned process pool; serial: in this process (debugging); "
                     "dask: a Dask cluster (local on 127.0.0.1, or --address); slurm: Dask workers in Slurm jobs."),
        click.option("--address", default=None,
                     help="With --executor dask: an existing scheduler, tcp://HOST:PORT or tls://HOST:PORT."),
        click.option("--dashboard", default=None, metavar="HOST:PORT",
                     help="With --executor dask (local cluster): serve Dask's dashboard there; default: none."),
        click.option("--max-attempts", "attempts", type=int, default=3, show_default=True,
                     help="Dask/Slurm: starts a run gets when its worker dies under it (preemption, kill, segfault, "
                          "out of memory); each resumes from its checkpoint; then the run is failed."),
        click.option("--tls-ca-file", default=None, metavar="PEM",
                     help="With --address tls://: the CA certificate (else Dask's distributed.comm.tls.ca-file)."),
        click.option("--tls-cert", default=None, metavar="PEM",
                     help="With --address tls://: this client's certificate (else distributed.comm.tls.client.cert)."),
        click.option("--tls-key", default=None, metavar="PEM",
                     help="With --address tls://: its private key (else distributed.comm.tls.client.key)."),
        click.option("--slurm-partition", default=None, help="--executor slurm: partition (else jobqueue.slurm.queue)."),
        click.option("--slurm-account", default=None, help="--executor slurm: account (else jobqueue.slurm.account)."),
        click.option("--slurm-walltime", default=None, metavar="HH:MM:SS",
                     help="--executor slurm: each job's time limit (else jobqueue.slurm.walltime)."),
        click.option("--slurm-cores", type=int, default=None,
                     help="--executor slurm: cores per job, one single-threaded worker each (else jobqueue.slurm.cores)."),
        click.option("--slurm-jobs", type=int, default=None,
                     help="--executor slurm: at most this many jobs at once (default: as many as the runs fill)."),
        click.option("--dry-run", is_flag=True, help="Print the plan and its cost; run and write nothing."),
        click.option("--yes", is_flag=True, help="Do not ask before starting a grid estimated above an hour."),
        click.option("--preset", default=None, metavar="NAME",
                     help="Named settings for every algorithm (tiny: seconds a run, for trying things; demo: "
                          "make demo's); --set and a figure's own settings win over them."),
        click.option("--stall-timeout", default="30m", show_default=True, metavar="DURATION",
                     help="A run that makes no progress this long (90s, 30m, 2h) is reported as stalled and "
                          "left; the grid goes on."),
        click.option("--tensorboard", is_flag=True,
                     help="Also write each run's evaluations and diagnostics as TensorBoard scalars in its "
                          "directory, live (tensorboard --logdir OUT); the CSVs stay the record."),
        click.option("--keep-checkpoint", is_flag=True,
                     help="Keep each finished run's whole final checkpoint (to train it further); its agent "
                          "(agent.pt) is always kept."),
    ]
    for option in reversed(options):
        f = option(f)
    return f


def parse_duration(text: str, option: str) -> float:
    """'90s', '30m', '2h', '45' (seconds) -> seconds."""
    units = {"s": 1, "m": 60, "h": 3600}
    t = str(text).strip().lower()
    try:
        value = float(t[:-1]) * units[t[-1]] if t and t[-1] in units else float(t)
    except ValueError:
        fail(f"{option} {text!r} is not a duration (accepted: 90s, 30m, 2h, or seconds)")
    if not value > 0 or value == float("inf"):
        fail(f"{option} must be a positive, finite duration, got {text!r}")
    return value


def _check_grid_options(workers, threads, device, eval_episodes, backend, address, dashboard, preset,
                        stall_timeout, tensorboard, **cluster) -> None:
    from harness import dask_cluster, executor

    parse_duration(stall_timeout, "--stall-timeout")
    if tensorboard:
        from harness.tensorboard import missing

        if missing():
            fail(missing())
    if workers <= 0:
        fail(f"--workers must be positive, got {workers}")
    if threads <= 0:
        fail(f"--threads must be positive, got {threads}")
    if eval_episodes <= 0:
        fail(f"--eval-episodes must be positive, got {eval_episodes}")
    if address and backend != "dask":
        fail("--address needs --executor dask")
    if dashboard and (backend != "dask" or address):
        fail("--dashboard needs --executor dask without --address (a scheduler you start serves its own)")
    if address and executor.check_address(address):
        fail(executor.check_address(address))
    if backend in dask_cluster.BACKENDS:
        try:
            import distributed  # noqa: F401
        except ImportError:
            fail(f"--executor {backend} needs the optional Dask extra: pip install -e '.[dask]'")
    if problem := dask_cluster.check_options(backend, address, dask_cluster.ClusterOptions(**cluster)):
        fail(problem)
    if device not in ("cpu", "cuda") and not device.startswith("cuda:"):
        fail(f"--device {device!r} is not valid; accepted: cpu, cuda, cuda:N")
    if device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            fail(f"--device {device}: no CUDA device is available here; use --device cpu")
    if preset is not None and preset not in algos.PRESETS:
        fail(f"unknown preset {preset!r}; valid: {', '.join(algos.PRESETS)}")


def _confirm_cost(todo: list, resumed: dict[str, int], workers: int, yes: bool, dry_run: bool, what: str = "") -> None:
    """Print the estimate (core-hours, and hours on the runs that can run at once: never more
    than the runs there are, never less than the longest run) and ask before a grid above an hour.
    Without a terminal to ask on, a grid above an hour is not started (exit 2) unless --yes."""
    from harness.grid import estimate_seconds, spec_seconds

    core = estimate_seconds(todo, resumed)
    if not todo:
        return
    parallel = min(workers, len(todo))
    longest = max(spec_seconds(s, max(s.budget - resumed.get(s.run_name, 0), 0)) for s in todo)
    hours = max(core / parallel, longest) / 3600
    if core / 3600 >= 0.05:  # a grid of minutes needs no estimate
        click.echo(f"{what}{len(todo)} run(s) to run: estimated {core / 3600:.1f} core-hours at the measured speeds, "
                   f"about {hours:.1f} h on {parallel} worker(s)")
    if hours <= 1 or yes or dry_run:
        return
    if not sys.stdin.isatty():
        fail(f"not started: the grid is estimated at {hours:.1f} h (pass --yes to start it without asking)")
    if not click.confirm("start?", default=False):
        fail("not started (pass --yes to start without asking)")


def _preset_budget(preset: str | None, opts: dict, **given: str | None) -> tuple:
    """A preset's own budget and evaluation (tiny: seconds a run) where the command line left
    those options at their defaults; `given`: the command's values of steps and eval_every.
    Sets opts["eval_episodes"] likewise; returns the given values, in order, possibly replaced."""
    if preset is None:
        return tuple(given.values())
    ctx = click.get_current_context()
    own = algos.preset_run(preset)

    def default(name: str) -> bool:
        return ctx.get_parameter_source(name) in (None, click.core.ParameterSource.DEFAULT)

    if "eval_episodes" in own and default("eval_episodes"):
        opts["eval_episodes"] = own["eval_episodes"]
    return tuple(str(own[k]) if k in own and (v is None or default(k)) else v for k, v in given.items())


def _plan_marks(specs: list, out_path: Path) -> tuple[list, list, list, dict[str, str], dict[str, int]]:
    """(to run, finished, conflicting, {run name: what the dry run says}, {run name: samples done})."""
    from harness import executor

    todo, done, conflicts = executor.plan(specs, out_path)
    resumed = {s.run_name: executor.samples_done(s, out_path) for s in todo}
    marks = {s.run_name: "skip (finished)" for s in done}
    marks.update({s.run_name: f"resume ({resumed[s.run_name]:,} of {s.budget:,} done)" for s in todo
                  if resumed[s.run_name]})
    marks.update({s.run_name: "run (unfinished one, other settings: kept aside)" for s in todo
                  if executor.begun_with_other_settings(s, out_path)})
    marks.update({s.run_name: "CONFLICT (finished with other settings)" for s, _ in conflicts})
    return todo, done, conflicts, marks, resumed


def _run_groups(groups: list[tuple[list, Path]], opts: dict, force: bool = False) -> list[str]:
    """Run each (specs, output directory) group through the executor; the failed runs' names.
    SIGTERM (kill, a scheduler's stop) is handled as Ctrl-C: runs marked interrupted, workers stopped."""
    from harness import dask_cluster, executor

    signal.signal(signal.SIGTERM, _terminate)
    failed, busy = [], []
    try:
        for specs, out_path in groups:
            if not specs:
                continue
            outcome = executor.run_grid(specs, out_path, workers=opts["workers"], threads=opts["threads"],
                                        backend=opts["backend"], force=force, echo=click.echo,
                                        address=opts["address"], dashboard=opts["dashboard"],
                                        tensorboard=opts["tensorboard"], keep_checkpoint=opts["keep_checkpoint"],
                                        stall_timeout=parse_duration(opts["stall_timeout"], "--stall-timeout"),
                                        cluster=dask_cluster.ClusterOptions(**{k: opts[k] for k in _CLUSTER}))
            failed += outcome["failed"]
            busy += outcome["busy"]
    except KeyboardInterrupt as e:
        terminated = isinstance(e, executor.Terminated)
        click.echo(f"{'terminated' if terminated else 'interrupted'}; rerun the same command to resume", err=True)
        sys.exit(143 if terminated else 130)
    except (executor.DaskUnavailable, executor.UnsafeRunDir) as e:
        fail(str(e))
    except dask_cluster.SchedulerLost as e:
        click.echo(f"harness: error: {e}; the runs in flight were interrupted; rerun the same command "
                   "against a running scheduler to resume them", err=True)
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
@click.option("--set", "sets", multiple=True, metavar="ALGO.FIELD=V[,V...]",
              help="Override a setting; several comma-separated values sweep it as another grid axis.")
@click.option("--eval-every", default="10k", show_default=True, help="Evaluate every this many real samples.")
@click.option("--force", is_flag=True, help="Also replace finished runs made with other settings (old ones are kept aside).")
@grid_options
def run_cmd(algo_text, env_text, seeds, seed_list, steps, out, sets, eval_every, force, **opts) -> None:
    """Run a grid of algorithms × tasks × seeds (× swept settings); finished runs are skipped."""
    _check_grid_options(**{k: opts[k] for k in _GRID_CHECKED})
    preset = opts["preset"]
    steps, eval_every = _preset_budget(preset, opts, steps=steps, eval_every=eval_every)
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
            for a in algo_names:
                if a in algos.names():
                    for key, value in algos.preset(a, preset).items():
                        overrides.setdefault(a, {}).setdefault(key, [value])
        seed_values = _unique(_seed_list(seeds, seed_list), "--seed-list", notes)
        specs = build_grid(algo_names, env_names, seed_values, budget, overrides, every,
                           opts["eval_episodes"], opts["device"], opts["threads"], preset=preset, named=named)
    except GridError as e:
        fail(str(e))
    out_path = _writable_dir(out, "--out")
    for note in notes:
        click.echo(f"harness: note: {note}", err=True)
    todo, done, conflicts, marks, resumed = _plan_marks(specs, out_path)
    _confirm_cost(todo, resumed, opts["workers"], opts["yes"], opts["dry_run"])
    if opts["dry_run"]:
        for s in specs:
            click.echo(f"{marks.get(s.run_name, 'run'):<48} {out_path / s.run_name}")
        click.echo(f"{len(specs)} runs: {len(todo)} to run, {len(done)} finished, {len(conflicts)} conflicting")
        return
    if conflicts and not force:
        first = conflicts[0][0].run_name
        fail(f"{len(conflicts)} finished run(s) in {out} were made with other settings or an older settings "
             f"schema (e.g. {first}); "
             "use another --out, or --force to replace them (the old runs are kept aside)")
    failed = _run_groups([(specs, out_path)], opts, force)
    if failed:
        click.echo(f"{len(failed)} run(s) failed: " + ", ".join(failed), err=True)
        click.echo("see each run's status.json and run.log; rerun the same command to retry them", err=True)
        sys.exit(1)


_CLUSTER = ("attempts", "tls_ca_file", "tls_cert", "tls_key", "slurm_partition", "slurm_account", "slurm_walltime",
            "slurm_cores", "slurm_jobs")
_GRID_CHECKED = ("workers", "threads", "device", "eval_episodes", "backend", "address", "dashboard", "preset",
                 "stall_timeout", "tensorboard") + _CLUSTER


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
@click.option("--from", "from_dirs", multiple=True, metavar="DIR",
              help="Reuse the finished runs below DIR (curated or cluster results) whose result hash is the one "
                   "the figure needs; runs of other hashes are never pooled. Repeatable.")
@click.option("--eval-every", default=None, help="Default: budget / 20, at most 10k.")
@click.option("--band", type=click.Choice(["std", "se", "ci95"]), default="std", show_default=True)
@click.option("--mode", type=click.Choice(["stochastic", "deterministic"]), default="stochastic", show_default=True)
@click.option("--draw-only", is_flag=True, help="Draw from the runs that exist; run nothing.")
@grid_options
def figure_cmd(name, budget, seeds, env_text, out, from_dirs, eval_every, band, mode, draw_only, **opts) -> None:
    """Run the missing runs of a paper figure (`harness run` with the figure's grid), then draw it:
    OUT/NAME/NAME.png and .pdf, the aggregate figure, the compare tables and, for figure1, claims.md."""
    from harness import analysis, assemble, figures

    _check_grid_options(**{k: opts[k] for k in _GRID_CHECKED})
    if name not in figures.FIGURES:
        fail(f"unknown figure {name!r}; valid: {', '.join(figures.FIGURES)}")
    spec = figures.FIGURES[name]
    budget, eval_every = _preset_budget(opts["preset"], opts, steps=budget, eval_every=eval_every)
    try:
        steps = parse_count(budget, "--budget") if budget else spec.budget
        n_seeds = seeds if seeds is not None else spec.seeds
        if steps <= 0 or n_seeds <= 0:
            fail("--budget and --seeds must be positive")
        task_names = tuple(_csv_list(env_text)) or spec.tasks
        unknown = [t for t in task_names if t not in tasks.names()]
        if unknown:
            fail(f"unknown task {unknown[0]!r}; valid: {', '.join(tasks.names())} ({name}'s own: {', '.join(spec.tasks)})")
        every = parse_count(eval_every, "--eval-every") if eval_every else max(min(10_000, steps // 20), 1)
        curve_runs, dotted_runs, names = figures.runs_for(spec, steps, list(range(n_seeds)), every, opts["eval_episodes"],
                                                   task_names, opts["device"], opts["threads"], opts["preset"])
    except GridError as e:
        fail(str(e))
    sources = []
    for d in from_dirs:
        if not Path(d).is_dir():
            fail(f"--from {d}: not a directory (give a folder of runs, e.g. results/curated/figure1-100k/runs)")
        sources.append(Path(d))
    folder = _writable_dir(out, "--out") / name
    dotted_dir = folder / figures.DOTTED_DIR
    reuse = assemble.finished_runs(sources) if sources else {}
    groups = [([s for s in group if s.result_hash() not in reuse], sub)
              for group, sub in ((curve_runs, folder), (dotted_runs, dotted_dir))]
    total = len(curve_runs) + len(dotted_runs)
    reused = total - sum(len(g) for g, _ in groups)
    if not draw_only:
        plans = [(_plan_marks(group, sub), group, sub) for group, sub in groups]
        todo = [s for (plan, _, _) in plans for s in plan[0]]
        resumed = {k: v for (plan, _, _) in plans for k, v in plan[4].items()}
        click.echo(f"{name}: {total} runs ({len(curve_runs)} curve runs, {len(dotted_runs)} for the dotted line); "
                   f"{reused} reused from --from, {len(todo)} to run")
        _confirm_cost(todo, resumed, opts["workers"], opts["yes"], opts["dry_run"], f"{name}: ")
        if opts["dry_run"]:
            for s in curve_runs + dotted_runs:
                if s.result_hash() in reuse:
                    click.echo(f"{'reuse':<48} {reuse[s.result_hash()]}")
            for (_, _, _, marks, _), group, sub in plans:
                for s in group:
                    click.echo(f"{marks.get(s.run_name, 'run'):<48} {sub / s.run_name}")
            at_once = (f"as many runs at once as the cluster at {opts['address']} has workers (the estimate above "
                       f"assumes --workers {opts['workers']})" if opts["address"]
                       else f"{min(opts['workers'], len(todo))} worker(s)" if todo else "no run to start")
            click.echo(f"executor: {opts['backend']}, {at_once}; nothing was run or written")
            return
        for (_, _, conflicts, _, _), _, sub in plans:
            if conflicts:
                fail(f"{len(conflicts)} finished run(s) in {sub} were made with other settings "
                     f"(e.g. {conflicts[0][0].run_name}); use another --out")
        failed = _run_groups(groups, opts)
        if failed:
            click.echo(f"{len(failed)} run(s) failed; the figure shows the others", err=True)
    _refuse_unsafe_outputs([folder / f.format(name=name) for f in assemble.OUTPUTS])
    try:
        assemble.draw(spec, name, folder, sources, curve_runs, dotted_runs, names, steps, n_seeds, task_names, band,
                      mode, warn, click.echo)
    except analysis.NoResults as e:
        fail(str(e))
    except OSError as e:
        _output_failed(e)


def _refuse_unsafe_outputs(paths: list[Path]) -> None:
    """Refuse (one line, nothing written) an output file that is a symbolic link or not a regular
    file, or that lies inside a run directory (a run's own files are never overwritten)."""
    for path in paths:
        if os.path.islink(path):
            fail(f"{path} is a symbolic link; refusing to write through it (remove it or choose another output)")
        if os.path.lexists(path) and not path.is_file():
            fail(f"{path} exists and is not a regular file; choose another output")
        run = _run_dir_holding(path)
        if run is not None:
            fail(f"{path} is inside the run directory {run}; write reader outputs outside run directories")


def _run_dir_holding(path: Path) -> Path | None:
    """The run directory (one holding config.json, status.json or eval.csv) that `path` would be
    written into, if any."""
    parent = Path(os.path.abspath(path)).parent
    for d in [parent, *parent.parents]:
        if any(os.path.lexists(d / f) for f in (results.CONFIG, results.STATUS)):
            return d
    if os.path.lexists(parent / results.EVAL_CSV):
        return parent
    return None


def _output_failed(e: OSError) -> typing.NoReturn:
    """A reader's output could not be written (full disk, read-only): one line; no partial file
    is left (outputs are written to a temp file and renamed)."""
    where = f" {e.filename}" if e.filename else ""
    click.echo(f"harness: error: cannot write{where}: {e.strerror or e}", err=True)
    sys.exit(1)


@main.command("compare")
@click.argument("directories", nargs=-1, required=True)
@click.option("--at", "at_text", default=None, help="Budgets to compare at, e.g. 100k,200k (default: the last common one).")
@click.option("--mode", type=click.Choice(["stochastic", "deterministic"]), default="stochastic", show_default=True)
@click.option("--normalise-by", "--reference", "reference", default="trpo", show_default=True,
              help="Algorithm whose score is 1 in normalised scores (random's is 0).")
@click.option("--reach", "reach_items", multiple=True, metavar="TASK=RETURN",
              help="Samples needed to reach RETURN on TASK (default: the reference's final mean return).")
@click.option("--out", default=".", show_default=True,
              help="Where to write compare_*.csv and compare.md (never into a run directory).")
def compare_cmd(directories, at_text, mode, reference, reach_items, out) -> None:
    """Compare algorithms across result directories: per-task returns, IQM, P(improvement).
    Runs are pooled only with runs of the same settings (result hash but the seed): others are
    labelled apart, and every run left out or unfinished is named."""
    from harness import compare, identity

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
        out_dir = _writable_dir(out, "--out")
        _refuse_unsafe_outputs([out_dir / f for f in compare.OUTPUT_FILES])
        tables = compare.compare(list(directories), budgets, mode, reference, reach, warn, identity.judge)
    except (GridError, compare.NoResults) as e:
        fail(str(e))
    click.echo(compare.format_terminal(tables))
    try:
        paths = compare.write(tables, out_dir)
    except OSError as e:
        _output_failed(e)
    for p in paths:
        click.echo(f"wrote {p}")


@main.command("plot")
@click.argument("directories", nargs=-1, required=True)
@click.option("--out", "out_stem", required=True, help="Output file stem: writes STEM.png and STEM.pdf.")
@click.option("--envs", "env_text", default=None, help="Only these tasks (default: every task found).")
@click.option("--algos", "algo_text", default=None, help="Only these algorithms (default: every one found).")
@click.option("--title", default="Learning curves", show_default=True)
@click.option("--band", type=click.Choice(["std", "se", "ci95"]), default="std", show_default=True)
@click.option("--mode", type=click.Choice(["stochastic", "deterministic"]), default="stochastic", show_default=True)
@click.option("--dotted", "dotted_dir", default=None, metavar="DIR",
              help="Draw the mean final return of the runs below DIR as a dotted line on each panel "
                   "(e.g. TRPO after 8x the samples).")
@click.option("--dotted-label", default=None, help="The dotted line's legend (default: its runs' algorithm and budget).")
def plot_cmd(directories, out_stem, env_text, algo_text, title, band, mode, dotted_dir, dotted_label) -> None:
    """Learning curves (one panel per task, in the paper's order) of whatever runs lie below DIRECTORIES."""
    from harness import analysis, identity, plots

    stem = _writable_file(out_stem, "--out")
    _refuse_unsafe_outputs([stem.with_suffix(".png"), stem.with_suffix(".pdf")])
    try:
        df = analysis.load_evals(list(directories), warn, identity.judge)
        ref = analysis.load_evals([dotted_dir], warn, identity.judge) if dotted_dir else None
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
    dotted = None
    if ref is not None:
        final = ref.sort_values("steps").groupby("run_dir").tail(1)
        if final["label"].nunique() > 1:
            fail(f"--dotted {dotted_dir}: holds runs of {final['label'].nunique()} curves "
                 f"({', '.join(sorted(final['label'].unique()))}); give a folder of one")
        dotted = final.groupby("task")[analysis.MODES[mode]].mean().to_dict()
        if dotted_label is None:
            dotted_label = f"{final['label'].iat[0]} at {int(final['steps'].max()):,} samples"
    try:
        for p in plots.draw(df, plots.paper_order(list(df["task"])), curves, title, stem, band, mode, dotted,
                            dotted_label or ""):
            click.echo(f"wrote {p}")
    except OSError as e:
        _output_failed(e)


@main.command("collect")
@click.argument("directory")
@click.option("--output", default="evaluations.csv", show_default=True,
              help="CSV path (never inside a run directory).")
def collect_cmd(directory, output) -> None:
    """One tidy CSV of every evaluation row below DIRECTORY, with each run's state and result hash."""
    from harness import analysis, identity

    path = _writable_file(output, "--output")
    _refuse_unsafe_outputs([path])
    try:
        df = analysis.load_evals([directory], warn, identity.judge)
    except analysis.NoResults as e:
        fail(str(e))
    try:
        with results.atomic_file(path, newline="") as f:
            df.drop(columns=["label", "cell"]).to_csv(f, index=False)
    except OSError as e:
        _output_failed(e)
    click.echo(f"wrote {path}: {len(df)} rows from {df['run_dir'].nunique()} runs")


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


@main.command("evaluate")
@click.argument("run_dirs", nargs=-1, required=True)
@click.option("--episodes", type=int, default=None,
              help="Episodes per run (default: the run's own --eval-episodes; the paper's: 20).")
@click.option("--seed", type=int, default=None, help="Seed of the episodes' start states (default: the run's).")
@click.option("--deterministic", is_flag=True, help="Act with the mean action instead of sampled actions.")
@click.option("--out", "out_csv", default=None, metavar="CSV",
              help="Append one tidy row per run to this CSV (created if missing).")
@click.option("--video", default=None, metavar="FILE.mp4",
              help="Also film one episode of the (one) run as an MP4 (MuJoCo's offscreen renderer; MUJOCO_GL=egl "
                   "needs no display).")
def evaluate_cmd(run_dirs, episodes, seed, deterministic, out_csv, video) -> None:
    """Evaluate the saved agents of finished runs (RUN_DIR: a run, a grid's directory, or an agent.pt)
    through the harness's evaluation, printing each return beside the run's eval.csv value."""
    import csv

    from harness import api
    from harness import video as video_module

    if episodes is not None and episodes <= 0:
        fail(f"--episodes must be positive, got {episodes}")
    if seed is not None and not 0 <= seed <= MAX_SEED:
        fail(f"--seed {seed} is out of range; seeds are 0..{MAX_SEED}")
    out_path = _writable_file(out_csv, "--out") if out_csv is not None else None
    if out_path is not None and out_path.exists():
        with open(out_path, newline="") as f:
            header = next(csv.reader(f), None)
        if header != api.EVALUATE_COLUMNS:
            fail(f"--out {out_csv} exists with other columns; give a new file (rows are only appended "
                 f"to a file of `harness evaluate` rows)")
    video_path = None
    if video is not None:
        video_path = _writable_file(video, "--video")
        if video_path.suffix.lower() != ".mp4":
            fail(f"--video {video}: give a file name ending in .mp4")
        if video_path.exists() or video_path.is_symlink():
            fail(f"--video {video} exists; give a new file name")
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
        protocol = f"{row['episodes']} episodes, seed {row['eval_seed']}, {row['mode']}"
        line = (f"{run}  {row['steps']:,} samples  return {row['return_mean']:.2f} ± {row['return_std']:.2f} "
                f"({protocol})")
        if row["run_return_mean"] == row["run_return_mean"]:  # not NaN
            line += f"  eval.csv: {row['run_return_mean']:.2f} ({row['run_episodes']:.0f} episodes, seed {row['seed']})"
        click.echo(line)

    try:
        frame = api.evaluate(*agents, episodes=episodes, seed=seed, deterministic=deterministic, each=show)
    except api.AgentError as e:
        fail(str(e))
    if out_path is not None:
        new = not out_path.exists()
        with results.open_nofollow(out_path, "a", newline="") as f:
            frame.to_csv(f, header=new, index=False)
        click.echo(f"wrote {len(frame)} row(s) to {out_path}")
    if video_path is not None:
        try:
            shot = video_module.record(agents[0], video_path, seed, deterministic)
        except (video_module.NoGL, video_module.VideoError) as e:
            fail(f"--video: {e}")
        click.echo(f"wrote {video_path}: one episode, return {shot['return']:.2f}, {shot['frames']} frames at "
                   f"{shot['fps']:.1f} fps (MUJOCO_GL={shot['gl']})")


if __name__ == "__main__":
    main()
