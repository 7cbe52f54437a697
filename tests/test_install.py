"""The package installs into a fresh environment beside stable-baselines3, changing none of its versions.

What this proves is resolution: pip, in a new virtual environment, finds one set of releases that
satisfies pyproject's ranges and stable-baselines3's together, and that set gives every package
stable-baselines3 brings the very version it gets alone, so `pip install -e .` fits into an
environment made for stable-baselines3 without moving anything in it. It is a dry run (`pip
install --dry-run --report`): pip reads the releases' metadata, not their wheels, so the check
takes seconds where a real install would download and unpack torch again. That the code works
with the releases resolved is the rest of the suite's job, on the exact set of
requirements/constraints.txt.
"""

from __future__ import annotations

import json
import re
import subprocess
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _resolve(pip: Path, report: Path, *requirements: str) -> dict[str, str]:
    """What `pip install REQUIREMENTS` would install into pip's environment: {name: version}."""
    proc = subprocess.run(
        [str(pip), "install", "--dry-run", "--quiet", "--report", str(report), *requirements],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, f"pip install --dry-run {' '.join(requirements)}:\n{proc.stderr[-3000:]}"
    installs = json.loads(report.read_text())["install"]
    return {_canonical(i["metadata"]["name"]): i["metadata"]["version"] for i in installs}


@pytest.mark.heavy
def test_installs_into_a_fresh_environment_beside_stable_baselines3(tmp_path):
    """Catches a dependency pinned or capped where stable-baselines3 needs another release (as
    torch==2.13.0, gymnasium==1.4.0 and mujoco==4.0.1 were: pip then backtracks to an older
    stable-baselines3, or fails), and a pyproject that pip cannot build. Planted bugs that fail
    it: `numpy<2.4` in the dependencies (stable-baselines3 alone gets numpy 2.4.x); `torch==2.13.0`
    where the newest torch is another."""
    env = tmp_path / "fresh"
    venv.create(env, with_pip=True)
    pip = env / "bin" / "pip"
    alone = _resolve(pip, tmp_path / "alone.json", "stable-baselines3")
    both = _resolve(pip, tmp_path / "both.json", "-e", str(ROOT), "stable-baselines3")
    assert "slbo-bench" in both and "stable-baselines3" in both
    moved = {
        name: f"{version} alone, {both.get(name)} beside slbo-bench"
        for name, version in alone.items()
        if both.get(name) != version
    }
    assert not moved, moved


def test_the_constraints_pin_every_direct_dependency_and_torch_without_a_local_label():
    """requirements/constraints.txt, which `make` installs with, pins each of pyproject's
    dependencies and extras to one version, and torch as the public index names it (a `+cpu`
    label would fail on any machine without this one's CPU wheel)."""
    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    wanted = project["dependencies"] + [r for extra in project["optional-dependencies"].values() for r in extra]
    names = {_canonical(re.split(r"[\[<>=!~;\s]", r, maxsplit=1)[0]) for r in wanted}
    pins = {}
    for line in (ROOT / "requirements" / "constraints.txt").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            name, _, version = line.partition("==")
            pins[_canonical(name)] = version.strip()
    assert names - set(pins) == set()
    assert re.fullmatch(r"\d+\.\d+\.\d+", pins["torch"]), pins["torch"]
    makefile = (ROOT / "Makefile").read_text()
    assert re.search(r"pip install .*-c \$\(CONSTRAINTS\) -e \"\.\[test\]\"", makefile)
