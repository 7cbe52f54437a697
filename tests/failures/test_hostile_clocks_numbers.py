"""Hostile clocks and numbers: stall detection on a monotonic clock (a jump of the wall clock
neither kills a healthy run nor hides a hung one), sample counts exact end to end, and options
parsed exactly (each hostile input its own test)."""

from __future__ import annotations

import json
import subprocess
import sys
import types

import pytest
from click.testing import CliRunner

from harness.cli import main
from harness.record.identity import RunSpec
from harness.running import executor, supervision
from harness.running.grid import GridError, parse_count
from harness.running.plan import decide


class _Clock:
    def __init__(self) -> None:
        self.mono, self.wall = 500.0, 1.8e9

    def monotonic(self) -> float:
        return self.mono

    def time(self) -> float:
        return self.wall


@pytest.fixture
def worker():
    """A process standing for the pool's worker: a stalled run's worker is killed by its pid."""
    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    yield proc
    proc.kill()
    proc.wait()


def _watch(tmp_path, monkeypatch, worker, timeout=100.0):
    clock = _Clock()
    monkeypatch.setattr(executor, "time", clock)
    monkeypatch.setattr(supervision, "time", clock)
    spec = decide(RunSpec("random", "point", 0, 1000, (), 500, 2), tmp_path)  # the plan's entry, as the pool has it
    pool = executor._Pool([], 1, 1, None, {})
    pool.started_before = {spec.name: None}
    pool.pool = types.SimpleNamespace(_processes={worker.pid: types.SimpleNamespace(join=worker.wait)})
    stalls = []
    progress = types.SimpleNamespace(record=lambda summary: stalls.append(summary["run"]))
    watch = supervision.Supervisor(pool, progress, timeout)
    spec.run_dir.mkdir(parents=True)

    def stalled_runs(in_flight):  # the runs the supervisor left as stalled at this look
        before = len(stalls)
        watch.leave_stalled(in_flight)
        return [e for e in in_flight if e.name in stalls[before:]]

    return clock, spec, types.SimpleNamespace(stalled_runs=stalled_runs)


def _status(tmp_path, spec, updated, pid):
    (spec.run_dir / "status.json").write_text(
        json.dumps({"state": "running", "started": 1.0, "updated": updated, "hash": spec.spec.result_hash(), "pid": pid})
    )


def test_a_wall_clock_jump_forward_does_not_stall_a_healthy_run(tmp_path, monkeypatch, worker):
    """Planted bug that fails it: the stall timed as the driver's wall time less the run's last
    update (a clock set forward by a day makes every run look stalled)."""
    clock, spec, run = _watch(tmp_path, monkeypatch, worker)
    for i in range(6):
        clock.wall += 86_400 if i == 2 else 50  # the driver's wall clock jumps forward a day
        clock.mono += 50
        _status(tmp_path, spec, updated=1.8e9 + 50 * i, pid=worker.pid)  # the run keeps moving
        assert run.stalled_runs([spec]) == []
    assert worker.poll() is None  # its worker left alone


def test_a_wall_clock_jump_backward_does_not_hide_a_hung_run(tmp_path, monkeypatch, worker):
    """Planted bug that fails it: the same wall-clock difference, which goes negative when the
    clock is set back (the hung run's last update then lies in the future)."""
    clock, spec, run = _watch(tmp_path, monkeypatch, worker)
    _status(tmp_path, spec, updated=1.8e9, pid=worker.pid)
    clock.wall -= 86_400  # set back a day: the last update is "tomorrow"
    found = []
    for _ in range(4):
        clock.mono += 40
        found.append(run.stalled_runs([spec]))
    assert found == [[], [], [], [spec]]  # 120 s after it was first seen still: stalled
    assert worker.wait(10) == -9  # and its worker stopped


@pytest.mark.parametrize(
    "text, value",
    [
        ("123456789012345", 123456789012345),
        ("9007199254740993", None),
        ("2.5k", 2500),
        ("1e5", 100000),
        ("1.000000000000000000001k", None),
    ],
)
def test_sample_counts_are_read_exactly(text, value):
    """Planted bug that fails it: the count read through a float (9007199254740993 becomes ...992,
    a fraction below float precision becomes whole)."""
    if value is None:
        with pytest.raises(GridError):
            parse_count(text)
    else:
        assert parse_count(text) == value and isinstance(parse_count(text), int)


def test_a_huge_exponent_is_refused_at_once():
    with pytest.raises(GridError, match="too large"):
        parse_count("1e999999999")


@pytest.mark.parametrize(
    "reach, message",
    [
        ("halfcheetah=nan", "must be a finite number"),
        ("halfcheetah=inf", "must be a finite number"),
        ("cheetah=100", "unknown task 'cheetah'"),
    ],
)
def test_compare_reach_takes_a_known_task_and_a_finite_return(tmp_path, reach, message):
    r = CliRunner().invoke(main, ["compare", str(tmp_path), "--reach", reach, "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and message in r.output and r.output.count("\n") == 1, r.output


def test_an_explicit_budget_wins_over_the_figure_s_preset(tmp_path, monkeypatch):
    """Planted bug that fails it: `figure --preset tiny --budget 3k` planning the preset's 1,000."""
    from harness.running import figure_runs

    planned = []
    real = figure_runs.requests_for
    monkeypatch.setattr(figure_runs, "requests_for", lambda *a, **k: planned.append(real(*a, **k)) or planned[-1])
    r = CliRunner().invoke(
        main, ["figure", "demo", "--preset", "tiny", "--budget", "3k", "--envs", "point", "--dry-run", "--out", str(tmp_path)]
    )
    assert r.exit_code == 0, r.output
    (runs,) = planned
    assert {(s.budget, s.eval_every, s.eval_episodes) for s in runs.curve_runs} == {(3_000, 500, 2)}  # the preset's evaluation
    assert not (tmp_path / "demo").exists()  # a dry run writes nothing


@pytest.mark.heavy
def test_a_bad_mujoco_gl_is_one_line_from_the_command(tmp_path):
    """Planted bug that fails it: the command importing the tasks with MUJOCO_GL=bogus (MuJoCo's
    RuntimeError at import: a 20-line traceback before any handler runs)."""
    import os

    env = {**os.environ, "MUJOCO_GL": "bogus"}
    r = subprocess.run(
        [sys.executable, "-c", "from harness.entry import main; main()", "list"],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "MUJOCO_GL" in r.stderr, r.stderr
