"""The grid's progress report: a live line on a terminal, a line a minute in a log."""

from __future__ import annotations

from harness import results
from harness.executor import Progress
from harness.grid import RunSpec


def _specs(n: int) -> list[RunSpec]:
    return [RunSpec("trpo", "point", seed, 1000, (), 500, 2) for seed in range(n)]


def test_a_log_gets_a_line_a_minute_and_the_rate_leaves_out_resumed_samples(tmp_path):
    specs = _specs(2)
    (tmp_path / specs[0].run_name).mkdir(parents=True)
    results.write_status(tmp_path / specs[0].run_name, "interrupted", steps=600)  # resumed at 600
    lines: list[str] = []
    p = Progress(specs, tmp_path, lines.append, live=False)
    assert p.every == 60.0 and p.initial == 600
    p.tick(1)
    assert lines == []  # not a minute yet
    p.start -= 10.0  # ten seconds in, the first run has finished (400 new samples)
    p.record({"run": specs[0].run_name, "state": "finished", "last_return": -5.0, "wall_time": 10.0})
    p.tick(1, force=True)
    assert lines[0].startswith("finished point/trpo/seed0")
    assert lines[1].startswith("[1/2 done, 1 running, 0 failed] 40 samples/s"), lines  # 400 / 10 s, not 1000 / 10 s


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


def test_runs_finished_by_another_process_leave_the_rate_and_the_eta(tmp_path):
    specs = _specs(2)
    lines: list[str] = []
    p = Progress(specs, tmp_path, lines.append, live=False)
    p.start -= 10.0  # ten seconds in: the other process finished seed0 (1000 samples); seed1 made 200
    p.record({"run": specs[0].run_name, "state": "finished", "already": True})
    (tmp_path / specs[1].run_name).mkdir(parents=True)
    results.write_status(tmp_path / specs[1].run_name, "running", steps=200)
    p.tick(1, force=True)
    assert lines[0] == "finished point/trpo/seed0 (by another process)"
    # 200 / 10 s = 20 samples/s, not 1200 / 10 s; ETA = the 800 left of seed1 at 20/s = 40 s
    assert lines[1] == "[1/2 done, 1 running, 0 failed] 20 samples/s, ETA 0.7 min", lines
