"""The harness's interface checks (`algos.conformance`) on every registered algorithm, the
plugins included (the test-only failing ones aside)."""

from __future__ import annotations

import pytest

import algos
from algos import conformance
from harness import tasks

ALGORITHMS = [n for n in algos.names() if algos.REGISTRY[n][0] != "plugin_algos"]


# The checks build each algorithm with its "tiny" preset, in which the SLBO family keeps its shape
# at the same total work: slbo 2 x (5 model, 2 policy steps), mb-trpo 1 x (10, 4).
SHAPES = {"slbo": (2, 5, 2, "l2"), "slbo-mse": (2, 5, 2, "squared"), "mb-trpo": (1, 10, 4, "l2")}


@pytest.mark.parametrize("check", list(conformance.CHECKS))
@pytest.mark.parametrize("name", ALGORITHMS)
@pytest.mark.heavy
def test_algorithm_conforms(name, check):
    conformance.CHECKS[check](name, tasks.get_task("point"), conformance.default_budget(name))


def test_each_variant_is_checked_as_itself():
    """The SLBO family's checks run three different algorithms, not one three times. Planted bug
    that fails it: the preset's SLBO entry overwriting what makes mb-trpo (n_inner 1 for all)."""
    built = {}
    for name in SHAPES:
        settings = conformance._build(name, tasks.get_task("point"), 0, conformance.default_budget(name)).settings
        built[name] = (settings.n_inner, settings.n_model, settings.n_policy, settings.model_loss)
    assert built == SHAPES


def test_a_broken_algorithm_is_reported(monkeypatch):
    # An algorithm whose learn() overshoots its budget is caught, with what was wrong.
    cls, _ = algos.get("random")
    monkeypatch.setattr(cls, "learn", lambda self, n: setattr(self, "samples", self.samples + n + 1))
    results = dict(conformance.run_checks("random", tasks.get_task("point")))
    assert "samples =" in results["learn takes exactly n samples"]


@pytest.mark.heavy
def test_harness_check_passes_the_example_plugin_and_fails_a_broken_one(harness_cli):
    # conftest's HARNESS_PLUGINS has examples/reinforce.py (passes) and `failing` (raises after 500 samples)
    r = harness_cli("check", "reinforce")
    assert r.returncode == 0 and "reinforce on point: 6 of 6 checks passed" in r.stdout, r.stdout + r.stderr
    r = harness_cli("check", "failing", "--budget", "1000")
    assert r.returncode == 1 and "FAIL learn takes exactly n samples: raised RuntimeError: injected failure" in r.stdout
    r = harness_cli("check", "nope")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "unknown algorithm 'nope'; valid:" in r.stderr


@pytest.mark.heavy
def test_harness_check_fails_an_algorithm_that_hangs_with_a_line_and_ends(harness_cli):
    """Each check runs in its own process with a time limit. Planted bug that fails it: the checks
    run in the command's process (a hang never ends: the subprocess times out)."""
    r = harness_cli("check", "hanging", "--timeout", "3s", timeout=240)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "FAIL learn takes exactly n samples: no answer after 3s (the algorithm hangs?); its process was killed" in r.stdout
    assert "hanging on point: 0 of 6 checks passed" in r.stdout, r.stdout


@pytest.mark.heavy
@pytest.mark.parametrize(
    "algo, said",
    [
        ("exiting", "raised SystemExit: 4"),
        ("dying", "its process exited with code 3 before the check ended (sys.exit or os._exit in the algorithm?)"),
    ],
)
def test_a_check_whose_algorithm_exits_fails_with_a_line(algo, said):
    """Planted bugs that fail it: the check run in this process (sys.exit or os._exit ends it in
    silence with the algorithm's code); the child's end without a word read as a hang."""
    from harness.running import checks

    assert checks._in_own_process("learn takes exactly n samples", algo, "point", 600, 60.0) == said
