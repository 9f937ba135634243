"""Template and search crops (pcdet_sot/datasets/processor/crop.py) on hand-placed points."""
import numpy as np
import pytest

from pcdet_sot.datasets.processor.crop import (boxes_from_search_frame, boxes_to_search_frame, crop_axis_aligned,
                                               crop_search, crop_template, enlarge_box, search_center_of)
from pcdet_sot.utils.box_utils import box_to_world_points

BOX = np.array([4.0, -2.0, -0.5, 4.0, 1.8, 1.6, 0.7])


def test_axis_aligned_crop_half_open_bounds_shift_and_extra_columns():
    lo, hi, shift = [-1.0, -2.0, -3.0], [1.0, 2.0, 3.0], [10.0, 20.0, 30.0]
    local = np.array([[-1.0, 0.0, 0.0],     # on every lower bound: in
                      [0.0, -2.0, 0.0],
                      [0.0, 0.0, -3.0],
                      [0.999, 1.999, 2.999],  # just below the upper bounds: in
                      [1.0, 0.0, 0.0],      # on an upper bound: out
                      [0.0, 2.0, 0.0],
                      [0.0, 0.0, 3.0],
                      [-1.001, 0.0, 0.0]])  # below a lower bound: out
    extra = np.arange(16, dtype=np.float32).reshape(8, 2)
    points = np.c_[local + shift, extra].astype(np.float32)
    out = crop_axis_aligned(points, lo, hi, shift)
    assert out.dtype == np.float32 and out.shape == (4, 5)
    np.testing.assert_allclose(out[:, :3], local[:4], atol=1e-5)
    np.testing.assert_array_equal(out[:, 3:], extra[:4])
    assert crop_axis_aligned(points[:, :3], lo, hi).shape == (0, 3)   # no shift: all far outside
    assert crop_axis_aligned(np.zeros((0, 4)), lo, hi).shape == (0, 4)


def test_points_must_be_n_by_at_least_3():
    for bad in (np.zeros(4), np.zeros((5, 2))):
        with pytest.raises(ValueError, match=r'points must be \(N, C>=3\)'):
            crop_axis_aligned(bad, [0, 0, 0], [1, 1, 1])
        with pytest.raises(ValueError, match=r'points must be \(N, C>=3\)'):
            crop_template(bad, BOX)


def test_enlarge_box():
    np.testing.assert_allclose(enlarge_box(BOX, 1.5, 0.2), np.r_[BOX[:3], BOX[3:6] * 1.5 + 0.2, BOX[6]])
    np.testing.assert_allclose(enlarge_box(BOX), BOX)
    assert BOX[3] == 4.0   # the input is not changed
    with pytest.raises(ValueError, match=r'non-positive size .*scale 1.0, offset -1.7'):
        enlarge_box(BOX, offset=-1.7)


def _box_points(box, local_fractions, intensity):
    """World points at ``local_fractions`` of the half-size of ``box`` (its own frame)."""
    local = np.asarray(local_fractions, dtype=np.float64) * box[3:6] / 2
    return np.c_[box_to_world_points(local, box), intensity].astype(np.float32), local


@pytest.mark.parametrize('heading', [0.7, np.pi / 4, -2.5])
def test_template_keeps_the_box_points_in_its_frame(heading):
    box = BOX.copy()
    box[6] = heading
    inside = [[0.98, 0.98, 0.98], [-0.98, 0.98, -0.98], [0.98, -0.98, 0.0], [0.0, 0.0, 0.0], [-0.5, 0.3, 0.9]]
    outside = [[1.03, 0.0, 0.0], [0.0, -1.05, 0.0], [0.0, 0.0, 1.05], [0.0, 0.0, -1.05], [1.1, 1.1, 0.0]]
    points, local = _box_points(box, inside + outside, np.arange(10))
    tmpl = crop_template(points, box)
    assert tmpl.dtype == np.float32 and tmpl.shape == (5, 4)
    np.testing.assert_allclose(tmpl[:, :3], local[:5], atol=1e-4)   # corners too: the pre-cut is wide enough
    np.testing.assert_array_equal(tmpl[:, 3], np.arange(5))
    assert crop_template(np.zeros((0, 4), np.float32), box).shape == (0, 4)


