"""Importing the package sets nothing process-wide; the processes that run runs set their threads.

A user's process (a notebook, a script training stable-baselines3 on the tasks) imports the harness
beside its own libraries: no import may change its environment variables, its torch or BLAS
threads, its matplotlib backend or style, its signal handlers, or the OpenGL platform that its
MuJoCo renderer picks. What the harness's workers need, `harness.record.threads.configure_process` sets
in the workers (and in the `harness` command's own process).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

# What a process's settings are: compared before and after importing every module of the package.
SNAPSHOT = textwrap.dedent("""
    import faulthandler, multiprocessing, os, signal, sys, warnings

    def snapshot():
        import matplotlib, numpy as np, threadpoolctl, torch

        with open("/proc/self/status") as f:
            umask = next((line.split()[1] for line in f if line.startswith("Umask:")), None)
        rc = dict.__getitem__  # reading rcParams["backend"] through rcParams would resolve it
        return {
            "environ": dict(os.environ),
            "torch threads": torch.get_num_threads(),
            "torch default dtype": str(torch.get_default_dtype()),
            "torch deterministic": torch.are_deterministic_algorithms_enabled(),
            "torch grad": torch.is_grad_enabled(),
            "blas threads": {i["filepath"]: i["num_threads"] for i in threadpoolctl.threadpool_info()},
            "matplotlib backend": rc(matplotlib.rcParams, "backend"),
            "matplotlib rc": {k: repr(rc(matplotlib.rcParams, k)) for k in matplotlib.rcParams if k != "backend"},
            "numpy errors": np.geterr(), "numpy printing": repr(np.get_printoptions()),
            "signals": {s.name: repr(signal.getsignal(s)) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP,
                                                                    signal.SIGCHLD, signal.SIGPIPE)},
            "warning filters": [repr(f) for f in warnings.filters],
            "sys.path": list(sys.path), "cwd": os.getcwd(), "umask": umask,
            "start method": multiprocessing.get_start_method(allow_none=True),
            "recursion limit": sys.getrecursionlimit(), "faulthandler": faulthandler.is_enabled(),
        }

    def ours(name):
        return name.split(".")[0] in ("harness", "algos")

    def package_modules():
        import importlib, pkgutil

        names = []
        for top in ("harness", "algos"):
            names.append(top)
            for info in pkgutil.walk_packages(importlib.import_module(top).__path__, top + "."):
                names.append(info.name)
        return names
""")

# First process: every module of the package; prints the other modules that importing them loaded.
LIST_IMPORTS = SNAPSHOT + textwrap.dedent("""
    import importlib, json
    for name in package_modules():
        importlib.import_module(name)
    print(json.dumps([m for m in sys.modules if not ours(m) and m != "__main__"]))
""")

# Second process: those other modules first (what they set at import is theirs), then the package's.
COMPARE = SNAPSHOT + textwrap.dedent("""
    import importlib, json
    for name in json.loads(sys.argv[1]):
        try:
            importlib.import_module(name)
        except Exception:  # a private module that only imports from its parent; its parent is listed too
            pass
    assert not [m for m in sys.modules if ours(m)], "a third-party import pulled in the package"
    before = snapshot()
    modules = package_modules()
    for name in modules:
        importlib.import_module(name)
    after = snapshot()
    changed = {}
    for key, old in before.items():
        new = after[key]
        if key == "blas threads":  # a BLAS loaded by the package's imports had no threads before
            diff = {p: (n, new.get(p)) for p, n in old.items() if new.get(p) != n}
        elif isinstance(old, dict):
            diff = {k: (old.get(k), new.get(k)) for k in set(old) | set(new) if old.get(k) != new.get(k)}
        else:
            diff = None if old == new else (old, new)
        if diff:
            changed[key] = diff
    print(json.dumps({"modules": modules, "changed": changed}, default=str))
""")


def _python(code: str, *args: str, env: dict[str, str] | None = None, timeout: float = 300) -> str:
    proc = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=timeout, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout.strip().splitlines()[-1]


def _clean_env() -> dict[str, str]:
    """The environment of a user's process: no plugins of the tests', no variable the harness sets."""
    env = {k: v for k, v in os.environ.items() if k != "HARNESS_PLUGINS" and k != "MUJOCO_GL"}
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        env.pop(var, None)
    return env


@pytest.mark.heavy
def test_importing_every_module_changes_no_process_setting():
    """Catches a module that sets a process-wide setting when imported. Planted bugs that fail it,
    each alone: `import harness` setting OMP_NUM_THREADS, MKL_NUM_THREADS and OPENBLAS_NUM_THREADS
    to 1 (as it did); harness.tasks.dmc setting MUJOCO_GL=disable (as it did: gymnasium's renderer
    then refuses to render); harness.reading.plots calling matplotlib.use("Agg") (as it did: a notebook's
    figures stop showing); a module calling torch.set_num_threads(1)."""
    env = _clean_env()
    others = _python(LIST_IMPORTS, env=env)
    report = json.loads(_python(COMPARE, others, env=env))
    assert "harness.tasks.dmc" in report["modules"] and "algos.slbo" in report["modules"]  # every module
    assert report["changed"] == {}, report["changed"]


RENDER = textwrap.dedent("""
    import json, os, sys
    import gymnasium as gym

    if sys.argv[1] == "tasks":
        import harness.cli  # noqa: F401 - the package as the command imports it, the tasks among it
        from harness.tasks import get_task

        get_task("cheetah-run").make_env().reset(seed=0)  # dm_control imported: its OpenGL platform picked
        env_id = "slbo/HalfCheetah-v0"
    else:
        env_id = "HalfCheetah-v5"  # gymnasium's own, in a process without the harness
    gl = os.environ.get("MUJOCO_GL")
    env = gym.make(env_id, render_mode="rgb_array")
    env.reset(seed=0)
    try:
        frame = env.render()
    except Exception as e:
        print(json.dumps({"gl": gl, "error": f"{type(e).__name__}: {e}"}))
    else:
        print(json.dumps({"gl": gl, "shape": list(frame.shape), "std": float(frame.std())}))
