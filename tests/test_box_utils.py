import numpy as np
import pytest

from pcdet_sot.utils import box_utils as bu


def random_boxes(rng, n):
    return np.concatenate([rng.uniform(-20, 20, (n, 3)), rng.uniform(0.5, 5, (n, 3)),
                           rng.uniform(-np.pi, np.pi, (n, 1))], axis=1)


def test_corners_of_axis_aligned_box():
    corners = bu.boxes_to_corners_3d([[1, 2, 3, 4, 2, 6, 0]])[0]
    assert corners.min(0) == pytest.approx([-1, 1, 0])
    assert corners.max(0) == pytest.approx([3, 3, 6])
    assert corners[0] == pytest.approx([3, 3, 0])  # +x +y bottom


def test_corners_rotate_with_heading():
    corners = bu.boxes_to_corners_3d([[0, 0, 0, 4, 2, 2, np.pi / 2]])[0]
    # a quarter turn swaps the extents along x and y
    assert np.ptp(corners[:, 0]) == pytest.approx(2) and np.ptp(corners[:, 1]) == pytest.approx(4)


def test_points_in_boxes_matches_canonical_frame_test():
    rng = np.random.default_rng(0)
    boxes = random_boxes(rng, 5)
    pts = np.concatenate([b[:3] + rng.uniform(-3, 3, (2000, 3)) for b in boxes])
    mask = bu.points_in_boxes_mask(pts, boxes)
    for j, box in enumerate(boxes):
        local = bu.world_to_box_points(pts, box)
        expect = np.all(np.abs(local) <= box[3:6] / 2 + 1e-9, axis=1)
        assert np.array_equal(mask[:, j], expect)
        assert 0 < mask[:, j].sum() < len(pts)  # the test must see hits and misses


def test_point_transforms_round_trip_and_keep_extra_columns():
    rng = np.random.default_rng(1)
    box = random_boxes(rng, 1)[0]
    pts = rng.normal(size=(100, 4)).astype(np.float32)
    local = bu.world_to_box_points(pts, box)
    assert local.dtype == np.float32
    assert np.array_equal(local[:, 3], pts[:, 3])
    assert np.allclose(bu.box_to_world_points(local, box), pts, atol=1e-5)
    # the box centre maps to the origin, a point ahead of the box to +x
    ahead = box[:3] + np.array([np.cos(box[6]), np.sin(box[6]), 0.0])
    assert bu.world_to_box_points(np.stack([box[:3], ahead]), box) == pytest.approx(
        np.array([[0, 0, 0], [1, 0, 0]]), abs=1e-9)


def test_box_transforms_round_trip():
    rng = np.random.default_rng(2)
    boxes, ref = random_boxes(rng, 10), random_boxes(rng, 1)[0]
    local = bu.world_to_box_boxes(boxes, ref)
    back = bu.box_to_world_boxes(local, ref)
    assert np.allclose(back[:, :6], boxes[:, :6])
    assert np.allclose(np.cos(back[:, 6] - boxes[:, 6]), 1)
    assert bu.world_to_box_boxes(ref, ref)[0] == pytest.approx([0, 0, 0, *ref[3:6], 0], abs=1e-9)


def test_offset_box_moves_in_own_frame():
    box = np.array([1.0, 1.0, 0.0, 4, 2, 1.5, np.pi / 2])
    moved = bu.offset_box(box, [1.0, 0.0, 0.5, 0.25])
    assert moved[:3] == pytest.approx([1.0, 2.0, 0.5])  # +x of a box facing +y is world +y
    assert moved[6] == pytest.approx(np.pi / 2 + 0.25)
    with pytest.raises(ValueError, match='offset'):
        bu.offset_box(box, [1.0, 2.0])


def test_camera_lidar_round_trip_and_bottom_centre():
    rng = np.random.default_rng(3)
    r_rect = np.array([[0.9999, 0.0098, -0.0074], [-0.0099, 0.9999, -0.0043], [0.0074, 0.0044, 1.0]])
    u, _, vt = np.linalg.svd(r_rect)
    r_rect = u @ vt
    tr = np.array([[0.0075, -1.0, -0.0006, -0.004], [0.0148, 0.0007, -0.9999, -0.076],
                   [0.9999, 0.0075, 0.0148, -0.27]])
    u, _, vt = np.linalg.svd(tr[:, :3])
    tr[:, :3] = u @ vt
    boxes = random_boxes(rng, 50)
    cam = bu.boxes_lidar_to_camera(boxes, r_rect, tr)
    back = bu.boxes_camera_to_lidar(cam, r_rect, tr)
    assert np.allclose(back[:, :6], boxes[:, :6], atol=1e-9)
    assert np.allclose(np.cos(back[:, 6] - boxes[:, 6]), 1)
    # camera h, w, l are LiDAR dz, dy, dx; the camera origin is the bottom of the box
    assert np.allclose(cam[:, 3:6], boxes[:, [5, 4, 3]])
    identity_cam = bu.boxes_lidar_to_camera([[0, 0, 1.0, 4, 2, 2, 0]], np.eye(3),
                                            np.array([[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0.]]))
    assert identity_cam[0, 1] == pytest.approx(0.0)  # camera y points down: bottom at z=0


def test_bad_box_shape_is_reported():
    with pytest.raises(ValueError, match='7 values'):
        bu.boxes_to_corners_3d(np.zeros((2, 6)))


@pytest.mark.parametrize('bad', [np.zeros(6), np.r_[np.zeros(6), np.nan], np.r_[np.zeros(6), np.inf]])
def test_check_box_is_the_one_box_check_of_every_tracker(bad):
    from pcdet_sot.tracking.baselines import ConstantVelocityTracker, PreviousBoxTracker

    with pytest.raises(ValueError, match='7 finite values'):
        bu.check_box(bad)
    for tracker in (PreviousBoxTracker(), ConstantVelocityTracker()):
        with pytest.raises(ValueError, match='7 finite values'):
            tracker.init(np.zeros((4, 4), np.float32), bad)
    assert bu.check_box([1, 2, 3, 4, 5, 6, 7]).dtype == np.float64
