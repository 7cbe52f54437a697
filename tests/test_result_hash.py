"""The result hash: only settings that differ from their defaults, plus the settings schema."""

from __future__ import annotations

import dataclasses
import json

import algos
from algos.base import field
from harness.record import results
from harness.record.identity import SETTINGS_SCHEMA, RunSpec
from harness.running.plan import Plan


def _spec(**overrides) -> RunSpec:
    return RunSpec("trpo", "point", 0, 4000, tuple(sorted(overrides.items())), 1000, 2)


def test_a_new_setting_with_a_default_keeps_the_hash(monkeypatch):
    before = _spec().result_hash(), _spec(max_kl=0.02).result_hash()
    cls, _ = algos.get("trpo")

    @dataclasses.dataclass
    class WithNewField(cls.Settings):  # a contributor adds a setting whose default keeps the old behaviour
        new_knob: int = field(3, "a new setting")

    monkeypatch.setattr(cls, "Settings", WithNewField)
    assert (_spec().result_hash(), _spec(max_kl=0.02).result_hash()) == before
    assert _spec(new_knob=4).result_hash() != before[0]  # ... and setting it changes the result's identity
    assert before[0] != before[1]


def test_the_key_holds_only_non_default_settings_and_the_schema():
    key = _spec(max_kl=0.02).result_key()
    assert key["schema"] == SETTINGS_SCHEMA
    assert key["settings"] == {"max_kl": 0.02, "total_samples": 4000}  # total_samples follows the budget


def test_a_run_made_before_the_schema_is_reported_as_conflicting(tmp_path):
    # A finished run hashed the old way (every setting, no schema) is never taken for a current one.
    spec = _spec()
    cls, settings = spec.settings()
    old_key = {**spec.result_key(), "settings": dataclasses.asdict(settings)}
    del old_key["schema"]
    import hashlib

    old_hash = hashlib.sha256(json.dumps(old_key, sort_keys=True, default=str).encode()).hexdigest()[:16]
    run_dir = tmp_path / spec.run_name
    run_dir.mkdir(parents=True)
    results.write_status(run_dir, state="finished", hash=old_hash, steps=4000)
    grid = Plan.of([spec], tmp_path)
    assert not grid.finished and [e.spec for e in grid.conflicts] == [spec]


def test_a_changed_task_changes_only_its_own_runs_hashes(monkeypatch):
    from harness import tasks

    point, swimmer = _spec().result_hash(), RunSpec("trpo", "swimmer", 0, 4000, (), 1000, 2).result_hash()
    monkeypatch.setitem(tasks._TASKS, "point", dataclasses.replace(tasks.get_task("point"), version=2))
    assert _spec().result_hash() != point  # point's runs are now of another task
    assert RunSpec("trpo", "swimmer", 0, 4000, (), 1000, 2).result_hash() == swimmer
    assert "task_version" not in RunSpec("trpo", "swimmer", 0, 4000, (), 1000, 2).result_key()
