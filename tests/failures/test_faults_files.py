"""On a shared results directory, a planted symbolic link never makes a run
write to the file it points to."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import tiny
from click.testing import CliRunner

from harness.cli import main

GRID = tiny.grid()
SECRET = "someone else's file\n"


def _victim(tmp_path: Path, name: str) -> Path:
    victim = tmp_path / f"victim-{name.strip('.')}"
    victim.write_text(SECRET)
    return victim


@pytest.mark.parametrize("name", [".lock", "run.log"])
def test_run_refuses_a_planted_link_and_leaves_its_target_alone(tmp_path, name):
    run_dir = tmp_path / "out/point/random/seed0"
    run_dir.mkdir(parents=True)
    victim = _victim(tmp_path, name)
    (run_dir / name).symlink_to(victim)
    r = CliRunner().invoke(main, [*GRID, "--out", str(tmp_path / "out")])
    assert victim.read_text() == SECRET
    # refused before anything is written: one line, exit 2, no status.json beside the link
    assert r.exit_code == 2 and "symbolic link" in r.output and r.output.count("\n") == 1, r.output
    assert sorted(p.name for p in run_dir.iterdir()) == [name]


def test_temp_files_of_atomic_writes_do_not_follow_planted_links(tmp_path, monkeypatch):
    """The old temp names were predictable (.status.json.<pid>.tmp, .checkpoint.pt.tmp, ...)."""
    from harness.record import results

    # A run refuses a directory holding a link; with that check off, the writers alone never follow one.
    monkeypatch.setattr(results, "unsafe_run_path", lambda out, run_name: None)
    run_dir = tmp_path / "out/point/random/seed0"
    run_dir.mkdir(parents=True)
    names = [
        f".status.json.{os.getpid()}.tmp",
        f".config.json.{os.getpid()}.tmp",
        ".checkpoint.pt.tmp",
        ".eval.csv.tmp",
        ".diagnostics.csv.tmp",
    ]
    victims = []
    for name in names:
        victims.append(_victim(tmp_path, name))
        (run_dir / name).symlink_to(victims[-1])
    r = CliRunner().invoke(main, [*GRID, "--out", str(tmp_path / "out")])
    assert [v.read_bytes() for v in victims] == [SECRET.encode()] * len(victims)
    assert r.exit_code == 0, r.output
    assert json.loads((run_dir / "status.json").read_text())["state"] == "finished"
    assert not (run_dir / "status.json").is_symlink()
    mask = os.umask(0)
    os.umask(mask)
    # Random temp names must not make results private: the files keep the mode open() would give.
    assert (run_dir / "status.json").stat().st_mode & 0o777 == 0o666 & ~mask
