"""Nothing pooled, followed or hung without a word, on the run side: what enters the result hash,
checkpoints of other runs, run directories reached through links, planted FIFOs, stalled workers,
plugins that fail to load, OS errors in the serial executor, notes said when they happen, the
Dask cluster's size, and the tiny preset on every task and algorithm."""

from __future__ import annotations

import contextlib
import dataclasses
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

import algos
from algos import conformance
from algos.random_policy import RandomPolicy
from harness import tasks
from harness.cli import main
from harness.record import plugins, results
from harness.record.identity import RunSpec
from harness.running import dask_cluster, executor, runner
from harness.running.grid import build_grid
from harness.running.plan import decide
from harness.running.progress import Progress


def _spec(algo="random", task="point", seed=0, budget=1000, overrides=(), every=500, episodes=1, threads=1):
    return RunSpec(algo, task, seed, budget, tuple(overrides), every, episodes, threads=threads)


def _quiet(_: str) -> None:
    pass


class Blocked(BaseException):
    """Not an OSError (TimeoutError is one), so no handler of the code under test swallows it."""


@contextlib.contextmanager
def _deadline(seconds: int):
    """Fail instead of hanging (a FIFO's open() blocks; SIGALRM interrupts it)."""

    def expired(signum, frame):
        raise Blocked(f"still blocked after {seconds} s")

    old = signal.signal(signal.SIGALRM, expired)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


# --- threads in the result hash --------------------------------------------------------------


def test_threads_other_than_one_change_the_result_hash_and_one_keeps_it():
    """Bug: --threads changed the returns but not the hash, so runs with 1 and 64 threads pooled."""
    one, four = _spec(), _spec(threads=4)
    assert "threads" not in one.result_key()  # every run made with one thread keeps its hash
    assert four.result_key()["threads"] == 4 and four.result_hash() != one.result_hash()
    assert _spec(threads=4).result_hash() == four.result_hash()


# --- checkpoints -------------------------------------------------------------------------------


def test_a_checkpoint_of_another_run_is_kept_aside_and_said(tmp_path):
    """Bug: a checkpoint with another result hash was silently ignored, then overwritten."""
    spec = _spec()
    run_dir = tmp_path / spec.run_name
    run_dir.mkdir(parents=True)
    foreign = {"hash": "0123456789abcdef", "algo": {}, "eval_rows": 1, "diagnostics_rows": 0, "wall_time": 1.0}
    torch.save(foreign, run_dir / results.CHECKPOINT)
    heard = []
    summary = runner.execute_run(decide(spec, tmp_path).to_dict(), in_worker=False, echo_note=heard.append)
    assert summary["state"] == "finished"
    kept = list(run_dir.glob("checkpoint.pt.hash-0123456789abcdef-*"))
    assert len(kept) == 1 and torch.load(kept[0], weights_only=True)["hash"] == "0123456789abcdef"
    assert any("of another run" in n and kept[0].name in n for n in heard), heard


class LateNumpy(RandomPolicy):
    """Its state gains a numpy array (which weights_only refuses) after 400 samples."""

    name = "late-numpy"

    def state_dict(self):
        state = super().state_dict()
        if self.samples >= 400:
            state["recent"] = np.zeros(3)
        return state


def test_harness_check_and_a_run_catch_a_state_weights_only_refuses(tmp_path, monkeypatch):
    """Bug: the checks round-tripped the state once, mid-way; one that weights_only refuses later
    passed `harness check`, and its runs wrote checkpoints they could never resume from."""
    monkeypatch.setitem(algos.REGISTRY, "late-numpy", (__name__, "LateNumpy", {}))
    outcome = dict(conformance.run_checks("late-numpy", tasks.get_task("point")))
    assert "numpy.ndarray" in (outcome["learn takes exactly n samples"] or ""), outcome
    assert "\n" not in outcome["learn takes exactly n samples"]
    summary = runner.execute_run(decide(_spec("late-numpy"), tmp_path).to_dict(), in_worker=False)
    assert summary["state"] == "failed" and "could never resume" in summary["error"], summary
    assert (
        conformance.weights_only_problem({"a": [torch.zeros(2), 1.0, np.float64(2.0)]})
        == "holds a numpy.float64 at state['a'][2]"
    )


# --- symbolic links --------------------------------------------------------------------------