""")


def _working_gl() -> list[str]:
    """The offscreen OpenGL platforms that MuJoCo can use on this machine."""
    probe = "import mujoco; c = mujoco.GLContext(16, 16); c.make_current(); c.free()"
    return [
        gl
        for gl in ("egl", "osmesa")
        if subprocess.run(
            [sys.executable, "-c", probe], env={**_clean_env(), "MUJOCO_GL": gl}, capture_output=True, timeout=60
        ).returncode
        == 0
    ]


@pytest.mark.heavy
def test_a_task_renders_a_frame_in_a_process_that_imported_the_tasks():
    """Catches an import that leaves MuJoCo unable to render: harness.tasks.dmc set MUJOCO_GL=disable,
    and gymnasium's renderer then raised. With MUJOCO_GL unset, the process that imported the tasks
    renders exactly when gymnasium's own HalfCheetah renders without the harness (gymnasium tries
    GLFW, EGL, OSMesa in turn; GLFW without a display fails); with each platform that works here
    named in MUJOCO_GL, it renders."""
    unset = _clean_env()
    shot = json.loads(_python(RENDER, "tasks", env=unset))
    reference = json.loads(_python(RENDER, "gymnasium", env=unset))
    assert shot["gl"] is None  # nothing chose the platform for the user
    assert ("error" in shot) == ("error" in reference), (shot, reference)
    working = _working_gl()
    if not working:
        pytest.skip("no offscreen OpenGL here (neither EGL nor OSMesa): only the unset MUJOCO_GL is checked")
    for gl in working:
        shot = json.loads(_python(RENDER, "tasks", env={**unset, "MUJOCO_GL": gl}))
        assert shot.get("shape") == [480, 480, 3] and shot["std"] > 0, shot  # a picture, not a blank
        assert shot["gl"] == gl


WORKER = textwrap.dedent("""
    import concurrent.futures as cf, json, multiprocessing, sys
    from harness.running import executor
    from harness.record import threads

    def settings():
        import os, threadpoolctl, torch
        return {"torch": torch.get_num_threads(), "interop": torch.get_num_interop_threads(),
                "blas": sorted({i["num_threads"] for i in threadpoolctl.threadpool_info() if i["user_api"] == "blas"}),
                "environ": {v: os.environ.get(v) for v in threads.VARIABLES}}

    if __name__ == "__main__":
        n = int(sys.argv[1])
        with cf.ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"),
                                    initializer=executor._worker_init, initargs=(n, None)) as pool:
            worker = pool.submit(settings).result()
        threads.configure_process(threads.command_threads())  # as the `harness` command does
        print(json.dumps({"worker": worker, "command": settings()}))
""")


@pytest.mark.heavy
@pytest.mark.parametrize("user_omp", [None, "2"])
def test_a_pool_worker_and_the_command_set_their_threads(tmp_path, user_omp):
    """A pool worker runs with the grid's threads: torch's, one inter-op thread, every BLAS loaded
    (numpy's was loaded before the initializer ran), and the variables for what loads later; the
    command's own process with one thread, or the OMP_NUM_THREADS its user set. Planted bugs that
    fail it: the worker initializer setting only the variables (numpy's BLAS already loaded keeps
    its threads); configure_process leaving MKL_NUM_THREADS out; the command ignoring the user's
    OMP_NUM_THREADS."""
    script = tmp_path / "worker_threads.py"
    script.write_text(WORKER)
    env = _clean_env() if user_omp is None else {**_clean_env(), "OMP_NUM_THREADS": user_omp}
    proc = subprocess.run([sys.executable, str(script), "3"], capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got["worker"] == {
        "torch": 3,
        "interop": 1,
        "blas": [3],
        "environ": {v: "3" for v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")},
    }
    n = int(user_omp or 1)
    assert got["command"] == {
        "torch": n,
        "interop": 1,
        "blas": [n],
        "environ": {v: str(n) for v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")},
    }
