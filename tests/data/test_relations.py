"""Relation rules on constructed observations (instance images + metadata built by hand)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from spnav_jax.data import relations as R


def _obj(iid, otype, x, y, z, sx=0.3, sy=0.3, sz=0.3):
    return {
        "instanceId": iid,
        "objectId": f"{otype}|{iid}",
        "objectType": otype,
        "axisAlignedBoundingBox": {
            "center": {"x": x, "y": y, "z": z},
            "size": {"x": sx, "y": sy, "z": sz},
        },
    }


def _image(boxes, h=64, w=96):
    """Instance image with rectangles: boxes = {iid: (u0, v0, u1, v1)} (exclusive ends)."""
    img = np.zeros((h, w), np.int32)
    for iid, (u0, v0, u1, v1) in boxes.items():
        img[v0:v1, u0:u1] = iid
    return img


POSE = (0.0, 0.0, 0.0)  # facing +x: the viewer's left is +z


def _seen(objects, boxes, pose=POSE, **cfg):
    return R.seen_objects(_image(boxes), objects, pose, R.RelationConfig(**cfg))


def test_pixel_stats_matches_masks():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 7, size=(23, 31))
    counts, cent, bbox = R.pixel_stats(img, 9)
    for i in range(9):
        vs, us = np.nonzero(img == i)
        assert counts[i] == len(vs)
        if len(vs):
            np.testing.assert_allclose(cent[i], [us.mean() + 0.5, vs.mean() + 0.5])
            assert tuple(bbox[i]) == (us.min(), vs.min(), us.max(), vs.max())
        else:
            assert tuple(bbox[i]) == (-1, -1, -1, -1) and np.isnan(cent[i]).all()


def test_min_pixels_decides_seen():
    objs = [_obj(1, "Mug", 2, 0.8, 0.5), _obj(2, "Laptop", 2, 0.8, -0.5)]
    seen = _seen(objs, {1: (10, 10, 20, 20), 2: (60, 10, 63, 13)}, min_pixels=50)
    assert [s.instance_id for s in seen] == [1]


def test_left_right():
    objs = [_obj(1, "Mug", 2, 0.8, 0.6), _obj(2, "Laptop", 2, 0.8, -0.2)]
    seen = _seen(objs, {1: (10, 20, 25, 35), 2: (50, 20, 70, 35)})
    trips = set(R.extract_triplets(seen))
    assert R.Triplet(1, "left_of", 2) in trips
    assert R.Triplet(2, "right_of", 1) in trips
    assert R.Triplet(1, "right_of", 2) not in trips
    # image order contradicting the 3D order: no left/right claim
    seen = _seen(objs, {1: (50, 20, 70, 35), 2: (10, 20, 25, 35)})
    assert not {t.relation for t in R.extract_triplets(seen)} & {"left_of", "right_of"}


def test_above_below_and_next_to():
    table = _obj(1, "DiningTable", 3, 0.4, 0, sx=1.2, sy=0.8, sz=0.8)
    mug = _obj(2, "Mug", 3.1, 0.85, 0.1, sx=0.1, sy=0.1, sz=0.1)
    chair = _obj(3, "Chair", 3, 0.45, 0.4 + 0.25 + 0.1, sx=0.5, sy=0.9, sz=0.5)
    seen = _seen(
        [table, mug, chair],
        {1: (20, 30, 60, 50), 2: (38, 20, 42, 30), 3: (5, 25, 18, 55)},
        min_pixels=10,
    )
    trips = set(R.extract_triplets(seen))
    assert R.Triplet(2, "above", 1) in trips and R.Triplet(1, "below", 2) in trips
    assert R.Triplet(2, "next_to", 1) not in trips  # stacked, not side by side
    assert R.Triplet(3, "next_to", 1) in trips  # 0.1 m floor gap
    assert R.Triplet(3, "near", 1) not in trips  # next_to wins over near
    assert R.Triplet(3, "left_of", 1) in trips


def test_near_and_closer_farther():
    objs = [
        _obj(1, "Chair", 1.5, 0.45, 0.2),
        _obj(2, "Chair", 3.0, 0.45, -0.2),
        _obj(3, "Sofa", 2.0, 0.45, 1.0),
    ]
    seen = _seen(objs, {1: (40, 30, 55, 60), 2: (60, 30, 70, 45), 3: (5, 30, 30, 50)})
    trips = set(R.extract_triplets(seen))
    assert R.Triplet(1, "closer", 2) in trips and R.Triplet(2, "farther", 1) in trips
    assert R.Triplet(3, "closer", 1) not in trips  # different types never compare
    assert R.Triplet(1, "left_of", 2) not in trips  # same type: only comparatives
    assert R.Triplet(3, "near", 1) in trips  # ~0.94 m apart, gap > 0.3 m
    assert R.Triplet(1, "in_front_of", 2) not in trips  # same type


def test_in_front_behind():
    objs = [_obj(1, "FloorLamp", 1.5, 0.8, 0.1), _obj(2, "Sofa", 3.0, 0.4, 0.0, sz=2.0)]
    seen = _seen(objs, {1: (40, 10, 50, 50), 2: (20, 30, 80, 50)})
    trips = set(R.extract_triplets(seen))
    assert R.Triplet(1, "in_front_of", 2) in trips and R.Triplet(2, "behind", 1) in trips


@settings(max_examples=20, deadline=None)
@given(
    theta=st.floats(-math.pi, math.pi),
    x0=st.floats(-3, 3),
    z0=st.floats(-3, 3),
    lateral=st.floats(0.4, 1.5),
)
def test_left_of_is_in_the_viewer_frame(theta, x0, z0, lateral):
    """Placing the pair in the viewer's frame gives the same relation for any viewer pose."""
    c, s = math.cos(theta), math.sin(theta)

    def world(fwd, left):
        return x0 + c * fwd - s * left, z0 + s * fwd + c * left

    ax, az = world(2.0, lateral)
    bx, bz = world(2.0, 0.0)
    objs = [_obj(1, "Mug", ax, 0.8, az), _obj(2, "Laptop", bx, 0.8, bz)]
    seen = _seen(objs, {1: (10, 20, 25, 35), 2: (50, 20, 70, 35)}, pose=(x0, z0, theta))
    trips = set(R.extract_triplets(seen, relations=("left_of", "right_of")))
    assert trips == {R.Triplet(1, "left_of", 2), R.Triplet(2, "right_of", 1)}