@pytest.mark.parametrize("linked", ["seed", "algo", "task", "file"])
def test_a_run_reached_through_a_link_is_refused_and_nothing_is_written(tmp_path, linked):
    """Bug: a seed (algo, task) directory that is a link made the run write its files where it
    points; a link in a run directory was followed for reading and the run still wrote status."""
    out, elsewhere = tmp_path / "out", tmp_path / "elsewhere"
    elsewhere.mkdir()
    spec = _spec()
    parts = Path(spec.run_name).parts  # point, random, seed0
    if linked == "file":
        (out / spec.run_name).mkdir(parents=True)
        (elsewhere / "eval.csv").write_text("someone's\n")
        (out / spec.run_name / "eval.csv").symlink_to(elsewhere / "eval.csv")
    else:
        depth = {"task": 1, "algo": 2, "seed": 3}[linked]
        (out / Path(*parts[: depth - 1])).mkdir(parents=True, exist_ok=True)
        (out / Path(*parts[:depth])).symlink_to(elsewhere)
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    with pytest.raises(executor.UnsafeRunDir, match="symbolic link") as e:
        executor.run_grid([spec], out, backend="serial", echo=_quiet)
    assert "\n" not in str(e.value)
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before
    assert (elsewhere / "eval.csv").exists() == (linked == "file")
    # the worker refuses too (a link planted after the grid was checked), writing nothing
    summary = runner.execute_run(decide(spec, out).to_dict(), in_worker=False)
    assert summary["state"] == "failed" and "symbolic link" in summary["error"]
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before


# --- FIFOs -----------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["status.json", "config.json", "eval.csv", "checkpoint.pt", "run.log"])
def test_a_fifo_planted_as_a_run_file_is_never_opened(tmp_path, name):
    """Bug: open() of a FIFO blocks until a writer comes: `status`, `run` and `compare` hung."""
    spec = _spec()
    run_dir = tmp_path / spec.run_name
    run_dir.mkdir(parents=True)
    results.write_json_atomic(run_dir / results.CONFIG, {"spec": spec.to_dict(), "hash": spec.result_hash()})
    if name == "config.json":
        (run_dir / name).unlink()
    os.mkfifo(run_dir / name)
    with _deadline(30):
        status = CliRunner().invoke(main, ["status", str(tmp_path)])
        assert status.exit_code == 0 and "seed0" in status.output, status.output
        if name == "status.json":
            assert "not a regular file" in status.output
        with pytest.raises(results.UnsafeFile):
            results.read_bytes(run_dir / name)
        outcome = executor.run_grid([spec], tmp_path, backend="serial", echo=_quiet)
    state = results.read_status(run_dir)["state"]
    if name in ("eval.csv", "run.log"):  # refused with its reason; the FIFO stays as it was
        assert state == "failed" and "not a regular file" in results.read_status(run_dir)["error"]
        assert outcome.failed == [spec.run_name]
    else:  # status and checkpoint: set aside; config: rewritten by the run
        assert state == "finished", results.read_status(run_dir)


# --- stalled workers -------------------------------------------------------------------------


@pytest.mark.heavy
def test_a_stopped_worker_is_reported_stalled_and_the_grid_goes_on(tmp_path):
    """Bug: a worker stopped with SIGSTOP (or a learn that hangs) kept its run "running" and the
    grid waited for it forever."""
    stopped = _spec("failing", overrides=(("failure", "stop"), ("fail_at", 500)))
    healthy = _spec("failing", seed=1, overrides=(("fail_at", 10**6),))
    said = []
    with _deadline(240):
        outcome = executor.run_grid([stopped, healthy], tmp_path, workers=1, echo=said.append, stall_timeout=4)
    assert outcome.failed == [stopped.run_name], outcome
    status = results.read_status(tmp_path / stopped.run_name)
    assert status["state"] == "stalled" and "no progress for 4s" in status["error"]
    assert results.read_status(tmp_path / healthy.run_name)["state"] == "finished"
    assert any(line.startswith(f"stalled {stopped.run_name}") for line in said), said
    status_out = CliRunner().invoke(main, ["status", str(tmp_path)]).output
    assert any("stalled" in line and "seed0" in line for line in status_out.splitlines()), status_out


# --- plugins ---------------------------------------------------------------------------------


PLUGINS = {
    "raising": "raise RuntimeError('broken plugin\\nsecond line')\n",
    "exiting": "import sys\nsys.exit(3)\n",
    "taking_slbo": "import algos\nalgos.register('slbo', __name__, 'X')\n",
    "replacing_random": (
        "import algos\nfrom algos.random_policy import RandomPolicy as X\n"
        "algos.register('random', __name__, 'X', override=True)\n"
    ),
}


