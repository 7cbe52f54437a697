"""The tasks through gymnasium alone, as another library (stable-baselines3, say) makes them.

`gymnasium.make("harness.tasks:<id>")` works in a process that has not imported the harness
(gymnasium imports the module named before the colon, which registers every task), and
`gymnasium.make("<id>")` after `import harness.tasks`; either gives the harness's own task.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from harness.tasks import get_task, names

ROOT = Path(__file__).resolve().parent.parent

# Each id made by gymnasium in a process without the harness: its spaces, time limit, and its
# first two observations under a fixed seed and action.
MAKE_BY_ID = textwrap.dedent("""
    import json, sys
    import gymnasium as gym
    import numpy as np

    assert "harness" not in sys.modules
    out = {}
    for env_id in json.loads(sys.argv[1]):
        env = gym.make("harness.tasks:" + env_id)
        first, _ = env.reset(seed=3)
        second = env.step(np.full(env.action_space.shape, 0.5))[0]
        out[env_id] = {"obs": list(env.observation_space.shape), "act": list(env.action_space.shape),
                       "horizon": env.spec.max_episode_steps, "first": first.tolist(), "second": second.tolist()}
        env.close()
    print(json.dumps(out))
""")


@pytest.mark.heavy
def test_every_task_id_makes_the_task_in_a_process_without_the_harness():
    """Every registered task (a plugin's too) through `gymnasium.make("harness.tasks:<id>")` alone.
    Planted bugs that fail it: the registration moved into a function that the CLI calls (importing
    harness.tasks then registers nothing); an id registered with another horizon than its task's;
    an id whose entry point is another task's env (swimmer's id making hopper)."""
    ids = [get_task(n).env_id for n in names()]
    proc = subprocess.run([sys.executable, "-c", MAKE_BY_ID, json.dumps(ids)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    made = json.loads(proc.stdout.strip().splitlines()[-1])
    for name in names():
        task = get_task(name)
        got = made[task.env_id]
        assert (got["obs"], got["act"], got["horizon"]) == ([task.obs_dim], [task.act_dim], task.horizon), name
        env = task.make_env()
        first, _ = env.reset(seed=3)
        second = env.step(np.full(env.action_space.shape, 0.5))[0]
        np.testing.assert_array_equal(got["first"], first, err_msg=name)
        np.testing.assert_array_equal(got["second"], second, err_msg=name)


def test_every_task_id_is_registered_once_harness_tasks_is_imported():
    """`gymnasium.make("<id>")` with the plain id after `import harness.tasks`: gymnasium's registry
    holds every task's id with the task's horizon as its time limit."""
    for name in names():
        task = get_task(name)
        spec = gym.spec(task.env_id)
        assert spec.max_episode_steps == task.horizon, name
    env = gym.make(get_task("point").env_id)  # one made for real: the fastest
    assert env.observation_space.shape == (get_task("point").obs_dim,)


def test_docs_name_every_tasks_gymnasium_id():
    """docs/tasks.md gives every built-in task's id, and the form that works without importing the
    harness first. Planted bug that fails it: a task added to the registry and not to the page."""
    page = (ROOT / "docs" / "tasks.md").read_text()
    documented = set(re.findall(r"`(slbo/[\w.-]+)`", page))
    builtin = {get_task(n).env_id for n in names() if get_task(n).env_id.startswith("slbo/")}
    assert builtin - documented == set()
    assert 'gym.make("harness.tasks:slbo/HalfCheetah-v0")' in page


def _working_gl() -> str | None:
    probe = "import mujoco; c = mujoco.GLContext(16, 16); c.make_current(); c.free()"
    for gl in ("egl", "osmesa"):
        if (
            subprocess.run(
                [sys.executable, "-c", probe], env={**os.environ, "MUJOCO_GL": gl}, capture_output=True, timeout=60
            ).returncode
            == 0
        ):
            return gl
    return None


@pytest.mark.heavy
@pytest.mark.skipif(
    importlib.util.find_spec("stable_baselines3") is None, reason="stable-baselines3 is not installed (the test extra has it)"
)
def test_the_stable_baselines3_example_trains_and_renders(tmp_path):
    """examples/sb3_halfcheetah.py for a few steps: SAC takes the task from gymnasium's id, trains,
    is evaluated, and (where an offscreen OpenGL works) renders a frame of the trained policy.
    Catches the example falling behind the API of stable-baselines3 or of the tasks."""
    gl = _working_gl()
    frame = tmp_path / "cheetah.png"
    args = [sys.executable, str(ROOT / "examples" / "sb3_halfcheetah.py"), "--steps", "200", "--episodes", "1"]
    env = {k: v for k, v in os.environ.items() if k != "HARNESS_PLUGINS"}
    if gl:
        args += ["--frame", str(frame)]
        env["MUJOCO_GL"] = gl
    proc = subprocess.run(args, capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert re.search(r"SAC after 200 steps: return -?\d+\.\d ± \d+\.\d .*random actions: -?\d+\.\d", proc.stdout)
    if gl:
        import imageio.v3 as iio

        picture = iio.imread(frame)
        assert picture.shape == (480, 480, 3) and picture.std() > 0