def test_template_enlargement_scale_and_offset():
    # along x: 1.1 x half-size is 2.2 m from the centre; along y: 0.9 m + 0.1 m
    points, local = _box_points(BOX, [[1.1, 0.0, 0.0], [0.0, 1.1, 0.0], [0.0, 0.0, 0.0]], [0, 1, 2])
    assert crop_template(points, BOX)[:, 3].tolist() == [2]
    assert crop_template(points, BOX, scale=1.15)[:, 3].tolist() == [0, 1, 2]
    # offset 0.3 m on the whole extent: half-sizes grow by 0.15 m, more than 0.09 m (y) but less than 0.2 m (x)
    assert crop_template(points, BOX, offset=0.3)[:, 3].tolist() == [1, 2]
    # the crop is in the frame of the given box, not of the enlarged one (same centre and heading)
    np.testing.assert_allclose(crop_template(points, BOX, scale=1.15)[:, :3], local, atol=1e-4)


def test_search_crop_shifts_x_y_and_keeps_z():
    pcr = [-3.0, -3.0, -3.0, 3.0, 3.0, 1.0]   # bounds exact in float32, as are the points on them
    centre = [4.0, -2.0, -0.5]   # its z is not used: z bounds are LiDAR heights
    rel = np.array([[0.0, 0.0, 0.5], [-3.0, 2.9, -3.0], [2.9, -3.0, 0.99],   # in
                    [3.0, 0.0, 0.0], [0.0, -3.1, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -3.1]])  # out
    points = np.c_[rel[:, :2] + centre[:2], rel[:, 2], np.arange(7)].astype(np.float32)
    search = crop_search(points, centre, pcr)
    np.testing.assert_allclose(search[:, :3], rel[:3], atol=1e-5)
    np.testing.assert_array_equal(search[:, 3], [0, 1, 2])


def test_search_frame_of_boxes():
    centre = search_center_of([4.0, -2.0, -0.5])
    np.testing.assert_array_equal(centre, [4.0, -2.0, 0.0])
    boxes = np.array([BOX, BOX + 1.0])
    moved = boxes_to_search_frame(boxes, centre)
    np.testing.assert_allclose(moved[:, :3], boxes[:, :3] - centre)
    np.testing.assert_array_equal(moved[:, 3:], boxes[:, 3:])
    np.testing.assert_allclose(boxes_from_search_frame(moved, centre), boxes)
    assert boxes_to_search_frame(BOX, centre).shape == (1, 7) and BOX[0] == 4.0


def test_axis_aligned_crop_shifts_nothing_by_default():
    points = np.array([[0.5, 0.5, 0.5, 7.0], [1.5, 0.5, 0.5, 8.0]], np.float32)
    out = crop_axis_aligned(points, [0, 0, 0], [1, 1, 1])
    np.testing.assert_array_equal(out, points[:1])


def test_template_of_a_wide_flat_box_keeps_its_far_sides():
    """The pre-cut square must cover the box's footprint (dx, dy), whatever its height."""
    box = np.array([10.0, -3.0, 0.2, 1.0, 6.0, 0.4, 0.0])
    local = np.array([[0.0, 2.9, 0.0], [0.0, -2.9, 0.1], [0.45, 2.5, -0.15], [0.0, 0.0, 0.0]])
    points = np.c_[local + box[:3], np.arange(4.0)].astype(np.float32)
    out = crop_template(points, box)
    np.testing.assert_array_equal(np.sort(out[:, 3]), [0.0, 1.0, 2.0, 3.0])


def test_a_non_positive_enlarged_size_names_all_three_sizes():
    with pytest.raises(ValueError, match=r'non-positive size \[ *4\. +2\. +-0\.5 *\]'):
        enlarge_box([0, 0, 0, 5.0, 3.0, 0.5, 0.0], offset=-1.0)


