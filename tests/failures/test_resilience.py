"""Nothing lost on the way: kill and resume, concurrent `harness run`s, NaN runs fail clearly."""

from __future__ import annotations

import csv
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import tiny
import torch

import algos

# heavy (`make test-fast` skips them): real grids killed, resumed and run side by side in subprocesses.
pytestmark = pytest.mark.heavy


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "harness.cli", *args]


def _eval_rows(path: Path) -> list[dict[str, str]]:
    with open(path) as f:
        return [{k: v for k, v in row.items() if k != "wall_time"} for row in csv.DictReader(f)]


def _small(algo: str) -> list[str]:
    if algo == "slbo":
        sets = [
            "samples_per_stage=500",
            "n_inner=2",
            "n_model=10",
            "n_policy=2",
            "imagined_rollouts=4",
            "imagined_horizon=50",
            "model_hidden=[32,32]",
        ]
    elif algo == "trpo":
        sets = ["samples_per_update=250", "n_envs=2"]  # columns of 125 steps: cut mid-episode
    elif algo == "sac":
        sets = ["learning_starts=200", "batch_size=32"]
    else:
        sets = []
    return [a for s in sets for a in ("--set", f"{algo}.{s}")]


def _importable(name: str) -> bool:
    try:
        algos.get(name)
    except ImportError:
        return False
    return True


# `harness run` in a process that kills itself (SIGKILL: nothing cleans up) at an event, not after a
# delay: as it is about to write its third checkpoint, so eval.csv holds a row the checkpoint has not.
KILLED_AT_THIRD_CHECKPOINT = """
import os, signal, sys
from harness.running import checkpoints
from harness.cli import main
real_save, saved = checkpoints.save, []
def save_checkpoint(*args, **kwargs):
    if len(saved) == 2:
        os.kill(os.getpid(), signal.SIGKILL)
    real_save(*args, **kwargs)
    saved.append(1)
checkpoints.save = save_checkpoint
sys.argv[0] = "harness"
main()
"""


