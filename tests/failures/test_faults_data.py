"""Damaged files and a full disk lose nothing and change nothing silently.

In-process (serial backend, the toy task), so each test takes seconds."""

from __future__ import annotations

import csv
import errno
import json
from pathlib import Path

import pytest
import tiny
import torch
from click.testing import CliRunner

from harness.cli import main
from harness.running import runner
from harness.running.grid import build_grid

RUN = "point/random/seed0"
GRID = tiny.grid(steps=2000)


def _cli(*args: str):
    return CliRunner().invoke(main, list(args))


def _steps(run_dir: Path) -> list[str]:
    with open(run_dir / "eval.csv") as f:
        return [row["steps"] for row in csv.DictReader(f)]


def _rows(run_dir: Path) -> list[dict[str, str]]:
    with open(run_dir / "eval.csv") as f:
        return [{k: v for k, v in row.items() if k != "wall_time"} for row in csv.DictReader(f)]


def _interrupted_run(out: Path, monkeypatch, at_call: int = 7) -> Path:
    """A run stopped (as by Ctrl-C) during its 4th evaluation: checkpoints at 500 and 1000 samples,
    eval rows 0, 500, 1000. Each evaluation calls `evaluate` twice (sampled and mean actions)."""
    calls = {"n": 0}
    real = runner.evaluate

    def evaluate(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == at_call:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(runner, "evaluate", evaluate)
    assert _cli(*GRID, "--out", str(out)).exit_code == 130
    monkeypatch.setattr(runner, "evaluate", real)
    run_dir = out / RUN
    assert (run_dir / "checkpoint.pt").exists() and _steps(run_dir) == ["0", "500", "1000"]
    return run_dir


@pytest.fixture
def reference(tmp_path) -> Path:
    r = _cli(*GRID, "--out", str(tmp_path / "ref"))
    assert r.exit_code == 0, r.output
    return tmp_path / "ref" / RUN


# --- 1. resume verifies the CSV against the checkpoint -------------------------------------------


@pytest.mark.parametrize("damage", ["header only", "row changed"])
@pytest.mark.heavy
def test_resume_restores_eval_rows_the_checkpoint_wrote(tmp_path, monkeypatch, reference, damage):
    """Planted bug that fails it: a restore that compares row counts only (`row changed` keeps the
    count and the CRLF line endings, and changes one number)."""
    run_dir = _interrupted_run(tmp_path / "out", monkeypatch)
    raw = (run_dir / "eval.csv").read_bytes()
    lines = raw.splitlines(keepends=True)  # bytes: the CSV's CRLF endings stay as written
    if damage == "header only":
        damaged = lines[0]
    else:  # the 500-sample row's return_mean replaced by a number the run never wrote
        fields = lines[2].split(b",")
        assert fields[4] == b"500" and fields[6] != b"123.0"
        fields[6] = b"123.0"
        damaged = b"".join(lines[:2]) + b",".join(fields) + b"".join(lines[3:])
        assert damaged != raw and damaged.count(b"\r\n") == raw.count(b"\r\n")  # one value, nothing else
    (run_dir / "eval.csv").write_bytes(damaged)
    r = _cli(*GRID, "--out", str(tmp_path / "out"))
    assert r.exit_code == 0, r.output
    assert _rows(run_dir) == _rows(reference)  # nothing lost: the same rows as an uninterrupted run
    assert "eval.csv did not match its checkpoint" in r.output  # said on the terminal
    assert len(list(run_dir.glob("eval.csv.bad-*"))) == 1  # the damaged file is kept, not deleted


# --- 2. a finished run's eval.csv damaged later ----------------------------------------------------


def _two_seeds(out: Path) -> None:
    r = _cli(*GRID, "--seeds", "2", "--out", str(out))
    assert r.exit_code == 0, r.output


DAMAGE = {
    "last row cut": lambda b: b[:-4],
    "header only": lambda b: b.split(b"\n", 1)[0] + b"\n",
    "empty": lambda b: b"",
    "binary": lambda b: bytes(range(256)),
    "extra column": lambda b: b.replace(b"\n", b",7\n", 2).replace(b",7\n", b"\n", 1),
}


@pytest.mark.parametrize("damage", DAMAGE)
@pytest.mark.heavy
def test_compare_flags_and_skips_a_damaged_finished_run(tmp_path, damage):
    _two_seeds(tmp_path)
    path = tmp_path / "point/random/seed1/eval.csv"
    path.write_bytes(DAMAGE[damage](path.read_bytes()))
    r = _cli("compare", str(tmp_path), "--out", str(tmp_path / "cmp"))
    assert r.exit_code == 0, r.output
    assert "left out" in r.output and "seed1" in r.output and "changed since the run finished" in r.output
    returns = (tmp_path / "cmp" / "compare_returns.csv").read_text().splitlines()
    assert returns[1].split(",")[3] == "1"  # one seed left, and it is seed 0's value
    status = json.loads((tmp_path / "point/random/seed1/status.json").read_text())
    assert status["state"] == "finished"  # nothing rewritten


@pytest.mark.heavy
def test_status_plot_collect_flag_a_damaged_finished_run(tmp_path):
    _two_seeds(tmp_path)
    (tmp_path / "point/random/seed1/eval.csv").write_bytes(bytes(range(256)))
    shown = _cli("status", str(tmp_path))
    assert shown.exit_code == 0 and "damaged" in shown.output
    plot = _cli("plot", str(tmp_path), "--out", str(tmp_path / "curves"))
    assert plot.exit_code == 0 and "left out" in plot.output, plot.output
    collected = _cli("collect", str(tmp_path), "--out", str(tmp_path / "e.csv"))
    assert collected.exit_code == 0 and "left out" in collected.output and "from 1 runs" in collected.output


# --- 3. a damaged status.json ------------------------------------------------------------------


@pytest.mark.parametrize("content", [bytes(range(256)), b"[1, 2]", None])
@pytest.mark.heavy
def test_damaged_status_is_unknown_and_the_grid_goes_on(tmp_path, content):
    _two_seeds(tmp_path)
    path = tmp_path / "point/random/seed1/status.json"
    if content is None:  # a string where a number belongs
        data = json.loads(path.read_text())
        content = json.dumps({**data, "steps": "many", "last_return": "high"}).encode()
    path.write_bytes(content)
    shown = _cli("status", str(tmp_path))
    assert shown.exit_code == 0, shown.output
    line = next(x for x in shown.output.splitlines() if "seed1" in x)
    assert "unknown" in line and "status.json" in line
    again = _cli(*GRID, "--seeds", "2", "--out", str(tmp_path))
    assert again.exit_code == 0, again.output
    assert "status.json was unusable" in again.output
    assert json.loads(path.read_text())["state"] == "finished"
    assert list(path.parent.glob("status.json.bad-*"))  # the damaged file is kept


# --- 4. checkpoints that load but cannot be used -------------------------------------------------


class NotAllowed:
    """Pickled as code: torch.load(weights_only=True) refuses it."""


def test_checkpoint_of_the_wrong_structure_is_set_aside_and_the_run_restarts(tmp_path, monkeypatch, reference):
    run_dir = _interrupted_run(tmp_path / "out", monkeypatch)
    (spec,) = build_grid(["random"], ["point"], [0], 2000, {}, 500, 2)
    torch.save(
        {"hash": spec.result_hash(), "algo": {"nonsense": 1}, "eval_rows": 2, "diagnostics_rows": 0, "wall_time": 1.0},
        run_dir / "checkpoint.pt",
    )
    r = _cli(*GRID, "--out", str(tmp_path / "out"))
    assert r.exit_code == 0, r.output
    assert "wrong structure" in r.output and "checkpoint.pt.bad-" in r.output
    assert len(list(run_dir.glob("checkpoint.pt.bad-*"))) == 1
    assert _rows(run_dir) == _rows(reference)


@pytest.mark.parametrize("finished", [False, True])
def test_a_damaged_checkpoint_is_one_story_in_status_the_dry_run_and_the_run(tmp_path, monkeypatch, finished):
    """An unfinished run's damaged checkpoint (what it resumes from) and a finished run's kept one
    (what it grows from) are told in the same words by `harness status`, the dry run and the run
    that finds it, each with what fixes it. Planted bugs that fail it: status not looking at the
    checkpoint; the plan calling the run a resume (or an extension) that the worker then starts
    over; the run's note in other words."""
    out = tmp_path / "out"
    if finished:
        assert _cli(*GRID, "--out", str(out)).exit_code == 0
        run_dir = out / RUN
        grow = ["--steps", "4000"]
    else:
        run_dir, grow = _interrupted_run(out, monkeypatch), []
    (run_dir / "checkpoint.pt").write_bytes(bytes(range(256)) * 8)
    said = "checkpoint.pt is not a checkpoint torch can read (damaged, or another kind of file)"
    fix = "harness prune" if finished else "the run's next `harness run` keeps it aside"
    status = _cli("status", str(out))
    assert said in status.output and fix in status.output, status.output
    dry = _cli(*GRID, *grow, "--out", str(out), "--dry-run")
    assert said in dry.output and fix in dry.output, dry.output
    assert ("CONFLICT" if finished else "run (checkpoint.pt unusable") in dry.output and "resume (" not in dry.output
    r = _cli(*GRID, *grow, "--out", str(out))
    if finished:  # it cannot grow: refused before anything runs, the file left as it is
        assert r.exit_code == 2 and said in r.output, r.output
        assert not list(run_dir.glob("checkpoint.pt.bad-*"))
    else:
        assert r.exit_code == 0 and f"{said}; kept as checkpoint.pt.bad-" in r.output, r.output
        assert "the plan said" not in r.output  # the plan and the worker agree
        assert json.loads((run_dir / "status.json").read_text())["state"] == "finished"


def test_checkpoint_refused_by_weights_only_is_reported_on_the_terminal(tmp_path, monkeypatch):
    run_dir = _interrupted_run(tmp_path / "out", monkeypatch)
    torch.save({"hash": "x", "algo": NotAllowed()}, run_dir / "checkpoint.pt")
    r = _cli(*GRID, "--out", str(tmp_path / "out"))
    assert r.exit_code == 0, r.output
    assert "weights_only" in r.output and "checkpoint.pt.bad-" in r.output


# --- 5. a full disk ------------------------------------------------------------------------------


@pytest.mark.heavy
def test_disk_full_fails_the_run_stops_the_grid_and_the_rerun_resumes(tmp_path, monkeypatch, reference):
    """Simulated ENOSPC (the fault-injection script uses a real tmpfs): the 2nd checkpoint write
    fails half-way."""
    real_save = torch.save
    calls = {"n": 0}

    def save(obj, f, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 2:
            f.write(b"half a checkpoint")
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_save(obj, f, *args, **kwargs)

    monkeypatch.setattr(torch, "save", save)
    out = tmp_path / "out"
    r = CliRunner().invoke(main, [*GRID, "--seeds", "2", "--out", str(out)])
    monkeypatch.setattr(torch, "save", real_save)
    assert r.exit_code == 1, r.output
    errors = [x for x in r.output.splitlines() if x.startswith("harness: error:")]
    assert len(errors) == 1 and "no space left on device" in errors[0] and "Traceback" not in r.output
    status = json.loads((out / RUN / "status.json").read_text())
    assert status["state"] == "failed" and "no space left on device" in status["error"]
    assert not list(out.glob("**/*.tmp")) and not list(out.glob("**/.*tmp*"))  # no partial temp file
    assert not (out / "point/random/seed1").exists()  # the grid stopped: seed 1 would hit the same wall
    again = _cli(*GRID, "--seeds", "2", "--out", str(out))
    assert again.exit_code == 0, again.output
    assert "resumed from its checkpoint" in (out / RUN / "run.log").read_text()
    assert _rows(out / RUN) == _rows(reference)
