"""The floor a video draws: longer than any episode runs, the same squares, the same dynamics."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from harness.reading.video import longer_floor
from harness.tasks import get_task


@pytest.mark.parametrize("name", ["halfcheetah", "walker2d"])
def test_longer_floor_draws_more_floor_and_changes_no_step(name):
    """Catches: a floor that ends 40 m from the start under an agent that runs 45 m an episode, squares drawn
    larger (the size scaled but not the texture's repeats), and a change that moves the physics
    (the same actions from the same state must give the same states bit for bit)."""
    plain, filmed = get_task(name).make_env(), get_task(name).make_env()
    model = filmed.unwrapped.model
    planes = np.flatnonzero(model.geom_type == mujoco.mjtGeom.mjGEOM_PLANE)
    assert len(planes) == 1
    size, repeat = model.geom_size[planes[0], :2].copy(), model.mat_texrepeat[model.geom_matid[planes[0]]].copy()
    longer_floor(model)
    assert (model.geom_size[planes[0], :2] >= 400.0).all()  # 400 m each way: nine times the 45 m an episode runs
    square = size / repeat  # a checker square's size, before and after
    np.testing.assert_allclose(model.geom_size[planes[0], :2] / model.mat_texrepeat[model.geom_matid[planes[0]]], square)

    rng = np.random.default_rng(0)
    a, _ = plain.reset(seed=3)
    b, _ = filmed.reset(seed=3)
    np.testing.assert_array_equal(a, b)
    for _ in range(300):
        act = rng.uniform(-1, 1, plain.action_space.shape)
        a, ra, da, *_ = plain.step(act)
        b, rb, db, *_ = filmed.step(act)
        np.testing.assert_array_equal(a, b)
        assert ra == rb and da == db
        if da:
            break
    plain.close(), filmed.close()
