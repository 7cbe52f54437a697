"""TensorBoard scalars beside the CSVs: read back from the event files, without a screenshot."""

from __future__ import annotations

import numpy as np
import pytest

import algos
from harness.record import results
from harness.running import executor
from harness.running.grid import build_grid

pytest.importorskip("tensorboard", reason="the tensorboard extra is not installed (pip install -e '.[tensorboard]')")
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator  # noqa: E402


def _scalars(run_dir) -> dict[str, list[tuple[int, float]]]:
    acc = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def test_a_run_with_tensorboard_writes_its_evaluations_and_diagnostics_as_scalars(tmp_path):
    """Catches: tensorboard=True not reaching the run from run_grid; scalars at other steps or with
    other values than eval.csv and diagnostics.csv hold; a run without the option writing any."""
    overrides = {"trpo": {k: [v] for k, v in algos.preset("trpo", "tiny").items()}}
    specs = build_grid(["trpo"], ["point"], [0, 1], 750, overrides, 250, 2, preset="tiny")
    executor.run_grid(specs[:1], tmp_path, backend="serial", tensorboard=True, echo=lambda _: None)
    executor.run_grid(specs[1:], tmp_path, backend="serial", echo=lambda _: None)
    run = tmp_path / specs[0].run_name
    scalars = _scalars(run)
    evals = results.read_csv(run / results.EVAL_CSV)
    for tag in ("return_mean", "return_std", "det_return_mean", "det_return_std"):
        got = scalars[f"eval/{tag}"]
        assert [s for s, _ in got] == [int(r["steps"]) for r in evals] == [0, 250, 500, 750]
        np.testing.assert_allclose([v for _, v in got], [float(r[tag]) for r in evals], rtol=1e-6)
    diagnostics = results.read_csv(run / results.DIAGNOSTICS_CSV)
    kl = scalars["diagnostics/kl"]
    assert [s for s, _ in kl] == [int(r["samples"]) for r in diagnostics]
    np.testing.assert_allclose([v for _, v in kl], [float(r["kl"]) for r in diagnostics], rtol=1e-6)
    assert not list((tmp_path / specs[1].run_name).glob("events.out.tfevents.*"))


def test_scalars_are_on_disk_as_they_are_written(tmp_path):
    """Catches: evaluation scalars left in the writer's queue (flushed every 2 minutes or at close), so that
    `tensorboard --logdir` would not show a run as it learns."""
    from harness.running.tensorboard import ScalarLog

    log = ScalarLog(tmp_path)
    log.evaluation(1000, np.array([1.0, 3.0]), np.array([5.0]))
    scalars = _scalars(tmp_path)  # before anything else is written, and before close
    assert scalars["eval/return_mean"] == [(1000, 2.0)] and scalars["eval/det_return_mean"] == [(1000, 5.0)]
    log.diagnostics([{"samples": 1000, "kl": 0.01, "stage": 2, "name": "x", "episode_return": float("nan")}])
    scalars = _scalars(tmp_path)
    assert scalars["diagnostics/kl"] == [(1000, pytest.approx(0.01))] and "diagnostics/episode_return" not in scalars
    log.close()
