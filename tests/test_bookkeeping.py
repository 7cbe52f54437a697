"""Bookkeeping beyond the file that is checked: a resume checked on every file a run writes
(eval.csv, diagnostics.csv, run.log, status.json, agent.pt, TensorBoard's scalars), and the
reuse and trust decisions on every branch (a finished run, one of another hash, one without its
checksum, one whose eval.csv changed, one whose status is damaged, with and without a checkpoint).

Each test names the bugs that were planted (one at a time, by hand, then put back) and made it fail."""

from __future__ import annotations

import hashlib
import json
import re

import pytest
import tiny
import torch
from test_analysis import write_run
from test_faults_data import GRID, RUN, _cli, _interrupted_run, _rows

from harness.record import results
from harness.running import plan, runner
from harness.running.grid import build_grid
from harness.running.plan import decide

TB = pytest.importorskip("tensorboard.backend.event_processing.event_accumulator", reason="the tensorboard extra")

# tiny TRPO on the toy point: an update every 250 samples, so diagnostics rows come between evaluations
TRPO_GRID = tiny.grid("trpo", "--preset", "tiny", "--tensorboard", every=250)


def _timeless(rows: list[dict[str, str]]) -> list[dict[str, str]]:
    return [{k: v for k, v in r.items() if "seconds" not in k and k != "wall_time"} for r in rows]


def _scalars(run_dir) -> dict[str, list[tuple[int, float]]]:
    acc = TB.EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"] if "seconds" not in tag}


def _log_evaluations(text: str) -> list[str]:
    """The evaluation lines of run.log without their clock."""
    return [re.sub(r"\)\s+[\d.]+s$", ")", line) for line in text.splitlines() if " samples  return " in line]