@pytest.mark.parametrize("algo", [a for a in ("slbo", "trpo", "sac") if _importable(a)])
def test_killed_run_resumes_to_the_same_csv(tmp_path, algo):
    """Planted bugs that fail it: a resume that keeps the row written after the checkpoint (1425
    twice); one that starts over (the log says so)."""
    # Evaluations (and checkpoints) every 475 samples fall mid-episode (the horizon is 50).
    args = [
        "run",
        "--algos",
        algo,
        "--envs",
        "point",
        "--steps",
        "2850",
        "--eval-every",
        "475",
        "--eval-episodes",
        "2",
        "--executor",
        "serial",
        *_small(algo),
    ]
    ref, killed = tmp_path / "ref", tmp_path / "killed"
    assert subprocess.run(_cli(*args, "--out", str(ref)), capture_output=True).returncode == 0
    died = subprocess.run(
        [sys.executable, "-c", KILLED_AT_THIRD_CHECKPOINT, *args, "--out", str(killed)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert died.returncode == -signal.SIGKILL, died.stderr
    (run_dir,) = killed.glob(f"point/{algo}*/seed0")
    rows = [r["steps"] for r in _eval_rows(run_dir / "eval.csv")]
    assert (run_dir / "checkpoint.pt").exists() and rows == ["0", "475", "950", "1425"]  # 1425: after the checkpoint
    status = json.loads((run_dir / "status.json").read_text())
    assert status["state"] == "running" and status["checkpoint_steps"] == 950  # nobody wrote "finished"
    shown = subprocess.run(_cli("status", str(killed)), capture_output=True, text=True).stdout
    assert "stopped" in shown and "running" not in shown  # no live process holds its lock
    resumed = subprocess.run(_cli(*args, "--out", str(killed)), capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr
    assert "resumed from its checkpoint at 950 samples" in (run_dir / "run.log").read_text()
    (ref_dir,) = ref.glob(f"point/{algo}*/seed0")
    assert _eval_rows(run_dir / "eval.csv") == _eval_rows(ref_dir / "eval.csv")
    kept = [torch.load(d / "checkpoint.pt", weights_only=True)["algo"] for d in (run_dir, ref_dir)]  # to grow from
    assert repr(kept[0]) == repr(kept[1])


def test_two_concurrent_runs_share_a_directory(tmp_path):
    args = _cli(
        "run",
        "--algos",
        "random",
        "--envs",
        "swimmer",
        "--seeds",
        "4",
        "--steps",
        "3000",
        "--eval-every",
        "1000",
        "--eval-episodes",
        "2",
        "--workers",
        "1",
        "--out",
        str(tmp_path),
    )
    a = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    b = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out_a, out_b = a.communicate(timeout=300)[0], b.communicate(timeout=300)[0]
    assert a.returncode == 0 and b.returncode == 0
    for seed in range(4):
        run = tmp_path / f"swimmer/random/seed{seed}"
        assert json.loads((run / "status.json").read_text())["state"] == "finished"
        # Each run was executed exactly once: one start line in its log, one row per evaluation.
        assert (run / "run.log").read_text().count("run swimmer/random") == 1
        assert [r["steps"] for r in _eval_rows(run / "eval.csv")] == ["0", "1000", "2000", "3000"]
    executed = [line for line in (out_a + out_b).splitlines() if line.startswith("finished ") and "another process" not in line]
    assert len(executed) == 4


def test_nan_parameters_fail_with_a_reason(tmp_path):
    r = subprocess.run(
        _cli(
            "run",
            "--algos",
            "failing",
            "--envs",
            "point",
            "--steps",
            "2000",
            "--eval-every",
            "500",
            "--eval-episodes",
            "1",
            "--set",
            "failing.failure=nanparam",
            "--out",
            str(tmp_path),
        ),
        capture_output=True,
        text=True,
    )
    assert r.returncode == 1
    status = json.loads((tmp_path / "point/failing@failure=nanparam/seed0/status.json").read_text())
    assert status["state"] == "failed" and "'weights' is NaN/inf" in status["error"]


def test_dask_backend_runs_the_toy_grid_on_a_local_cluster(tmp_path):
    pytest.importorskip("distributed")
    r = subprocess.run(
        _cli(
            "run",
            "--algos",
            "random,failing",
            "--set",
            "failing.failure=raise",
            "--envs",
            "point",
            "--seeds",
            "2",
            "--steps",
            "1000",
            "--eval-every",
            "500",
            "--eval-episodes",
            "2",
            "--executor",
            "dask",
            "--workers",
            "2",
            "--out",
            str(tmp_path),
        ),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 1  # the failing runs fail; the others finish
    for seed in (0, 1):
        assert json.loads((tmp_path / f"point/random/seed{seed}/status.json").read_text())["state"] == "finished"
        failed = json.loads((tmp_path / f"point/failing@failure=raise/seed{seed}/status.json").read_text())
        assert failed["state"] == "failed" and "injected failure" in failed["error"]
    rows = _eval_rows(tmp_path / "point/random/seed0/eval.csv")
    assert [r["steps"] for r in rows] == ["0", "500", "1000"]


def test_ctrl_c_marks_runs_interrupted_and_the_rerun_resumes(tmp_path):
    """Planted bugs that fail it: Ctrl-C leaving the runs "running"; a rerun that starts over."""
    args = _cli(
        "run",
        "--algos",
        "trpo",
        "--envs",
        "point",
        "--seeds",
        "2",
        "--steps",
        "100k",
        "--eval-every",
        "5k",
        "--eval-episodes",
        "2",
        "--workers",
        "2",
        "--out",
        str(tmp_path),
    )
    # A test run started in the background (`make test &`) inherits an ignored SIGINT, as POSIX
    # shells give background jobs; the harness must see the default disposition, as in a terminal.
    proc = subprocess.Popen(
        args,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    # Ctrl-C once both runs have a checkpoint (5k of a 100k run: the window is wide); never
    # without them, or the test would check an interrupt that came before anything was saved.
    deadline = time.time() + 120
    while time.time() < deadline and len(list(tmp_path.glob("point/trpo/seed*/checkpoint.pt"))) < 2:
        if proc.poll() is not None:
            pytest.fail(f"the grid ended before both runs had a checkpoint: {proc.communicate()[0]}")
        time.sleep(0.1)
    if len(list(tmp_path.glob("point/trpo/seed*/checkpoint.pt"))) < 2:
        proc.kill()
        pytest.fail("no checkpoint of both runs within 120 s; no Ctrl-C sent")
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 130, out
    states = {json.loads(p.read_text())["state"] for p in tmp_path.glob("point/trpo/seed*/status.json")}
    assert states == {"interrupted"}
    resumed = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0
    for seed in (0, 1):
        assert "resumed from its checkpoint" in (tmp_path / f"point/trpo/seed{seed}/run.log").read_text()


def _interrupt(run_dir: Path, steps: int) -> None:
    """Make a finished run look like one stopped at `steps` with its checkpoint (as SIGKILL leaves it)."""
    status = json.loads((run_dir / "status.json").read_text())
    status.update(state="running", steps=steps, checkpoint_steps=steps, pid=None)
    (run_dir / "status.json").write_text(json.dumps(status))
    tiny.checkpoint(run_dir, status["hash"])


def test_an_unfinished_run_with_other_settings_is_kept_aside_not_overwritten(tmp_path):
    # The budget is in the result hash but not in the run's directory name (a task version is alike).
    base = [
        "run",
        "--algos",
        "random",
        "--envs",
        "point",
        "--eval-every",
        "500",
        "--eval-episodes",
        "2",
        "--executor",
        "serial",
        "--out",
        str(tmp_path),
    ]
    assert subprocess.run(_cli(*base, "--steps", "1500"), capture_output=True).returncode == 0
    run_dir = tmp_path / "point/random/seed0"
    old_rows = _eval_rows(run_dir / "eval.csv")
    _interrupt(run_dir, 1000)
    plan = subprocess.run(_cli(*base, "--steps", "1500", "--dry-run"), capture_output=True, text=True).stdout
    assert "resume (1,000 of 1,500 done)" in plan  # the same settings resume from the checkpoint
    plan = subprocess.run(_cli(*base, "--steps", "1000", "--dry-run"), capture_output=True, text=True).stdout
    assert "other settings: kept aside" in plan
    rerun = subprocess.run(_cli(*base, "--steps", "1000"), capture_output=True, text=True)
    assert rerun.returncode == 0, rerun.stderr
    assert "with other settings" in (run_dir / "run.log").read_text()
    (kept,) = run_dir.glob("eval.csv.hash-*")
    assert _eval_rows(kept) == old_rows  # the partial run's results, intact
    assert [r["steps"] for r in _eval_rows(run_dir / "eval.csv")] == ["0", "500", "1000"]
    assert list(run_dir.glob("checkpoint.pt.hash-*")) and list(run_dir.glob("status.json.hash-*"))


def test_the_estimate_leaves_out_what_interrupted_runs_have_done(tmp_path):
    from harness.record.identity import RunSpec
    from harness.running.plan import Action, Plan, estimate_seconds, spec_seconds

    spec = RunSpec("slbo", "point", 0, 100_000, (), 10_000, 10)
    run_dir = tmp_path / spec.run_name
    run_dir.mkdir(parents=True)
    (run_dir / "status.json").write_text(
        json.dumps({"state": "interrupted", "hash": spec.result_hash(), "steps": 50_000, "checkpoint_steps": 40_000})
    )
    (entry,) = Plan.of([spec], tmp_path).entries
    assert (entry.action, entry.done) == (Action.RUN, 0)  # no checkpoint: it starts over
    tiny.checkpoint(run_dir, spec.result_hash())
    (entry,) = Plan.of([spec], tmp_path).entries
    assert (entry.action, entry.done) == (Action.RESUME, 40_000)  # where the checkpoint resumes, not the last eval
    assert estimate_seconds([spec], {spec.run_name: entry.done}) == pytest.approx(spec_seconds(spec) * 0.6)
    assert Plan.of([spec], tmp_path).estimate(1).core_hours * 3600 == pytest.approx(spec_seconds(spec) * 0.6)
    other = RunSpec("slbo", "point", 0, 200_000, (), 10_000, 10)  # same directory, another hash
    (entry,) = Plan.of([other], tmp_path).entries
    assert (entry.action, entry.done) == (Action.SET_ASIDE, 0)