@pytest.mark.parametrize(
    "value, message",
    [
        ("no_such_plugin", "HARNESS_PLUGINS names 'no_such_plugin', which is not an importable module"),
        ("plugin_algos, ,no_such.sub", "HARNESS_PLUGINS names 'no_such.sub', which is not an importable module"),
        ("raising", "plugin 'raising' (HARNESS_PLUGINS) raised on import: RuntimeError: broken plugin"),
        ("exiting", "plugin 'exiting' (HARNESS_PLUGINS) raised on import: SystemExit: 3"),
        (
            "taking_slbo",
            (
                "plugin 'taking_slbo' (HARNESS_PLUGINS): algorithm 'slbo' is already registered "
                "(algos.slbo.SLBO); taking_slbo.X may replace it only with register(..., override=True)"
            ),
        ),
        ("plugin_algos,", None),  # a trailing comma is nothing to import
        ("replacing_random", None),  # asked for explicitly
    ],
)
def test_a_plugin_that_cannot_load_is_one_line_for_every_command(tmp_path, monkeypatch, value, message):
    """Bug: a missing or raising plugin gave a 13-15-line traceback for every command; a plugin
    registering 'slbo' silently took over its run directories and hashes."""
    for name, text in PLUGINS.items():
        (tmp_path / f"{name}.py").write_text(text)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("HARNESS_PLUGINS", value)
    monkeypatch.setattr(algos, "REGISTRY", dict(algos.REGISTRY))
    monkeypatch.setattr(plugins, "_loaded", False)
    monkeypatch.setattr(plugins, "_error", None)
    for name in PLUGINS:
        monkeypatch.delitem(sys.modules, name, raising=False)
    for command in (["status", str(tmp_path / "none")], ["list"]):
        r = CliRunner().invoke(main, command)
        if message is None:
            assert "HARNESS_PLUGINS" not in r.output and "already registered" not in r.output, r.output
        else:
            assert r.exit_code == 2 and r.output.startswith(f"harness: error: {message}"), r.output
            assert r.output.count("\n") == 1, r.output
    if value == "replacing_random":
        assert algos.REGISTRY["random"][0] == "replacing_random"


@pytest.mark.heavy
def test_a_missing_plugin_is_one_line_from_the_installed_command(tmp_path):
    """Bug: the plugins were imported when harness.cli was, so no handler could catch it."""
    env = {**os.environ, "HARNESS_PLUGINS": "no_such_plugin"}
    r = subprocess.run(
        [sys.executable, "-m", "harness.cli", "status", str(tmp_path)],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
        check=False,
    )
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "no_such_plugin" in r.stderr, r.stderr


# --- the serial executor and --force ---------------------------------------------------------


def test_one_runs_os_error_in_the_serial_executor_fails_that_run_only(tmp_path, monkeypatch):
    """Bug: a PermissionError (or EIO) of one run ended the grid with a traceback."""
    real = runner.execute_run

    def flaky(entry_dict, *args, **kwargs):
        if entry_dict["spec"]["seed"] == 0:
            raise PermissionError(13, "Permission denied", str(Path(entry_dict["out"]) / "point"))
        return real(entry_dict, *args, **kwargs)

    monkeypatch.setattr(runner, "execute_run", flaky)
    said = []
    outcome = executor.run_grid([_spec(seed=0), _spec(seed=1)], tmp_path, backend="serial", echo=said.append)
    assert outcome.failed == ["point/random/seed0"]
    assert results.read_status(tmp_path / "point/random/seed1")["state"] == "finished"
    assert any("failed point/random/seed0: PermissionError" in line for line in said), said


def test_force_keeps_the_old_run_when_its_aside_name_is_taken(tmp_path, monkeypatch):
    """Bug: --force renamed the old run onto `seedN.replaced-<time>` and crashed when a file sat there."""
    spec = _spec()
    run_dir = tmp_path / spec.run_name
    run_dir.mkdir(parents=True)
    results.write_status(run_dir, "finished", hash="another-hash", steps=1000)
    monkeypatch.setattr(time, "strftime", lambda fmt, *args: "20240101-000000")
    squatter = run_dir.with_name("seed0.replaced-20240101-000000")
    squatter.write_text("not a run\n")
    executor.run_grid([spec], tmp_path, backend="serial", force=True, echo=_quiet)
    assert squatter.read_text() == "not a run\n"
    kept = run_dir.with_name("seed0.replaced-20240101-000000-2")
    assert results.read_status(kept)["hash"] == "another-hash"
    assert results.read_status(run_dir)["state"] == "finished"


# --- notes when they happen ------------------------------------------------------------------


def test_notes_are_said_while_the_run_runs_not_when_it_ends(tmp_path):
    """Bug: a note about a set-aside status.json came on the terminal only when the run ended."""
    spec = _spec()
    run_dir = tmp_path / spec.run_name
    run_dir.mkdir(parents=True)
    (run_dir / results.STATUS).write_text("{not json")
    heard = []

    def echo(line: str) -> None:
        if line.startswith("note:"):
            heard.append((line, (results.read_status(run_dir) or {}).get("state")))

    executor.run_grid([spec], tmp_path, backend="serial", echo=echo)
    assert len(heard) == 1 and "status.json was unusable" in heard[0][0]
    assert heard[0][1] != "finished"  # said before the run ended
    assert "status.json was unusable" in results.read_status(run_dir)["notes"][0]  # what a pool's driver polls