def test_a_resumed_run_leaves_every_file_as_the_uninterrupted_run_does(tmp_path, monkeypatch):
    """tiny TRPO stopped (as by Ctrl-C) in its evaluation at 750 samples, after the update at 750
    wrote its diagnostics row and past the checkpoint at 500, then run again: eval.csv,
    diagnostics.csv, TensorBoard's scalars, agent.pt and the finished status are the uninterrupted
    run's, and run.log keeps the first attempt and says where the second resumed. Planted bugs
    that fail it: diagnostics.csv not restored to its checkpoint (750's row twice); the scalars
    written again without purging the redone steps; run.log opened for writing (the first attempt
    lost); the acting RNG not restored (agent.pt and the sampled evaluations differ). It found a
    real bug: the resumed run hid the checkpoint's own step (500) from TensorBoard, which it does
    not redo (purge_step was the checkpoint's step, not the one after it)."""
    ref = tmp_path / "ref"
    assert _cli(*TRPO_GRID, "--out", str(ref)).exit_code == 0
    out = tmp_path / "out"
    calls = {"n": 0}
    real = runner.evaluate

    def evaluate(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 7:  # the 4th evaluation (each is sampled, then mean actions)
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(runner, "evaluate", evaluate)
    assert _cli(*TRPO_GRID, "--out", str(out)).exit_code == 130
    monkeypatch.setattr(runner, "evaluate", real)
    (run_dir,) = out.glob("point/trpo*/seed0")
    (ref_dir,) = ref.glob("point/trpo*/seed0")
    assert [r["samples"] for r in results.read_csv(run_dir / results.DIAGNOSTICS_CSV)] == ["250", "500", "750"]
    first_attempt = (run_dir / results.LOG).read_text()
    assert _cli(*TRPO_GRID, "--out", str(out)).exit_code == 0

    for name in (results.EVAL_CSV, results.DIAGNOSTICS_CSV):
        assert _timeless(results.read_csv(run_dir / name)) == _timeless(results.read_csv(ref_dir / name)), name
    assert _scalars(run_dir) == _scalars(ref_dir)
    agent, ref_agent = (torch.load(d / "agent.pt", weights_only=True)["state"] for d in (run_dir, ref_dir))
    assert repr(agent) == repr(ref_agent)
    status, ref_status = (json.loads((d / results.STATUS).read_text()) for d in (run_dir, ref_dir))
    rows, digest = results.file_digest(run_dir / results.EVAL_CSV)
    assert status["state"] == "finished" and status["steps"] == ref_status["steps"] == 1000
    assert (status["eval_rows"], status["eval_sha256"]) == (rows, digest) == (5, status["eval_sha256"])
    assert status["last_return"] == ref_status["last_return"]
    kept = (torch.load(d / results.CHECKPOINT, weights_only=True) for d in (run_dir, ref_dir))  # to grow from
    assert repr(next(kept)["algo"]) == repr(next(kept)["algo"])
    log = (run_dir / results.LOG).read_text()
    assert log.startswith(first_attempt) and "resumed from its checkpoint at 500 samples" in log[len(first_attempt) :]
    after = _log_evaluations(log[len(first_attempt) :])
    assert after == _log_evaluations((ref_dir / results.LOG).read_text())[-2:]  # 750 and 1000, once each


# --- reuse: which finished runs a figure takes from --from ----------------------------------------
def _finished(root, seed: int = 0):
    write_run(root, "swimmer", "trpo", seed, [0, 5000], [0, 40 + seed])
    return root / f"swimmer/trpo/seed{seed}"


def _status(run_dir) -> dict:
    return json.loads((run_dir / results.STATUS).read_text())


def _set_status(run_dir, **fields) -> None:
    data = {k: v for k, v in {**_status(run_dir), **fields}.items() if v is not None}
    (run_dir / results.STATUS).write_text(json.dumps(data))


@pytest.mark.parametrize(
    "damage",
    [
        "none",
        "no checksum",
        "eval.csv changed",
        "status damaged",
        "interrupted",
        "status of another hash",
        "config of an older hash format",
        "replaced",
    ],
)
def test_a_figure_reuses_only_finished_intact_runs_of_today_s_hash(tmp_path, damage):
    """`plan.Reusable.below` (what `harness figure --from` reuses) on every branch: an intact
    finished run is reused (by its hash); none of the others is. Planted bugs that fail it: the
    checksum not checked (a run without one, or whose eval.csv changed, reused); the status's hash
    not compared with config.json's; a run replaced with --force (`seed0.replaced-...`) reused."""
    keep = _finished(tmp_path / "keep", seed=1)  # an intact run beside the one damaged
    run_dir = _finished(tmp_path / "runs")
    if damage == "no checksum":
        _set_status(run_dir, eval_sha256=None)
    elif damage == "eval.csv changed":
        (run_dir / results.EVAL_CSV).write_bytes((run_dir / results.EVAL_CSV).read_bytes().replace(b",41", b",44"))
    elif damage == "status damaged":
        (run_dir / results.STATUS).write_bytes(b'{"state": "finished", ')
    elif damage == "interrupted":
        _set_status(run_dir, state="interrupted")
    elif damage == "status of another hash":
        _set_status(run_dir, hash="0" * 16)
    elif damage == "config of an older hash format":
        config = json.loads((run_dir / results.CONFIG).read_text())
        (run_dir / results.CONFIG).write_text(json.dumps({**config, "hash": "1" * 16}))
        _set_status(run_dir, hash="1" * 16)
    elif damage == "replaced":
        run_dir = run_dir.rename(run_dir.with_name("seed0.replaced-20250101-000000"))
    found = plan.Reusable.below([tmp_path / "runs", tmp_path / "keep"]).by_hash
    config_hash = json.loads((run_dir / results.CONFIG).read_text())["hash"]
    assert found.get(json.loads((keep / results.CONFIG).read_text())["hash"]) == keep
    assert (found.get(config_hash) == run_dir) == (damage == "none"), found


def test_eval_problem_on_every_branch(tmp_path):
    """Why a finished run's eval.csv is not trusted, or None: not finished (nothing to vouch
    for), no checksum, unreadable, changed, intact. Planted bugs that fail it: a run without a
    checksum trusted; a missing eval.csv read as intact."""
    run_dir = _finished(tmp_path)
    status = _status(run_dir)
    assert results.eval_problem(run_dir, status) is None
    assert results.eval_problem(run_dir, {**status, "state": "running"}) is None
    assert results.eval_problem(run_dir, None) is None
    no_sum = {k: v for k, v in status.items() if k != "eval_sha256"}
    assert "records no checksum" in results.eval_problem(run_dir, no_sum)
    (run_dir / results.EVAL_CSV).write_bytes((run_dir / results.EVAL_CSV).read_bytes() + b"\n")
    assert "changed since the run finished" in results.eval_problem(run_dir, status)
    (run_dir / results.EVAL_CSV).unlink()
    assert "unreadable" in results.eval_problem(run_dir, status)


# --- trust: what `execute_run` does with what it finds in a run's directory -----------------------
SPEC = build_grid(["random"], ["point"], [0], 1000, {}, 500, 2)[0]
FILES = (results.STATUS, results.CONFIG, results.CHECKPOINT, results.EVAL_CSV, results.DIAGNOSTICS_CSV, results.LOG)


def _digests(run_dir) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(run_dir.iterdir()) if p.is_file()}


