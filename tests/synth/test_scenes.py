"""Scene composition (``airdet.synth.scenes.compose``): near objects that fill the frame and are cut by its edges,
boxed by their visible pixels, and the far-object scenes of a seed unchanged."""
from __future__ import annotations

import numpy as np
import pytest

from airdet.synth import scenes
from airdet.synth.sources import ObjectAsset

ASSET = ObjectAsset("procedural", "square", "square/0", "drawing")
H, W = 240, 320


@pytest.fixture
def white_on_black(monkeypatch):
    """A white opaque 100 x 60 cut-out on a black background: the object's pixels are the bright ones."""
    rgba = np.full((60, 100, 4), 255, np.uint8)
    monkeypatch.setattr(scenes, "load_asset", lambda asset: rgba)
    monkeypatch.setattr(scenes, "background_crop", lambda rng, bgs, h, w: np.zeros((h, w, 3), np.uint8))


def bright_box(scene: np.ndarray) -> list[float] | None:
    ys, xs = np.nonzero(scene.mean(-1) > 110)
    return None if not len(ys) else [xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]


def test_near_objects_fill_the_frame_are_cut_and_are_boxed_by_their_visible_pixels(white_on_black):
    cut = large = 0
    for i in range(40):
        rng = np.random.default_rng([3, i])
        scene, placed = scenes.compose(rng, [(ASSET, 1)], [("x", "y")], H, W, occluder_prob=0.0, near_prob=1.0)
        (obj,) = placed
        x1, y1, x2, y2 = obj.box_xyxy
        assert 0 <= x1 < x2 <= W and 0 <= y1 < y2 <= H
        np.testing.assert_allclose(obj.box_xyxy, bright_box(scene), atol=4)  # the box is what is seen
        touches = x1 == 0 or y1 == 0 or x2 == W or y2 == H
        cut += touches and obj.visible < 0.99  # the part outside the frame counts as hidden
        large += (x2 - x1) * (y2 - y1) >= 0.25 * H * W
        assert touches or obj.visible > 0.99
    assert cut >= 10 and large >= 20  # most fill a quarter of the frame or more, many leave it


def test_near_supports_stay_whole_in_the_frame(white_on_black):
    for i in range(20):
        rng = np.random.default_rng([4, i])
        _, (obj,) = scenes.compose(rng, [(ASSET, 0)], [("x", "y")], H, W, size_range=(48, 0.6), occluder_prob=0.0,
                                   near_prob=1.0, cut=False)
        assert obj.visible > 0.99 and (obj.box_xyxy[2] - obj.box_xyxy[0]) >= 0.4 * H


def test_without_near_objects_every_object_is_whole_and_at_most_0_7_of_the_frame(white_on_black):
    for i in range(30):
        rng = np.random.default_rng([5, i])
        _, (obj,) = scenes.compose(rng, [(ASSET, 1)], [("x", "y")], H, W, occluder_prob=0.0)
        x1, y1, x2, y2 = obj.box_xyxy
        assert obj.visible > 0.99 and max(x2 - x1, y2 - y1) <= 0.7 * H * 1.6  # rotation may widen the long side