def test_the_driver_says_a_workers_notes_from_its_status_once(tmp_path):
    """Bug: notes came only with a run's summary, hours after they happened."""
    spec = _spec()
    said = []
    progress = Progress([spec], tmp_path, said.append, live=False)
    (tmp_path / spec.run_name).mkdir(parents=True)
    results.write_status(tmp_path / spec.run_name, "running", started=time.time(), notes=["eval.csv restored"])
    progress.poll_notes([spec])
    progress.poll_notes([spec])
    progress.record(
        {"run": spec.run_name, "state": "finished", "last_return": 0.0, "wall_time": 1.0, "notes": ["eval.csv restored"]}
    )
    assert [line for line in said if line.startswith("note:")] == [f"note: {spec.run_name}: eval.csv restored"]


# --- the Dask cluster's size -----------------------------------------------------------------


def test_the_local_dask_cluster_starts_no_more_workers_than_runs(tmp_path, monkeypatch):
    """Bug: one run on `--workers 8` started 8 Dask worker processes."""
    asked = []

    def fake(workers, *args, **kwargs):
        asked.append(workers)
        raise executor.DaskUnavailable("stop here")

    monkeypatch.setattr(dask_cluster, "local_cluster", fake)
    with pytest.raises(executor.DaskUnavailable):
        executor.run_grid([_spec()], tmp_path, workers=8, backend="dask", echo=_quiet)
    assert asked == [1]


# --- the tiny preset: seconds a run, "no data" is not divergence -----------------------------


@pytest.mark.heavy
def test_tiny_trpo_on_swimmer_runs_and_no_data_is_not_divergence(tmp_path):
    """Bug: no 500-step episode ends in tiny's 250-step batch; TRPO logged NaN for "no data" and the
    runner failed the run as diverged. The preset also left the budget at 1M."""
    budget = algos.preset_run("tiny")
    assert budget["steps"] <= 2000 and budget["eval_episodes"] <= 2
    overrides = {"trpo": {k: [v] for k, v in algos.preset("trpo", "tiny").items()}}
    specs = build_grid(
        ["trpo"], ["swimmer"], [0, 1], budget["steps"], overrides, budget["eval_every"], budget["eval_episodes"], preset="tiny"
    )
    outcome = executor.run_grid(specs, tmp_path, backend="serial", echo=_quiet)
    assert outcome.failed == [] and outcome.ran == 2
    rows = results.read_csv(tmp_path / "swimmer/trpo@tiny/seed0/diagnostics.csv")
    assert rows[0]["episode_return"] == ""  # no data: an empty cell, not nan
    algo = type("A", (), {"samples": 250})()
    runner._check_finite([{"episode_return": None}], algo)
    for diverged in (float("nan"), np.float32("inf")):
        with pytest.raises(runner.RunFailed, match="divergence"):
            runner._check_finite([{"loss": diverged}], algo)


def _pairs() -> list[tuple[str, str]]:
    pairs = []
    for name in algos.names():
        if algos.REGISTRY[name][0] == "plugin_algos":
            continue
        cls, _ = algos.get(name)
        for task in tasks.names():
            if not (getattr(cls, "needs_reward_fn", False) and tasks.get_task(task).reward_fn is None):
                pairs.append((name, task))
    return pairs


def _first_updates(name: str) -> int:
    """Samples for the tiny preset's first updates (and a diagnostics row) on any task."""
    values = algos.preset(name, "tiny")
    return max(
        values.get("samples_per_stage", 0) + 50, values.get("samples_per_update", 0) + 50, values.get("log_every", 0) + 50, 300
    )


@pytest.mark.parametrize("name, task", _pairs())
@pytest.mark.heavy
def test_the_tiny_preset_learns_without_divergence_on_every_pair(name, task):
    """Bug: tiny failed TRPO on swimmer (NaN for "no data"); every registered pair is checked."""
    cls, settings = algos.get(name)
    values = algos.preset(name, "tiny")
    if "total_samples" in {f.name for f in dataclasses.fields(settings)}:
        values["total_samples"] = algos.preset_run("tiny")["steps"]
    algo = cls(tasks.get_task(task), dataclasses.replace(settings, **values), seed=0)
    algo.learn(_first_updates(name))
    rows = algo.pop_diagnostics()
    runner._check_finite(rows, algo)
    if name != "random" and algos.REGISTRY[name][0].startswith("algos."):  # the check is not vacuous
        assert rows, f"{name} logged no diagnostics on {task}"