def test_area_mask_sides():
    sofa = R.seen_objects(
        _image({1: (10, 10, 60, 40)}), [_obj(1, "Sofa", 3.0, 0.4, 0.0, sx=0.8, sz=2.0)], POSE
    )[0]
    pts = np.array([[3.0, 1.6], [3.0, -1.6], [2.0, 0.0], [4.2, 0.0], [3.0, 0.5], [3.0, 3.5]])
    left = R.area_mask(pts, sofa, "left_of", POSE)
    right = R.area_mask(pts, sofa, "right_of", POSE)
    front = R.area_mask(pts, sofa, "in_front_of", POSE)
    behind = R.area_mask(pts, sofa, "behind", POSE)
    near = R.area_mask(pts, sofa, "near", POSE)
    np.testing.assert_array_equal(left, [1, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(right, [0, 1, 0, 0, 0, 0])
    np.testing.assert_array_equal(front, [0, 0, 1, 0, 0, 0])
    np.testing.assert_array_equal(behind, [0, 0, 0, 1, 0, 0])
    np.testing.assert_array_equal(near, [1, 1, 1, 1, 0, 0])


def test_bad_relation_names():
    with pytest.raises(ValueError, match="sideways"):
        R.extract_triplets([], relations=("sideways",))
    with pytest.raises(ValueError, match="above"):
        R.area_mask(np.zeros((1, 2)), None, "above", POSE)
    with pytest.raises(ValueError, match="area_max_m"):
        R.RelationConfig(area_min_m=2.0, area_max_m=1.0)
