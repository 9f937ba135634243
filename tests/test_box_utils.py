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


def test_corners_are_in_the_documented_order_for_several_rotated_boxes():
    """0-3 bottom, 4-7 top, each face (+x +y), (+x -y), (-x -y), (-x +y) in the box's own frame."""
    boxes = np.array([[1.0, 2.0, 3.0, 4.0, 2.0, 6.0, 0.0], [-5.0, 1.0, 0.5, 3.0, 1.0, 2.0, 0.7]])
    order = [(1, 1), (1, -1), (-1, -1), (-1, 1)]
    corners = bu.boxes_to_corners_3d(boxes)
    assert corners.shape == (2, 8, 3)
    for box, got in zip(boxes, corners):
        c, s = np.cos(box[6]), np.sin(box[6])
        for k in range(8):
            sx, sy = order[k % 4]
            lx, ly, lz = sx * box[3] / 2, sy * box[4] / 2, (1 if k >= 4 else -1) * box[5] / 2
            expected = box[:3] + [lx * c - ly * s, lx * s + ly * c, lz]
            assert got[k] == pytest.approx(expected), (k, box)


def test_points_on_every_face_are_inside_and_just_outside_are_not():
    box = np.array([0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0])
    faces = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.float64)
    assert bu.points_in_boxes_mask(faces, box[None])[:, 0].all()  # borders inclusive
    assert not bu.points_in_boxes_mask(faces * 1.001, box[None]).any()


def test_points_in_boxes_mask_has_one_column_per_box_and_finds_the_last_box():
    boxes = np.array([[10.0 * j, 0, 0, 1, 1, 1, 0.3 * j] for j in range(9)])
    points = np.c_[boxes[:, :3], np.zeros(9)]   # one point at each centre, with an intensity column
    mask = bu.points_in_boxes_mask(points, boxes)
    assert mask.shape == (9, 9)
    np.testing.assert_array_equal(mask, np.eye(9, dtype=bool))


@pytest.mark.parametrize('axis', [0, 1, 2])
def test_points_in_box_scales_every_size_and_defaults_to_the_box(axis):
    box = np.array([1.0, -2.0, 0.5, 2.0, 4.0, 6.0, 0.0])
    point = box[:3].copy()
    point[axis] += 0.75 * box[3 + axis]   # outside the box, inside it at twice its size
    assert not bu.points_in_box(point[None], box)[0]
    assert bu.points_in_box(point[None], box, scale=2.0)[0]
    assert bu.points_in_box(point[None], box, scale=2.0).shape == (1,)


def test_limit_period_wraps_into_minus_pi_pi_by_default():
    angles = np.array([-3.5 * np.pi, -np.pi, 0.0, 1.5 * np.pi, 2.75 * np.pi])
    out = bu.limit_period(angles)
    assert (out >= -np.pi).all() and (out < np.pi).all()
    np.testing.assert_allclose(np.cos(out), np.cos(angles), atol=1e-12)
    np.testing.assert_allclose(out, [0.5 * np.pi, -np.pi, 0.0, -0.5 * np.pi, 0.75 * np.pi], atol=1e-12)


def test_offset_box_takes_three_values_too():
    box = np.array([1.0, 1.0, 0.0, 4.0, 2.0, 1.5, np.pi / 2])
    moved = bu.offset_box(box, [1.0, 0.0, 0.5])
    np.testing.assert_allclose(moved, [1.0, 2.0, 0.5, 4.0, 2.0, 1.5, np.pi / 2], atol=1e-12)


@pytest.mark.parametrize('index', [3, 4, 5])
def test_check_box_refuses_a_zero_size_on_each_axis_and_keeps_a_negative_z(index):
    box = np.array([1.0, 2.0, -1.5, 4.0, 2.0, 1.5, 0.3])
    np.testing.assert_array_equal(bu.check_box(box), box)   # z below the sensor is fine
    bad = box.copy()
    bad[index] = 0.0
    with pytest.raises(ValueError, match='positive sizes'):
        bu.check_box(bad)


@pytest.mark.parametrize('bad', [np.ones(6), np.r_[np.nan, np.ones(6)], np.r_[np.ones(6), np.inf]])
def test_check_box_refuses_each_fault_on_its_own(bad):
    with pytest.raises(ValueError, match='7 finite values'):
        bu.check_box(bad)


def test_check_box_takes_small_sizes_and_any_heading():
    for box in ([0.0, 0.0, 0.0, 0.5, 0.4, 0.3, -0.3], [1.0, 2.0, 3.0, 4.0, 2.0, 1.5, -3.0]):
        np.testing.assert_array_equal(bu.check_box(box), box)


def test_points_in_box_scales_the_size_only_not_centre_or_heading():
    box = np.array([1.0, 2.0, 10.0, 4.0, 1.0, 1.5, 0.5])
    assert bu.points_in_box(box[None, :3], box)[0]               # the centre, default scale
    assert bu.points_in_box((box[:3] + [0.5 * np.cos(0.5), 0.5 * np.sin(0.5), 0.2])[None], box)[0]
    assert bu.points_in_box(box[None, :3], box, scale=2.0)[0]    # the centre stays where it is
    along = box[:3] + 3.0 * np.array([np.cos(0.5), np.sin(0.5), 0.0])   # 3 m along the box's x axis
    assert not bu.points_in_box(along[None], box)[0]
    assert bu.points_in_box(along[None], box, scale=2.0)[0]      # the heading is not scaled
