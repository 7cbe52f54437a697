"""Weights & Biases beside the CSVs, offline: the scalars read back from the run's .wandb file."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest

import algos
from harness.record import results
from harness.running import executor
from harness.running.grid import build_grid

pytest.importorskip("wandb", reason="the wandb extra is not installed (pip install -e '.[wandb]')")
from wandb.proto import wandb_internal_pb2  # noqa: E402


def _records(path) -> list:
    """The records of a .wandb file: its 7-byte header, then 32 KiB blocks of chunks, each a CRC,
    a length, a type (full, first, middle, last) and the bytes of a protobuf Record."""
    data, block, pos, out, part = path.read_bytes(), 32768, 7, [], b""
    assert data[:4] == b":W&B"
    while pos + 7 <= len(data):
        left = block - pos % block
        _, length, kind = struct.unpack("<IHB", data[pos : pos + 7]) if left >= 7 else (0, 0, 0)
        if left < 7 or (length == 0 and kind == 0):  # the block's padding
            pos += left
            continue
        part += data[pos + 7 : pos + 7 + length]
        pos += 7 + length
        if kind in (1, 4):
            record = wandb_internal_pb2.Record()
            record.ParseFromString(part)
            out.append(record)
            part = b""
    return out


def _logged(run_dir) -> tuple[list, list[dict]]:
    (path,) = run_dir.glob("wandb/offline-run-*/run-*.wandb")
    records = _records(path)
    runs = [r.run for r in records if r.WhichOneof("record_type") == "run"]
    history = [
        {i.key or "/".join(i.nested_key): json.loads(i.value_json) for i in r.history.item}
        for r in records
        if r.WhichOneof("record_type") == "history"
    ]
    return runs, history


def test_a_run_with_wandb_logs_its_name_group_config_and_the_csvs_numbers(tmp_path, monkeypatch):
    """Catches: wandb=True not reaching the run from run_grid; the W&B run not named by the run's
    directory or not grouped by the grid's folder; its config without the run's spec; evaluations at
    other samples or with other values than eval.csv holds; diagnostics missing; a run without the
    option logging anything; W&B's files outside the run's directory."""
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.chdir(tmp_path)  # W&B's default is ./wandb: nothing may land here
    overrides = {"trpo": {k: [v] for k, v in algos.preset("trpo", "tiny").items()}}
    specs = build_grid(["trpo"], ["point"], [0, 1], 750, overrides, 250, 2, preset="tiny")
    out = tmp_path / "grid"
    executor.run_grid(specs[:1], out, backend="serial", wandb=True, echo=lambda _: None)
    executor.run_grid(specs[1:], out, backend="serial", echo=lambda _: None)
    run = out / specs[0].run_name
    (meta,), history = _logged(run)
    assert (meta.display_name, meta.run_group) == (specs[0].run_name, "grid")
    config = {u.key: json.loads(u.value_json) for u in meta.config.update}
    assert config["spec"]["algo"] == "trpo" and config["result_hash"] == specs[0].result_hash()
    evals = results.read_csv(run / results.EVAL_CSV)
    logged = [h for h in history if "eval/return_mean" in h]
    assert [h["samples"] for h in logged] == [int(r["steps"]) for r in evals] == [0, 250, 500, 750]
    for tag in ("return_mean", "return_std", "det_return_mean", "det_return_std"):
        np.testing.assert_allclose([h[f"eval/{tag}"] for h in logged], [float(r[tag]) for r in evals], rtol=1e-6)
    diagnostics = results.read_csv(run / results.DIAGNOSTICS_CSV)
    kl = [h for h in history if "diagnostics/kl" in h]
    assert [h["samples"] for h in kl] == [int(r["samples"]) for r in diagnostics]
    np.testing.assert_allclose([h["diagnostics/kl"] for h in kl], [float(r["kl"]) for r in diagnostics], rtol=1e-6)
    assert not (out / specs[1].run_name / "wandb").exists() and not (tmp_path / "wandb").exists()


def test_wandb_into_a_link_planted_in_a_run_is_refused(tmp_path, monkeypatch):
    """Catches: W&B's folder created through a link planted at `<run>/wandb`, writing elsewhere."""
    from harness.running.wandb_log import WandbLog

    monkeypatch.setenv("WANDB_MODE", "offline")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    run = tmp_path / "run"
    run.mkdir()
    (run / "wandb").symlink_to(elsewhere)
    with pytest.raises(results.UnsafeFile):
        WandbLog(run, "point/trpo/seed0", "grid", {}, "abc")
    assert not list(elsewhere.iterdir())
