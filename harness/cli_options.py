"""The options `harness run` and `harness figure` share, one meaning and one set of checks, and
what they become: the request (`harness.running.plan.Request`) and how it is executed
(`harness.running.executor.Execution`)."""

from __future__ import annotations

import click

from harness.cli_common import fail
from harness.running import plan
from harness.running.dask_cluster import DEFAULT_ATTEMPTS
from harness.running.grid import GridError
from harness.running.stopping import STALL_TIMEOUT

# The options `harness run` and `harness figure` share: one meaning, one set of checks.
GRID_OPTIONS = [
    click.option(
        "--workers", type=int, default=plan.machine_cores(), show_default=True, help="Runs in parallel (one process each)."
    ),
    click.option(
        "--threads",
        type=int,
        default=1,
        show_default=True,
        help="Torch threads per worker (other than 1: part of the result hash, since the returns change).",
    ),
    click.option("--device", default="cpu", show_default=True, help="cpu, or cuda where present."),
    click.option(
        "--eval-episodes",
        type=int,
        default=None,
        show_default=str(plan.DEFAULT_EVAL_EPISODES),
        help="Episodes per evaluation (each mode; a figure or preset may set its own).",
    ),
    click.option(
        "--executor",
        "backend",
        type=click.Choice(["process", "serial", "dask", "slurm"]),
        default="process",
        show_default=True,
        help="process: spawned process pool; serial: in this process (debugging); "
        "dask: a Dask cluster (local on 127.0.0.1, or --address); slurm: Dask workers in Slurm jobs.",
    ),
    click.option(
        "--address", default=None, help="With --executor dask: an existing scheduler, tcp://HOST:PORT or tls://HOST:PORT."
    ),
    click.option(
        "--dashboard",
        default=None,
        metavar="HOST:PORT",
        help="With --executor dask (local cluster): serve Dask's dashboard there; default: none.",
    ),
    click.option(
        "--max-attempts",
        "attempts",
        type=int,
        default=DEFAULT_ATTEMPTS,
        show_default=True,
        help="Dask/Slurm: starts a run gets when its worker dies under it (preemption, kill, segfault, "
        "out of memory); each resumes from its checkpoint; then the run is failed.",
    ),
    click.option(
        "--tls-ca-file",
        default=None,
        metavar="PEM",
        help="With --address tls://: the CA certificate (else Dask's distributed.comm.tls.ca-file).",
    ),
    click.option(
        "--tls-cert",
        default=None,
        metavar="PEM",
        help="With --address tls://: this client's certificate (else distributed.comm.tls.client.cert).",
    ),
    click.option(
        "--tls-key",
        default=None,
        metavar="PEM",
        help="With --address tls://: its private key (else distributed.comm.tls.client.key).",
    ),
    click.option("--slurm-partition", default=None, help="--executor slurm: partition (else jobqueue.slurm.queue)."),
    click.option("--slurm-account", default=None, help="--executor slurm: account (else jobqueue.slurm.account)."),
    click.option(
        "--slurm-walltime",
        default=None,
        metavar="HH:MM:SS",
        help="--executor slurm: each job's time limit (else jobqueue.slurm.walltime).",
    ),
    click.option(
        "--slurm-cores",
        type=int,
        default=None,
        help="--executor slurm: cores per job, one single-threaded worker each (else jobqueue.slurm.cores).",
    ),
    click.option(
        "--slurm-jobs",
        type=int,
        default=None,
        help="--executor slurm: at most this many jobs at once (default: as many as the runs fill).",
    ),
    click.option("--dry-run", is_flag=True, help="Print the plan and its cost; run and write nothing."),
    click.option("--yes", is_flag=True, help="Do not ask before starting a grid estimated above an hour."),
    click.option(
        "--preset",
        default=None,
        metavar="NAME",
        help="Named settings for every algorithm (tiny: seconds a run, for trying things; demo: "
        "make demo's); --set and a figure's own settings win over them.",
    ),
    click.option(
        "--stall-timeout",
        default=None,
        show_default=f"{STALL_TIMEOUT / 60:.0f}m",
        metavar="DURATION",
        help="A run that makes no progress this long (90s, 30m, 2h) is reported as stalled and left; the grid goes on.",
    ),
    click.option(
        "--tensorboard",
        is_flag=True,
        help="Also write each run's evaluations and diagnostics as TensorBoard scalars in its "
        "directory, live (tensorboard --logdir OUT); the CSVs stay the record.",
    ),
    click.option(
        "--wandb",
        is_flag=True,
        help="Also log each run's evaluations and diagnostics to Weights & Biases (the wandb extra), "
        "named by its directory and grouped by OUT's name; WANDB_MODE=offline logs without a network. "
        "The CSVs stay the record.",
    ),
    click.option(
        "--keep-checkpoint/--drop-checkpoint",
        default=True,
        show_default=True,
        help="Keep each finished run's whole final checkpoint, so that the same grid with a larger "
        "--steps grows it (where its algorithm learns regardless of the budget), or keep only its "
        "agent (agent.pt, kept always). `harness prune DIR` drops the kept ones later.",
    ),
]


def grid_options(f):
    """Decorate a command with GRID_OPTIONS."""
    for option in reversed(GRID_OPTIONS):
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


def execution(opts: dict, force: bool = False):
    """The executor's options, checked (one line, exit 2)."""
    from harness.running import dask_cluster, executor

    how = executor.Execution(
        opts["workers"],
        opts["backend"],
        opts["address"],
        opts["dashboard"],
        opts["tensorboard"],
        opts["keep_checkpoint"],
        None if opts["stall_timeout"] is None else parse_duration(opts["stall_timeout"], "--stall-timeout"),
        force,
        dask_cluster.ClusterOptions(**{k: opts[k] for k in _CLUSTER}),
        opts["wandb"],
    )
    if how.problem():
        fail(how.problem())
    return how


def request_of(algo_text, env_text, seeds, seed_list, steps, eval_every, sets, opts, **defaults):
    """The request from the command line (one line, exit 2, for anything refused)."""
    try:
        request = plan.Request.make(
            algo_text,
            env_text,
            seeds,
            seed_list,
            steps,
            eval_every,
            opts["eval_episodes"],
            sets,
            None,
            opts["preset"],
            opts["device"],
            opts["threads"],
            **defaults,
        )
    except GridError as e:
        fail(str(e))
    say_notes(request.notes)
    return request


def say_notes(notes) -> None:
    """What a request folded (a value given twice), for the user to hear."""
    for note in notes:
        click.echo(f"harness: note: {note}", err=True)


_CLUSTER = (
    "attempts",
    "tls_ca_file",
    "tls_cert",
    "tls_key",
    "slurm_partition",
    "slurm_account",
    "slurm_walltime",
    "slurm_cores",
    "slurm_jobs",
)
