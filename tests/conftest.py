import os
import subprocess
import sys
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent
# The failure modes in one place: damaged files, hostile input, killed processes, clocks, resumes.
FAILURES = TESTS / "failures"
EXAMPLES = TESTS.parent / "examples"
# Plugin algorithms that fail on purpose, and the README's example task plugin (so every
# registry-wide task test checks a plugin task too); set before `algos` is imported, inherited by workers.
os.environ["HARNESS_PLUGINS"] = "plugin_algos,pendulum_task,reinforce"
os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, [str(TESTS), str(FAILURES), str(EXAMPLES), os.environ.get("PYTHONPATH")]))
sys.path[:0] = [str(TESTS), str(FAILURES), str(EXAMPLES)]

import torch  # noqa: E402

torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def _own_working_directory(tmp_path_factory, monkeypatch):
    """Every test runs in an empty working directory of its own: a command's default output
    (`harness compare` and `collect` write to the current directory) never lands in the checkout."""
    monkeypatch.chdir(tmp_path_factory.mktemp("cwd"))


@pytest.fixture
def harness_cli():
    """Run the real `harness` command in a subprocess; returns CompletedProcess."""

    def run(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "harness.cli", *args], capture_output=True, text=True, timeout=timeout)

    return run
