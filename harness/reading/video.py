"""One episode of a trained agent as an MP4 (`harness evaluate RUN_DIR --video FILE.mp4`).

The episode is episode 0 of the harness's evaluation (`harness.record.evaluation.evaluate`, one episode, the start
state of the given seed), filmed with MuJoCo's offscreen renderer from a camera that follows the
body, at about 30 frames a second of simulated time, and written by imageio's ffmpeg writer.

MuJoCo picks its OpenGL platform once, when it is first imported (from MUJOCO_GL; unset, GLFW,
which needs a display), and the harness has imported it by then: so the filming runs in a child
process, with the MUJOCO_GL the user set, else EGL (no display needed), else OSMesa (software).
A machine where none works gets `NoGL`, one sentence saying what was tried.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

BACKENDS = ("egl", "osmesa")
NO_GL = 3  # the child's exit code when no OpenGL context can be made
FPS = 30  # frames per second of simulated time, about
WIDTH, HEIGHT = 320, 240


class NoGL(RuntimeError):
    """No OpenGL platform works here for MuJoCo's offscreen renderer."""


class VideoError(RuntimeError):
    """The episode could not be filmed (a task without a MuJoCo model, a missing writer, ...)."""


def record(
    agent_path: str | Path,
    out: str | Path,
    seed: int | None = None,
    deterministic: bool = True,
    width: int = WIDTH,
    height: int = HEIGHT,
) -> dict[str, Any]:
    """Film one episode of the agent (a run directory or its agent.pt) into `out` (.mp4); returns
    {"return", "frames", "fps", "gl"}. Raises NoGL or VideoError with a one-line reason."""
    chosen = os.environ.get("MUJOCO_GL", "").strip().lower()
    backends = [chosen] if chosen and chosen not in ("disable", "disabled", "off", "false", "0") else list(BACKENDS)
    tried = []
    for gl in backends:
        args = (
            [
                sys.executable,
                "-m",
                "harness.reading.video",
                str(agent_path),
                str(out),
                "--width",
                str(width),
                "--height",
                str(height),
            ]
            + (["--seed", str(seed)] if seed is not None else [])
            + (["--deterministic"] if deterministic else [])
        )
        proc = subprocess.run(args, env={**os.environ, "MUJOCO_GL": gl}, capture_output=True, text=True)
        last = (proc.stderr.strip().splitlines() or [f"exit code {proc.returncode}"])[-1][:200]
        if proc.returncode == 0:
            return {**json.loads(proc.stdout.strip().splitlines()[-1]), "gl": gl}
        if proc.returncode == NO_GL:
            tried.append(f"MUJOCO_GL={gl}: {last}")
            continue
        raise VideoError(last)
    raise NoGL(
        "no OpenGL for MuJoCo's offscreen renderer here (" + "; ".join(tried) + "); install EGL "
        "(Debian: libegl1) or OSMesa (libosmesa6), or set MUJOCO_GL to a platform that works"
    )


# --- the child process ------------------------------------------------------------------------
def _check_gl() -> None:
    import mujoco

    context = mujoco.GLContext(16, 16)
    context.make_current()
    context.free()


def longer_floor(model, scale: float = 10.0) -> None:
    """Draw every plane `scale` times as long and wide, its texture repeated `scale` times as
    often (the same squares). A plane collides as an infinite plane whatever its size, so the
    dynamics are the same; a fast agent no longer runs off the drawn floor of gymnasium's models,
    which reach 40 m from the start (halfcheetah at 1M samples runs about 45 m in an episode)."""
    import mujoco

    planes = np.flatnonzero(model.geom_type == mujoco.mjtGeom.mjGEOM_PLANE)
    model.geom_size[planes, :2] *= scale
    materials = {int(m) for m in model.geom_matid[planes] if m >= 0}
    for m in materials:
        if not model.mat_texuniform[m]:
            model.mat_texrepeat[m] *= scale


