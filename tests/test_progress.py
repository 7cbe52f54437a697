"""The grid's progress report: a live line on a terminal, a line a minute in a log.

The report reads the clock through `harness.running.progress.time`; the tests replace it with a clock they
move by hand, so what they check does not depend on how fast a loaded machine runs them."""

from __future__ import annotations

import types

import pytest

from harness.record import results
from harness.record.identity import RunSpec
from harness.running import progress
from harness.running.progress import Progress


def _specs(n: int) -> list[RunSpec]:
    return [RunSpec("trpo", "point", seed, 1000, (), 500, 2) for seed in range(n)]


@pytest.fixture
def clock(monkeypatch):
    """now[0] is the time the progress report reads."""
    now = [1000.0]
    monkeypatch.setattr(progress, "time", types.SimpleNamespace(time=lambda: now[0], monotonic=lambda: now[0]))
    return now


def test_a_log_gets_a_line_a_minute_and_the_rate_leaves_out_resumed_samples(tmp_path, clock):
    """Planted bugs that fail it: a line at every tick; the resumed run's 600 samples counted in
    the rate (100 samples/s)."""
    specs = _specs(2)
    (tmp_path / specs[0].run_name).mkdir(parents=True)
    results.write_status(tmp_path / specs[0].run_name, "interrupted", steps=600)  # resumed at 600
    lines: list[str] = []
    p = Progress(specs, tmp_path, lines.append, live=False)
    assert p.every == 60.0 and p.initial == 600
    clock[0] += 10.0  # ten seconds in, the first run has finished (400 new samples)
    p.record({"run": specs[0].run_name, "state": "finished", "last_return": -5.0, "wall_time": 10.0})
    p.tick(1)
    assert lines == ["finished point/trpo/seed0: return -5.0 in 10s"]  # no progress line: not a minute yet
    clock[0] += 49.9
    p.tick(1)
    assert len(lines) == 1
    clock[0] += 0.1  # a minute since the start
    p.tick(1)
    assert lines[1] == "[1/2 done, 1 running, 0 failed] 7 samples/s, ETA 2.5 min", lines  # 400 / 60 s; 1000 left
    p.tick(1, force=True)
    assert len(lines) == 3
    clock[0] += 30.0
    p.tick(1)
    assert len(lines) == 3  # half a minute after the last line: none


def test_the_rate_at_ten_seconds_and_the_eta(tmp_path, clock):
    specs = _specs(2)
    (tmp_path / specs[0].run_name).mkdir(parents=True)
    results.write_status(tmp_path / specs[0].run_name, "interrupted", steps=600)
    lines: list[str] = []
    p = Progress(specs, tmp_path, lines.append, live=False)
    clock[0] += 10.0
    p.record({"run": specs[0].run_name, "state": "finished", "last_return": -5.0, "wall_time": 10.0})
    (tmp_path / specs[1].run_name).mkdir(parents=True)
    results.write_status(tmp_path / specs[1].run_name, "running", steps=200)
    p.tick(1, force=True)
    # 400 + 200 new samples in 10 s; seed1's 800 left at 60/s = 13 s
    assert lines[1] == "[1/2 done, 1 running, 0 failed] 60 samples/s, ETA 0.2 min", lines


def test_a_terminal_gets_one_live_line_with_messages_above_it(tmp_path, capsys):
    specs = _specs(3)
    lines: list[str] = []
    p = Progress(specs, tmp_path, lines.append, live=True)
    assert p.every == 1.0
    p.record({"run": specs[0].run_name, "state": "finished", "last_return": -5.0, "wall_time": 1.0})
    p.tick(2, force=True)
    p.close()
    assert lines == ["finished point/trpo/seed0: return -5.0 in 1s"]  # the messages still reach echo
    bar = capsys.readouterr().err
    assert "1/3 done, 2 running, 0 failed" in bar and "1.00k/3.00k" in bar, bar


