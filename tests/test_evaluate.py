"""`harness evaluate`: saved agents through the harness's evaluation, tidy CSV rows, one-line
errors, `--video`; and the package's version."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from importlib.metadata import version

import pytest
from click.testing import CliRunner

import algos
import harness
from harness import api
from harness.cli import main
from harness.reading import video
from harness.running import executor
from harness.running.grid import build_grid

# heavy (`make test-fast` skips them): a shared grid of trained runs, evaluated in subprocesses; videos.
pytestmark = pytest.mark.heavy


def _cli(*args: str):
    """The command in this process (a subprocess costs seconds of imports): (exit code, stdout, stderr)."""
    r = CliRunner().invoke(main, list(args))
    return r.exit_code, r.stdout, r.stderr


@pytest.fixture(scope="module")
def grid(tmp_path_factory):
    """Two finished tiny TRPO runs on the point task (3 evaluation episodes each)."""
    out = tmp_path_factory.mktemp("evaluate")
    overrides = {"trpo": {k: [v] for k, v in algos.preset("trpo", "tiny").items()}}
    specs = build_grid(["trpo"], ["point"], [0, 1], 500, overrides, 250, 3, preset="tiny")
    assert executor.run_grid(specs, out, backend="serial", echo=lambda _: None).failed == []
    return out, [out / s.run_name for s in specs]


def _last(run_dir) -> dict[str, str]:
    with open(run_dir / "eval.csv") as f:
        return list(csv.DictReader(f))[-1]


def test_evaluate_a_grid_gives_each_run_its_final_eval_row_under_the_same_protocol(grid, harness_cli, tmp_path):
    """Catches: an evaluation other than the harness's (other start states, episode count or seed),
    an agent not restored as the final evaluation found it, a grid directory not expanded into its
    runs, --deterministic not reaching the evaluation, rows not appended to an existing --out."""
    out, runs = grid
    table = tmp_path / "agents.csv"
    proc = harness_cli("evaluate", str(out), "--out", str(table))
    assert proc.returncode == 0, proc.stderr
    assert "eval.csv:" in proc.stdout and len(proc.stdout.strip().splitlines()) == 3  # 2 runs + "wrote"
    proc = harness_cli("evaluate", str(runs[0]), "--deterministic", "--out", str(table))
    assert proc.returncode == 0, proc.stderr
    with open(table) as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == api.EVALUATE_COLUMNS and len(rows) == 3
    for row, run in zip(rows, runs):
        assert row["mode"] == "stochastic" and row["same_protocol"] == "True" and row["episodes"] == "3"
        assert float(row["return_mean"]) == pytest.approx(float(_last(run)["return_mean"]), rel=1e-12)
        assert float(row["run_return_mean"]) == pytest.approx(float(_last(run)["return_mean"]), rel=1e-12)
    assert rows[2]["mode"] == "deterministic"
    assert float(rows[2]["return_mean"]) == pytest.approx(float(_last(runs[0])["det_return_mean"]), rel=1e-12)


def test_evaluate_with_other_episodes_and_seed(grid):
    """Catches: --episodes or --seed ignored (the run's own protocol used whatever was asked)."""
    _, runs = grid
    row = api.evaluate(runs[0], episodes=5, seed=7).iloc[0]
    assert row["episodes"] == 5 and row["eval_seed"] == 7 and not row["same_protocol"]
    assert row["return_mean"] != pytest.approx(row["run_return_mean"])


@pytest.mark.parametrize(
    "args, message",
    [
        (["--episodes", "0"], "--episodes must be positive"),
        (["--seed", "-1"], "--seed -1 is out of range"),
        (["--video", "x.avi"], "ending in .mp4"),
        (["NOWHERE"], "does not exist"),
    ],
)
def test_bad_input_gets_one_line(grid, tmp_path, args, message):
    """Catches: a traceback or a multi-line error for bad options or a missing run directory."""
    _, runs = grid
    args = [a.replace("NOWHERE", str(tmp_path / "nowhere")).replace("x.avi", str(tmp_path / "x.avi")) for a in args]
    code, _, err = _cli("evaluate", *([] if "nowhere" in " ".join(args) else [str(runs[0])]), *args)
    assert code == 2 and err.startswith("harness: error: ") and message in err
    assert len(err.strip().splitlines()) == 1, err


def test_out_of_another_kind_and_a_directory_without_agents_are_refused(grid, tmp_path):
    """Catches: rows appended to a CSV of other columns (mixing two tables), and a grid with no
    saved agent (unfinished runs) evaluated as if it had none to report."""
    _, runs = grid
    other = tmp_path / "other.csv"
    other.write_text("a,b\n1,2\n")
    code, _, err = _cli("evaluate", str(runs[0]), "--out", str(other))
    assert code == 2 and "other columns" in err and other.read_text() == "a,b\n1,2\n"
    empty = tmp_path / "grid" / "point" / "trpo" / "seed0"
    empty.mkdir(parents=True)
    (empty / "config.json").write_text("{}")
    code, _, err = _cli("evaluate", str(tmp_path / "grid"))
    assert code == 2 and "no saved agents" in err.splitlines()[-1]
    assert "no agent.pt" in err  # the run left out is named


def test_video_without_gl_is_one_line(grid, monkeypatch):
    """Catches: a machine without OpenGL getting a traceback from MuJoCo's renderer instead of one
    line that says what was tried (the platforms tried are none that exists: as on such a machine)."""
    _, runs = grid
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.setattr(video, "BACKENDS", ("no-such-platform", "nor-this"))
    code, out, err = _cli("evaluate", str(runs[0]), "--video", str(runs[0].parent / "x.mp4"))
    assert code == 2, err
    assert err.startswith("harness: error: --video: no OpenGL") and "MUJOCO_GL=nor-this" in err
    assert len(err.strip().splitlines()) == 1 and not (runs[0].parent / "x.mp4").exists()
    assert "eval.csv:" in out  # the evaluation itself was made and printed


def _gl() -> str | None:
    """The first offscreen GL platform that works here, or None."""
    probe = "import mujoco; c = mujoco.GLContext(16, 16); c.make_current(); c.free()"
    for gl in video.BACKENDS:
        env = {**os.environ, "MUJOCO_GL": gl}
        if subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, timeout=60).returncode == 0:
            return gl
    return None