class _Filmed:
    """A task whose env films every `stride`-th state (the reset one included) into `frames`."""

    def __init__(self, task, frames: list[np.ndarray], width: int, height: int, stride: int) -> None:
        self.task, self.frames, self.size, self.stride = task, frames, (width, height), stride

    def __getattr__(self, name: str) -> Any:
        return getattr(self.task, name)

    def make_env(self):
        import gymnasium as gym
        import mujoco

        env = self.task.make_env()
        base = env.unwrapped
        if not isinstance(getattr(base, "model", None), mujoco.MjModel):
            env.close()
            raise VideoError(f"task {self.task.name!r} has no MuJoCo model to film")
        frames, stride = self.frames, self.stride
        width, height = self.size
        base.model.vis.global_.offwidth = max(base.model.vis.global_.offwidth, width)
        base.model.vis.global_.offheight = max(base.model.vis.global_.offheight, height)
        # Software GL (llvmpipe: EGL or OSMesa without a GPU) spends most of a frame on
        # multisampling, shadows and reflections; a small video needs none of them.
        base.model.vis.quality.offsamples = 0
        longer_floor(base.model)
        renderer = mujoco.Renderer(base.model, height, width)
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        camera = mujoco.MjvCamera()
        camera.type = mujoco.mjtCamera.mjCAMERA_TRACKING
        camera.trackbodyid = 1  # the root body: the torso
        camera.distance, camera.elevation, camera.azimuth = 4.0, -15.0, 90.0  # from the side

        class Filmed(gym.Wrapper):
            t = 0

            def film(self) -> None:
                if self.t % stride == 0:
                    renderer.update_scene(base.data, camera)
                    frames.append(renderer.render().copy())
                self.t += 1

            def reset(self, **kwargs):
                out = self.env.reset(**kwargs)
                self.film()
                return out

            def step(self, action):
                out = self.env.step(action)
                self.film()
                return out

            def close(self) -> None:
                renderer.close()
                self.env.close()

        return Filmed(env)


def _write(frames: list[np.ndarray], out: Path, fps: float) -> None:
    try:
        import imageio.v2 as imageio
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        raise VideoError("--video needs imageio and imageio-ffmpeg: pip install -e .") from None
    tmp = out.with_name(f".{out.stem}.partial-{os.getpid()}{out.suffix}")
    try:
        with imageio.get_writer(tmp, fps=fps, codec="libx264", macro_block_size=16, ffmpeg_log_level="error") as w:
            for frame in frames:
                w.append_data(frame)
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)


def _main() -> None:
    parser = argparse.ArgumentParser(prog="python -m harness.reading.video", description=__doc__.splitlines()[0])
    parser.add_argument("agent")
    parser.add_argument("out")
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--deterministic", action="store_true")
    parser.add_argument("--width", type=int, default=WIDTH)
    parser.add_argument("--height", type=int, default=HEIGHT)
    args = parser.parse_args()
    reason = None
    try:
        _check_gl()
    except Exception as e:  # noqa: BLE001 - each GL platform fails in its own way
        reason = f"{type(e).__name__}: {(str(e).strip().splitlines() or [''])[0][:160]}"
    if reason:
        gc.collect()  # a half-made context complains as it goes: before the reason, the last line
        print(reason, file=sys.stderr, flush=True)
        os._exit(NO_GL)
    from harness.record import agent as agent_file
    from harness.record.evaluation import evaluate

    try:
        trained = agent_file.load(args.agent)
        dt = trained.task.control_dt or 1 / FPS
        stride = max(1, round(1 / (dt * FPS)))
        frames: list[np.ndarray] = []
        seed = trained.info["seed"] if args.seed is None else args.seed
        returns = evaluate(
            trained.algorithm, _Filmed(trained.task, frames, args.width, args.height, stride), seed, 1, args.deterministic
        )
        fps = 1 / (dt * stride)
        _write(frames, Path(args.out), fps)
    except (agent_file.AgentError, VideoError) as e:
        print(str(e), file=sys.stderr)
        sys.exit(1)
    print(json.dumps({"return": float(returns[0]), "frames": len(frames), "fps": fps}))


if __name__ == "__main__":
    _main()