def test_a_finished_run_of_this_hash_is_left_as_it_is(tmp_path):
    """Planted bug that fails it: a finished run run again when its hash is not compared (every
    file but the lock rewritten or appended to)."""
    assert runner.execute_run(decide(SPEC, tmp_path).to_dict(), in_worker=False)["state"] == "finished"
    run_dir = tmp_path / SPEC.run_name
    before = _digests(run_dir)
    summary = runner.execute_run(decide(SPEC, tmp_path).to_dict(), in_worker=False)
    assert summary["state"] == "finished" and summary.get("already")
    assert _digests(run_dir) == before


@pytest.mark.parametrize("state", ["finished", "interrupted"])
def test_a_run_of_another_hash_keeps_every_file_it_wrote(tmp_path, state):
    """A run of other settings (another budget: another hash, the same directory), finished or
    not, found where this run goes: every file it wrote (status, config, checkpoint, eval.csv,
    diagnostics.csv, run.log) is kept byte for byte, and this run starts over. An unfinished one
    is kept beside it under names tagged with its hash (the plan: set aside); a finished one,
    which the plan hands to a worker only with --force (a conflict), is kept whole as the
    directory `seed0.replaced-<time>`. Planted bugs that fail it: run.log or diagnostics.csv not
    kept aside (the new run appends to the old log, or rewrites the old diagnostics)."""
    (other,) = build_grid(["random"], ["point"], [0], 1500, {}, 500, 2)
    assert runner.execute_run(decide(other, tmp_path).to_dict(), in_worker=False)["state"] == "finished"
    run_dir = tmp_path / SPEC.run_name
    (run_dir / results.CHECKPOINT).write_bytes(b"its checkpoint")
    _set_status(run_dir, state=state)
    before = _digests(run_dir)
    entry = decide(SPEC, tmp_path)
    assert entry.action is (plan.Action.CONFLICT if state == "finished" else plan.Action.SET_ASIDE)
    assert runner.execute_run(entry.to_dict(), in_worker=False)["state"] == "finished"
    if state == "finished":
        (replaced,) = run_dir.parent.glob("seed0.replaced-*")
        kept = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in replaced.iterdir() if p.name in FILES}
    else:
        tag = f"hash-{other.result_hash()}"
        kept = {
            re.sub(rf"\.{tag}-.*", "", p.name): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in run_dir.iterdir()
            if tag in p.name
        }
    assert kept == {name: before[name] for name in FILES if name in before}
    assert set(kept) >= {results.STATUS, results.CONFIG, results.CHECKPOINT, results.EVAL_CSV, results.LOG}
    assert _status(run_dir)["hash"] == SPEC.result_hash() and _status(run_dir)["steps"] == 1000


@pytest.mark.parametrize("checkpoint", [True, False])
def test_a_damaged_status_sets_aside_only_what_no_checkpoint_vouches_for(tmp_path, monkeypatch, checkpoint):
    """A run stopped at 1000 of 2000 samples whose status.json is then damaged. With its
    checkpoint: the run resumes from it, eval.csv and diagnostics.csv stay (the checkpoint holds
    their rows) and end as the uninterrupted run's. Without: status.json, eval.csv and
    diagnostics.csv are kept under other names, the old rows intact, and the run starts over.
    Planted bugs that fail it: the CSVs set aside whatever the checkpoint; the CSVs never set aside
    (the restarted run truncates the old rows away)."""
    reference = tmp_path / "ref"
    assert _cli(*GRID, "--out", str(reference)).exit_code == 0
    run_dir = _interrupted_run(tmp_path / "out", monkeypatch)
    old_eval = (run_dir / results.EVAL_CSV).read_bytes()
    (run_dir / results.STATUS).write_bytes(b"\x00\xff not json")
    if not checkpoint:
        (run_dir / results.CHECKPOINT).unlink()
    r = _cli(*GRID, "--out", str(tmp_path / "out"))
    assert r.exit_code == 0, r.output
    aside = sorted(re.sub(r"\.bad-.*", "", p.name) for p in run_dir.glob("*.bad-*"))
    if checkpoint:
        assert aside == [results.STATUS]
        assert "resumed from its checkpoint at 1000 samples" in (run_dir / results.LOG).read_text()
    else:
        assert aside == sorted([results.STATUS, results.EVAL_CSV, results.DIAGNOSTICS_CSV])
        (kept,) = run_dir.glob("eval.csv.bad-*")
        assert kept.read_bytes() == old_eval
    assert _rows(run_dir) == _rows(reference / RUN)
    assert _status(run_dir)["state"] == "finished"