def test_video_films_one_episode(tmp_path, monkeypatch):
    """Catches: a video of another length than the episode (frames every `stride` steps, the reset
    state included), of the wrong size, or one that imageio cannot read back."""
    gl = _gl()
    if gl is None:
        pytest.skip("no offscreen OpenGL here (neither EGL nor OSMesa works); --video is checked for its error line")
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    overrides = {"trpo": {k: [v] for k, v in algos.preset("trpo", "tiny").items()}}
    specs = build_grid(["trpo"], ["halfcheetah"], [0], 250, overrides, 250, 1, preset="tiny")
    executor.run_grid(specs, tmp_path, backend="serial", echo=lambda _: None)
    shot = api.record_video(tmp_path / specs[0].run_name, tmp_path / "cheetah.mp4", width=160, height=128)
    import imageio.v3 as iio

    frames = iio.imread(tmp_path / "cheetah.mp4", index=None)
    assert shot["frames"] == len(frames) == 500 // 3 + 1  # halfcheetah: dt 0.01; the reset state, then every 3rd step
    assert frames.shape[1:] == (128, 160, 3) and frames.std() > 0  # a picture, not a blank
    assert shot["gl"] == gl


def test_version_is_one_and_recorded_in_every_config(grid, harness_cli):
    """Catches: `harness --version`, the installed package's version and harness.__version__
    disagreeing, or a run's config.json not recording the version that made it."""
    _, runs = grid
    proc = harness_cli("--version")
    assert proc.returncode == 0 and proc.stdout.strip() == f"harness {harness.__version__}"
    assert version("slbo-bench") == harness.__version__
    assert json.loads((runs[0] / "config.json").read_text())["harness_version"] == harness.__version__