def test_a_terminal_gets_a_line_per_running_run_and_a_log_does_not(tmp_path, capsys):
    """Each run this grid is running has its own line beneath the grid's: its samples of its budget
    and its last evaluation; a run begun by an earlier grid (its `started` unchanged) has none, and
    a finished run's line goes. Planted bugs that fail it: no per-run line; the line of a run this
    grid has not begun; the line left after its run finished; per-run lines in a log file."""
    specs = _specs(3)
    for spec in specs:
        (tmp_path / spec.run_name).mkdir(parents=True)
    results.write_status(tmp_path / specs[2].run_name, "running", steps=100, started=1.0)  # an older grid's
    p = Progress(specs, tmp_path, [].append, live=True)
    results.write_status(tmp_path / specs[0].run_name, "running", steps=500, started=2.0, last_return=-12.5)
    results.write_status(tmp_path / specs[1].run_name, "running", steps=250, started=2.0)
    p.tick(2, force=True)
    assert set(p.run_bars) == {specs[0].run_name, specs[1].run_name}
    err = capsys.readouterr().err
    assert "point/trpo/seed0: 500 of 1,000 samples (50%), return -12.5 at its last evaluation" in err, err
    assert "point/trpo/seed1: 250 of 1,000 samples (25%)" in err and "seed2: 100" not in err
    p.record({"run": specs[0].run_name, "state": "finished", "last_return": -5.0, "wall_time": 1.0})
    assert set(p.run_bars) == {specs[1].run_name}
    p.close()
    logged: list[str] = []
    log = Progress(specs, tmp_path, logged.append, live=False)
    log.tick(2, force=True)
    assert not log.run_bars and len(logged) == 1 and "seed1" not in logged[0]


def test_runs_finished_by_another_process_leave_the_rate_and_the_eta(tmp_path, clock):
    """Planted bug that fails it: the other process's 1000 samples counted as this grid's."""
    specs = _specs(2)
    lines: list[str] = []
    p = Progress(specs, tmp_path, lines.append, live=False)
    clock[0] += 10.0  # ten seconds in: the other process finished seed0 (1000 samples); seed1 made 200
    p.record({"run": specs[0].run_name, "state": "finished", "already": True})
    (tmp_path / specs[1].run_name).mkdir(parents=True)
    results.write_status(tmp_path / specs[1].run_name, "running", steps=200)
    p.tick(1, force=True)
    assert lines[0] == "finished point/trpo/seed0 (by another process)"
    # 200 / 10 s = 20 samples/s, not 1200 / 10 s; ETA = the 800 left of seed1 at 20/s = 40 s
    assert lines[1] == "[1/2 done, 1 running, 0 failed] 20 samples/s, ETA 0.7 min", lines


def test_the_eta_is_the_estimate_s_until_the_speed_is_measured_and_a_far_slower_grid_says_so(tmp_path, clock):
    """One ETA that agrees with itself: for the first two minutes the line says the estimate's ETA
    (a grid's first seconds are imports and evaluations, not its pace), then the measured one; a
    grid running at under half its estimate's speed says so, once. Planted bugs that fail it: the
    measured ETA from the first line (160 min against an estimate of 12); the note said at every tick."""
    specs = _specs(1)
    (tmp_path / specs[0].run_name).mkdir(parents=True)
    lines: list[str] = []
    p = Progress(specs, tmp_path, lines.append, live=False, expected=720.0)
    clock[0] += 60.0
    results.write_status(tmp_path / specs[0].run_name, "running", steps=10)  # a slow start
    p.tick(1)
    assert lines[-1].endswith("ETA 11.0 min (the estimate's; measured after 120 s)"), lines
    for minute in range(2, 12):
        clock[0] += 60.0
        results.write_status(tmp_path / specs[0].run_name, "running", steps=10 + 20 * minute)  # 1/3 of the pace
        p.tick(1)
    assert "min (the estimate's" not in lines[-1] and "ETA" in lines[-1], lines
    slow = [line for line in lines if "slower than its estimate" in line]
    assert len(slow) == 1 and "(0.20 h)" in slow[0], lines
