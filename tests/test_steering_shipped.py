"""Steering the shipped default model: a steering point given with its contact is pinned in
the patch fit, so the raw grasp's steered link meets it (no refinement)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from dexter_lm.generation import load_model, predict_grasps
from dexter_lm.hand.surface import link_point_distance

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_the_shipped_model_puts_the_steered_thumb_on_its_point():
    model, processor, _ = load_model(None)
    mesh = trimesh.creation.cylinder(radius=0.03, height=0.14, sections=32)  # a can
    cloud, _ = trimesh.sample.sample_surface(mesh, 4000, seed=0)
    cloud = np.asarray(cloud)
    at = np.array([0.03, 0.0, 0.02])  # on its side
    pred = predict_grasps(model, processor, cloud, "Pick up the can.",
                          contacts=[("rh_thdistal", at)], num_samples=4, seed=0)  # fmt: skip
    assert pred.stats["parsed"] == 4
    points = np.repeat(at[None], 4, axis=0)
    pinned = link_point_distance(pred.grasps.qpos, "rh_thdistal", points)
    # the same answers decoded without the pin: the model's other contacts pull the thumb off
    free = np.stack([processor.decode(ids, pred.centre).action for ids in pred.token_ids])
    unpinned = link_point_distance(free, "rh_thdistal", points)
    assert pinned.max() < 0.01, pinned  # every sample, within STEER_WITHIN
    assert np.median(pinned) < np.median(unpinned), (pinned, unpinned)