def test_axis_aligned_crop_goes_on_after_points_outside():
    points = np.array([[5.0, 0.5, 0.5, 0.0],    # outside in x, first
                       [0.5, 5.0, 0.5, 1.0],    # outside in y
                       [0.5, 0.5, 5.0, 2.0],    # outside in z
                       [0.5, 0.5, 0.5, 3.0]], np.float32)
    np.testing.assert_array_equal(crop_axis_aligned(points, [0, 0, 0], [1, 1, 1])[:, 3], [3.0])


def test_template_keeps_points_on_the_top_and_bottom_faces_of_a_tall_thin_box():
    box = np.array([2.0, 1.0, 0.5, 0.4, 0.3, 3.0, 0.0])
    local = np.array([[0.0, 0.0, 1.5], [0.0, 0.0, -1.5], [0.1, 0.1, 1.4]])
    points = np.c_[local + box[:3], np.arange(3.0)].astype(np.float32)
    np.testing.assert_array_equal(np.sort(crop_template(points, box)[:, 3]), [0.0, 1.0, 2.0])


@pytest.mark.parametrize('size, offset', [([5.0, 3.0, 1.0], -1.0), ([1.0, 3.0, 3.0], -1.0), ([2.0, 3.0, 3.0], -2.5)])
def test_an_enlarged_size_of_zero_or_less_on_any_axis_is_refused(size, offset):
    with pytest.raises(ValueError, match='non-positive size'):
        enlarge_box([0.0, 0.0, 0.0, *size, 0.0], offset=offset)


def test_template_of_a_needle_box_keeps_the_points_on_its_end_faces():
    box = np.array([0.0, 0.0, 0.0, 4.0, 0.01, 1.0, 0.0])
    points = np.array([[2.0, 0.0, 0.0, 0.0], [-2.0, 0.0, 0.0, 1.0]], np.float32)
    np.testing.assert_array_equal(np.sort(crop_template(points, box)[:, 3]), [0.0, 1.0])


def _composed_template_crop(points, box, scale, offset):
    """The template crop as its parts define it: the axis-aligned pre-cut, the rotated box
    test of box_utils, then box_utils' change of frame (numpy)."""
    from pcdet_sot.datasets.processor.crop import precut_half
    from pcdet_sot.utils.box_utils import points_in_box, world_to_box_points
    big = enlarge_box(box, scale, offset)
    reach = precut_half(big[3:6])
    near = crop_axis_aligned(points, big[:3] - reach, big[:3] + reach)
    return world_to_box_points(near[points_in_box(near, big)], box)


def test_template_crop_is_its_composed_definition_bit_for_bit():
    """The one-pass kernel keeps the rows, order and float32 values of pre-cut + points_in_box +
    world_to_box_points, at any heading, with points on the box's faces and a NaN row."""
    rng = np.random.default_rng(3)
    for trial in range(40):
        box = np.r_[rng.uniform(-30, 30, 2), rng.uniform(-2, 1), rng.uniform(0.5, 5, 3), rng.uniform(-np.pi, np.pi)]
        if trial == 0:   # heading 0 and values exact in float32: the face points lie on the faces exactly
            box = np.array([2.0, -3.0, -0.5, 4.0, 2.0, 1.5, 0.0])
        local = rng.uniform(-0.75, 0.75, (3000, 3)) * box[3:6] * 1.4
        local[:200] = np.sign(local[:200]) * box[3:6] / 2   # corners of the box itself
        local[200:400, 1] = np.sign(local[200:400, 1]) * box[4] / 2   # points on its sides
        points = np.c_[box_to_world_points(local, box), rng.normal(size=(3000, 2))].astype(np.float32)
        points[7, 1] = np.nan
        scale, offset = (1.0, 0.0) if trial % 2 == 0 else (1.25, 0.3)
        want = _composed_template_crop(points, box, scale, offset)
        got = crop_template(points, box, scale, offset)
        assert len(want) > 100 and got.dtype == want.dtype == np.float32
        np.testing.assert_array_equal(got, want)
