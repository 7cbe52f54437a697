"""A hostile file system: nothing is written through a link or into a file with other hard links,
anywhere under a results directory or at an output path, and a run notices when its directory is
no longer the one it opened. Each hostile input has its own test."""

from __future__ import annotations

import json
import os

import pytest
from click.testing import CliRunner

import algos
from harness.cli import main
from harness.record import results
from harness.running import executor, runner
from harness.running.grid import build_grid


def _tiny(budget=1000, every=250, seeds=(0,)):
    overrides = {"trpo": {k: [v] for k, v in algos.preset("trpo", "tiny").items()}}
    return build_grid(["trpo"], ["point"], list(seeds), budget, overrides, every, 2, preset="tiny")


def test_a_run_whose_directory_is_swapped_for_a_link_stops_and_writes_nothing_there(tmp_path, monkeypatch):
    """Planted bug that fails it: the run going on through the path (its rows, checkpoint and
    finished status land in the link's target, and it reports finished)."""
    (spec,) = _tiny()
    out, outside = tmp_path / "out", tmp_path / "outside"
    outside.mkdir()
    run_dir = out / spec.run_name
    calls = {"n": 0}
    real = runner.evaluate

    def evaluate(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 3:  # the second evaluation: swap the directory for a link to elsewhere
            run_dir.rename(run_dir.with_name("seed0.moved"))
            os.symlink(outside, run_dir)
        return real(*args, **kwargs)

    monkeypatch.setattr(runner, "evaluate", evaluate)
    outcome = executor.run_grid([spec], out, backend="serial", echo=lambda _: None)
    assert outcome.failed == [spec.run_name]
    assert "no longer the directory the run opened" in outcome.summaries[spec.run_name]["error"]
    assert sorted(os.listdir(outside)) == []  # nothing written through the link


@pytest.mark.parametrize("name", ["eval.csv", "diagnostics.csv", "run.log"])
def test_a_run_file_with_another_hard_link_is_never_appended_to(tmp_path, name):
    """Planted bug that fails it: the resume appending to eval.csv (or diagnostics.csv, run.log)
    linked to a file elsewhere, which grows with the run's rows."""
    (spec,) = _tiny()
    out = tmp_path / "out"
    run_dir = out / spec.run_name
    executor.run_grid([spec], out, backend="serial", echo=lambda _: None)
    status = json.loads((run_dir / "status.json").read_text())
    (run_dir / "status.json").write_text(json.dumps({**status, "state": "interrupted"}))  # to be run again
    elsewhere = tmp_path / "someone-elses.txt"
    elsewhere.write_text("theirs\n")
    (run_dir / name).unlink()
    os.link(elsewhere, run_dir / name)
    outcome = executor.run_grid([spec], out, backend="serial", echo=lambda _: None)
    assert elsewhere.read_text() == "theirs\n"  # refused (the run fails), or the link replaced by a file of its own
    assert outcome.failed == [spec.run_name] or os.stat(run_dir / name).st_nlink == 1, outcome


def test_a_figure_folder_that_is_a_link_is_refused(tmp_path):
    """Planted bug that fails it: `harness figure` writing its runs and figure through OUT/NAME,
    a link planted to elsewhere."""
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (tmp_path / "out").mkdir()
    os.symlink(elsewhere, tmp_path / "out" / "demo")
    r = CliRunner().invoke(main, ["figure", "demo", "--envs", "point", "--out", str(tmp_path / "out"), "--dry-run"])
    assert r.exit_code == 2 and "is a symbolic link" in r.output and r.output.count("\n") == 1, r.output
    assert os.listdir(elsewhere) == []


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    out = tmp_path_factory.mktemp("evaluate")
    specs = _tiny(budget=500, seeds=(0, 1))
    assert executor.run_grid(specs, out, backend="serial", echo=lambda _: None).failed == []
    return out, [out / s.run_name for s in specs]


@pytest.mark.parametrize("kind", ["symlink", "fifo", "run file", "hard link"])
def test_evaluate_out_refuses_what_it_must_not_write(finished, tmp_path, kind):
    """Planted bugs that fail it: `evaluate --out` appending through a link, blocking on a FIFO,
    writing into a run directory's eval.csv, or into a file with another hard link."""
    out, (run_a, _) = finished
    target = tmp_path / "rows.csv"
    victim = tmp_path / "victim.csv"
    victim.write_text("theirs\n")
    if kind == "symlink":
        os.symlink(victim, target)
    elif kind == "fifo":
        os.mkfifo(target)
    elif kind == "hard link":
        os.link(victim, target)
    else:
        target = run_a / "eval.csv"
    before = (run_a / "eval.csv").read_bytes()
    r = CliRunner().invoke(main, ["evaluate", str(run_a), "--out", str(target)])
    assert r.exit_code == 2 and r.output.count("\n") == 1, r.output
    assert victim.read_text() == "theirs\n" and (run_a / "eval.csv").read_bytes() == before


def test_evaluate_out_on_a_full_disk_leaves_no_partial_file(finished, tmp_path, monkeypatch):
    """Planted bug that fails it: the rows appended in place (a full disk leaves an empty or cut file)."""
    import errno

    out, (run_a, _) = finished
    target = tmp_path / "rows.csv"
    real = results.atomic_file

    def full(path, *args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(results, "atomic_file", full)
    r = CliRunner().invoke(main, ["evaluate", str(run_a), "--out", str(target)])
    monkeypatch.setattr(results, "atomic_file", real)
    assert r.exit_code == 1 and "No space left on device" in r.output.splitlines()[-1], r.output
    assert not target.exists()


def test_an_agent_not_of_its_run_is_refused(finished):
    """Planted bug that fails it: seed 1's agent copied into seed 0's run, evaluated and compared
    against seed 0's eval.csv as if it were its agent."""
    out, (run_a, run_b) = finished
    saved = (run_a / "agent.pt").read_bytes()
    (run_a / "agent.pt").write_bytes((run_b / "agent.pt").read_bytes())
    try:
        r = CliRunner().invoke(main, ["evaluate", str(run_a)])
    finally:
        (run_a / "agent.pt").write_bytes(saved)
    assert r.exit_code == 2 and "refusing to compare it with that run's eval.csv" in r.output, r.output


LONG_NAME = "n" * 300
LONG_PATH = "/".join(["p" * 200] * 25)


@pytest.mark.parametrize("path", [LONG_NAME, LONG_PATH], ids=["name too long", "path too long"])
@pytest.mark.parametrize(
    "command",
    [
        ["run", "--algos", "random", "--envs", "point", "--steps", "500", "--eval-every", "250", "--out", "{p}"],
        ["figure", "demo", "--envs", "point", "--dry-run", "--out", "{p}"],
        ["compare", "{root}", "--out", "{p}"],
        ["collect", "{root}", "--out", "{p}"],
        ["plot", "{root}", "--out", "{p}"],
        ["evaluate", "{run}", "--out", "{p}"],
        ["status", "{p}"],
        ["compare", "{p}"],
    ],
)
def test_a_path_longer_than_the_system_takes_is_one_line(finished, tmp_path, monkeypatch, path, command):
    """Planted bug that fails it: the OSError of a too-long path left to Python (a 30-40-line
    traceback), or a partial directory made before it."""
    out, (run_a, _) = finished
    monkeypatch.chdir(tmp_path)
    args = [a.format(p=path, root=out, run=run_a) for a in command]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 2 and r.output.count("\n") == 1 and "long" in r.output, r.output
    assert len(r.output) < 400
    assert os.listdir(tmp_path) == []


def test_a_directory_not_named_in_utf8_inside_a_results_tree_is_read(finished, tmp_path):
    """Planted bug that fails it: the run's directory written into collect's and evaluate's CSVs
    as Python's lone surrogates (UnicodeEncodeError: a traceback, no file)."""
    import shutil

    out, (run_a, _) = finished
    tree = tmp_path / "tree"
    bad = os.fsdecode(b"bad\xff")
    shutil.copytree(run_a, tree / bad / "point" / "trpo@tiny" / "seed0")  # a folder of runs so named
    r = CliRunner().invoke(main, ["collect", str(tree), "--out", str(tmp_path / "e.csv")])
    assert r.exit_code == 0, r.output
    assert "bad\\xff" in (tmp_path / "e.csv").read_text(encoding="utf-8")
    r = CliRunner().invoke(main, ["evaluate", str(tree), "--out", str(tmp_path / "ev.csv")])
    assert r.exit_code == 0, r.output
    assert "bad\\xff" in (tmp_path / "ev.csv").read_text(encoding="utf-8")


@pytest.mark.heavy
def test_run_force_with_its_output_closed_does_its_work(tmp_path):
    """Planted bugs that fail it: the worker dying on `sys.stdout.flush()` of a closed stream (its
    run failed with AttributeError), GLFW's loader failing on a closed stderr (the command died at
    import, after --force had set the old run aside)."""
    import subprocess
    import sys

    args = ["run", "--algos", "random", "--envs", "point", "--steps", "1000", "--out", str(tmp_path), "--workers", "1"]
    assert CliRunner().invoke(main, [*args, "--eval-every", "250"]).exit_code == 0  # then replaced: another interval

    def close_output():
        os.close(1)
        os.close(2)

    r = subprocess.run(
        [sys.executable, "-c", "from harness.entry import main; main()", *args, "--eval-every", "500", "--force"],
        preexec_fn=close_output,
        timeout=300,
        check=False,
    )
    assert r.returncode == 0
    status = json.loads((tmp_path / "point/random/seed0/status.json").read_text())
    assert status["state"] == "finished" and status["steps"] == 1000
    assert [p.name for p in (tmp_path / "point/random").iterdir() if ".replaced-" in p.name]


def _dry_run(*args: str):
    return CliRunner().invoke(main, ["run", "--algos", "random", "--envs", "point", "--preset", "tiny", "--dry-run", *args])


def test_an_out_that_is_a_dangling_link_is_one_line(tmp_path):
    """Planted bug that fails it: the link's check dropped (a FileExistsError for each run)."""
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    r = _dry_run("--out", str(tmp_path / "dangling"))
    assert r.exit_code == 2 and r.output.count("\n") == 1 and "is a symbolic link to" in r.output, r.output
    assert not (tmp_path / "nowhere").exists()


def test_an_out_going_up_after_a_link_is_one_line(tmp_path):
    """`link/..` reads as the link's folder but the system goes up from the link's target: planned
    in one place, written in another. Planted bug that fails it: the '..' check dropped."""
    (tmp_path / "real/sub").mkdir(parents=True)
    (tmp_path / "link").symlink_to(tmp_path / "real/sub")
    r = _dry_run("--out", str(tmp_path / "link/../x"))
    assert r.exit_code == 2 and r.output.count("\n") == 1 and "'..' after the symbolic link" in r.output, r.output
    assert str(tmp_path / "real") in r.output


@pytest.mark.parametrize("address", ["bad addr", "127.0.0.1:99999", "host", ":8787", "h:port"])
def test_a_malformed_dashboard_address_is_one_line_before_anything_starts(tmp_path, address):
    """Planted bug that fails it: the address handed to Dask unchecked (80 lines of traceback)."""
    r = _dry_run("--executor", "dask", "--dashboard", address, "--out", str(tmp_path / "o"))
    assert r.exit_code == 2 and r.output.count("\n") == 1 and "is not HOST:PORT" in r.output, r.output


def test_a_reader_output_through_a_link_into_a_run_directory_is_refused(finished, tmp_path):
    """A directory link inside the results tree that leads into a run directory: the reader's
    output would land among the run's own files. Planted bug that fails it: the run directory
    judged from the path as written, not where it leads."""
    out, (run_dir, _) = finished
    (tmp_path / "into-run").symlink_to(run_dir)
    r = CliRunner().invoke(main, ["compare", str(out), "--out", str(tmp_path / "into-run")])
    assert r.exit_code == 2 and "inside the run directory" in r.output, r.output
    assert not (run_dir / "compare.md").exists()


def test_the_tensorboard_event_file_is_never_written_through_a_link(tmp_path, monkeypatch):
    """A link planted where the event file goes (its name is time, host, pid and a counter):
    refused, its target untouched. Planted bug that fails it: the event file opened with plain
    open() (as TensorBoard's own writer does), which follows the link."""
    pytest.importorskip("tensorboard")
    import itertools
    import socket

    from harness.running import tensorboard

    monkeypatch.setattr(tensorboard.time, "time", lambda: 1.8e9)
    monkeypatch.setattr(tensorboard, "_COUNTER", itertools.count())
    target = tmp_path / "elsewhere"
    target.write_bytes(b"someone's file")
    name = f"events.out.tfevents.1800000000.{socket.gethostname()}.{os.getpid()}.0"
    (tmp_path / name).symlink_to(target)
    with pytest.raises(results.UnsafeFile):
        tensorboard.ScalarLog(tmp_path)
    assert target.read_bytes() == b"someone's file"


def test_a_task_that_cannot_render_says_so_in_gymnasium_s_words():
    """Planted bug that fails it: the point task's constructor without render_mode (TypeError)."""
    import gymnasium

    import harness.tasks  # noqa: F401 - registers the ids

    with pytest.raises(gymnasium.error.UnsupportedMode):
        gymnasium.make("slbo/Point-v0", render_mode="rgb_array")


def test_copies_of_a_run_planted_under_other_seeds_are_one_story_everywhere(tmp_path):
    """Copies of seed 0's directory planted as seeds 1 and 2: `run --dry-run`, `status` and
    `compare` say the same words, with the command that fixes it, and compare counts seed 0 once.
    Planted bugs that fail it: status calling the copies finished; compare leaving them out with
    other words (or pooling them as seeds)."""
    import shutil

    from harness.record.identity import misplaced

    base = ["--algos", "random", "--envs", "point", "--preset", "tiny", "--out", str(tmp_path / "r")]
    assert CliRunner().invoke(main, ["run", *base, "--executor", "serial"]).exit_code == 0
    runs = tmp_path / "r/point/random"
    for seed in (1, 2):
        shutil.copytree(runs / "seed0", runs / f"seed{seed}")
    said = misplaced(runs / "seed1")
    assert said and "its config.json is of point/random/seed0, not of point/random/seed1" in said
    assert "rm -r" in said  # seed 0 is where it belongs: the copy is removed, not moved onto it
    plan_ = CliRunner().invoke(main, ["run", *base, "--seeds", "3", "--dry-run"])
    status = CliRunner().invoke(main, ["status", str(tmp_path / "r")])
    compared = CliRunner().invoke(main, ["compare", str(tmp_path / "r"), "--out", str(tmp_path / "c")])
    for output in (plan_.output, status.output, compared.output):
        assert said in output, output
    assert "misplaced" in status.output and status.output.count("finished") == 1, status.output
    assert compared.exit_code == 0 and "|       1 |" in (tmp_path / "c/compare.md").read_text()


def test_evaluate_video_into_a_run_directory_is_refused(finished):
    """`--video` is refused where `--out` is: inside a run directory (a run's own files are the
    run's). Planted bug that fails it: the video's path checked only for its suffix and existence."""
    _, (run_a, _) = finished
    r = CliRunner().invoke(main, ["evaluate", str(run_a), "--video", str(run_a / "film.mp4")])
    assert r.exit_code == 2 and "inside the run directory" in r.output and r.output.count("\n") == 1, r.output
    assert not (run_a / "film.mp4").exists()
