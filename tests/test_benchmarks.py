"""The benchmark scripts still run against today's code (they are not timed here: a script that
broke with a refactor would otherwise be found only when its numbers are needed)."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

# heavy (`make test-fast` skips them): each test runs a benchmark script.
pytestmark = pytest.mark.heavy

BENCH = Path(__file__).resolve().parent.parent / "benchmarks"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, BENCH / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_bench_trpo_times_an_update_and_a_run():
    bench = _load("bench_trpo")
    assert len(bench.time_one_update("point", repeats=1)) == 1
    rate, update_share = bench.ours_steps_per_second("point", 4000)
    assert rate > 0 and 0 < update_share < 1


def test_bench_sac_builds_and_steps_each_of_ours():
    """Planted bug that fails it: the simultaneous builder timing the default update order."""
    bench = _load("bench_sac")
    from harness.tasks import get_task

    for name, order in (("sac", "critic-then-actor"), ("sac-simultaneous", "simultaneous")):
        step = bench.BUILDERS[name](get_task("point"), 100, 0)
        step(10)
        agent = step.__self__  # the timed step is the agent's learn: 100 warm-up + 200 untimed + 10
        assert agent.samples == 310 and agent.updates == 211 and agent.settings.update_order == order


def test_bench_slbo_prints_a_stage():
    r = subprocess.run(
        [sys.executable, str(BENCH / "bench_slbo.py"), "--task", "point", "--n-inner", "1"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    assert "seconds per stage" in r.stdout


def test_bench_imagine_checks_the_blocks_against_the_per_step_look():
    r = subprocess.run(
        [sys.executable, str(BENCH / "bench_imagine.py"), "--tasks", "hopper", "--repeats", "1"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr + r.stdout  # it exits non-zero when the batches differ
    assert r.stdout.splitlines()[1].startswith("hopper")


def test_bench_kernels_compares_both_paths():
    """Planted bug that fails it: the path switch not reaching the fitters (the script refuses two alike)."""
    r = subprocess.run(
        [sys.executable, str(BENCH / "bench_kernels.py"), "--task", "point", "--repeats", "1"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    assert "value fit" in r.stdout and "imagined batch" in r.stdout and "SAC step" in r.stdout
