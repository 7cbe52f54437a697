"""Presets: one source of named settings for the CLI, the tests and the demo."""

from __future__ import annotations

import json

import pytest

import algos
from harness.record import figures


@pytest.mark.heavy
def test_tiny_preset_runs_a_grid_in_seconds(tmp_path, harness_cli):
    r = harness_cli(
        "run",
        "--algos",
        "slbo,trpo",
        "--envs",
        "point",
        "--steps",
        "1000",
        "--eval-every",
        "500",
        "--eval-episodes",
        "2",
        "--workers",
        "1",
        "--preset",
        "tiny",
        "--set",
        "trpo.max_kl=0.02",
        "--out",
        str(tmp_path),
    )
    assert r.returncode == 0, r.stderr
    statuses = [json.loads(p.read_text()) for p in tmp_path.glob("point/*/seed0/status.json")]
    assert sorted(s["state"] for s in statuses) == ["finished", "finished"]
    configs = {p.parent.parent.name: json.loads(p.read_text()) for p in tmp_path.glob("point/*/seed0/config.json")}
    trpo = next(c for name, c in configs.items() if name.startswith("trpo"))
    assert json.dumps(trpo).count('"samples_per_update": 250') and json.dumps(trpo).count('"max_kl": 0.02')


@pytest.mark.heavy
def test_unknown_preset_is_one_line(tmp_path, harness_cli):
    r = harness_cli("run", "--algos", "trpo", "--envs", "point", "--preset", "huge", "--out", str(tmp_path))
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "valid: tiny, demo" in r.stderr


def test_the_demo_figure_uses_the_demo_preset():
    curves = {c.algo: dict(c.overrides) for c in figures.FIGURES["demo"].curves}
    for algo in ("slbo", "sac"):
        assert curves[algo] == {k: tuple(v) if isinstance(v, list) else v for k, v in algos.preset(algo, "demo").items()}


@pytest.mark.heavy
def test_run_names_show_the_preset_and_what_the_user_set(tmp_path, harness_cli):
    r = harness_cli(
        "run",
        "--algos",
        "slbo,trpo",
        "--envs",
        "point",
        "--steps",
        "1000",
        "--eval-every",
        "500",
        "--eval-episodes",
        "2",
        "--workers",
        "1",
        "--preset",
        "tiny",
        "--set",
        "trpo.max_kl=0.02,0.05",
        "--out",
        str(tmp_path),
        "--dry-run",
    )
    assert r.returncode == 0, r.stderr
    # the preset's own values live in config.json, not in the name
    assert {p.split("/")[-2] for p in r.stdout.split() if str(tmp_path) in p} == {
        "slbo@tiny",
        "trpo@tiny,max_kl=0.02",
        "trpo@tiny,max_kl=0.05",
    }
    # a preset with nothing for an algorithm leaves its name alone (the same run as without it)
    r = harness_cli(
        "run", "--algos", "random", "--envs", "point", "--steps", "10k", "--preset", "tiny", "--out", str(tmp_path), "--dry-run"
    )
    assert r.returncode == 0 and f"{tmp_path}/point/random/seed0" in r.stdout, r.stdout


def test_figure_labels_match_the_run_labels():
    """Planted bug: a curve labelled by every override while its runs are named by the preset."""
    slbo = next(c for c in figures.FIGURES["demo"].curves if c.algo == "slbo")
    assert figures.data_label(slbo) == "slbo@demo"
    trpo = next(c for c in figures.FIGURES["demo"].curves if c.algo == "trpo")
    assert figures.data_label(trpo) == "trpo"
