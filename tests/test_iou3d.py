import numpy as np
import pytest
from shapely.geometry import Polygon

from pcdet_sot.utils.box_utils import boxes_to_corners_3d
from pcdet_sot.utils.iou3d import boxes_iou3d, boxes_iou3d_matrix, boxes_iou_bev


def reference_iou(a, b, use_height=True):
    """Independent exact IoU: shapely polygon intersection of the BEV footprints times the
    vertical overlap."""
    poly_a = Polygon(boxes_to_corners_3d(a[None])[0, :4, :2])
    poly_b = Polygon(boxes_to_corners_3d(b[None])[0, :4, :2])
    inter_area = poly_a.intersection(poly_b).area
    if not use_height:
        union = poly_a.area + poly_b.area - inter_area
        return inter_area / union if union > 0 else 0.0
    overlap_h = max(0.0, min(a[2] + a[5] / 2, b[2] + b[5] / 2) - max(a[2] - a[5] / 2, b[2] - b[5] / 2))
    inter = inter_area * overlap_h
    union = a[3] * a[4] * a[5] + b[3] * b[4] * b[5] - inter
    return inter / union if union > 0 else 0.0


def random_pairs(rng, n):
    """Pairs with overlaps of all amounts: b is a perturbed copy of a (sizes, headings and
    heights all differ), plus a share far apart."""
    a = np.empty((n, 7))
    a[:, 0:2] = rng.uniform(-50, 50, (n, 2))
    a[:, 2] = rng.uniform(-3, 1, n)
    a[:, 3:6] = rng.uniform(0.3, 6.0, (n, 3))
    a[:, 6] = rng.uniform(-np.pi, np.pi, n)
    b = a.copy()
    b[:, 0:2] += rng.normal(0, 1.5, (n, 2))
    b[:, 2] += rng.normal(0, 0.8, n)
    b[:, 3:6] *= rng.uniform(0.5, 1.8, (n, 3))
    b[:, 6] = rng.uniform(-2 * np.pi, 2 * np.pi, n)
    far = rng.random(n) < 0.1
    b[far, 0] += 30.0
    return a, b


def test_random_pairs_match_shapely_reference():
    rng = np.random.default_rng(0)
    a, b = random_pairs(rng, 1500)
    got = boxes_iou3d(a, b)
    ref = np.array([reference_iou(a[i], b[i]) for i in range(len(a))])
    assert np.abs(got - ref).max() <= 1e-6
    # The sample really covers partial overlaps, not only 0 and 1.
    assert ((ref > 0.05) & (ref < 0.95)).sum() > 500
    assert (ref == 0).sum() > 100


def test_bev_random_pairs_match_shapely_reference():
    rng = np.random.default_rng(1)
    a, b = random_pairs(rng, 1000)
    got = boxes_iou_bev(a, b)
    ref = np.array([reference_iou(a[i], b[i], use_height=False) for i in range(len(a))])
    assert np.abs(got - ref).max() <= 1e-6


def test_identical_boxes_give_one():
    rng = np.random.default_rng(2)
    a, _ = random_pairs(rng, 200)
    assert np.array_equal(boxes_iou3d(a, a), np.ones(len(a)))
    assert np.array_equal(boxes_iou_bev(a, a), np.ones(len(a)))


def test_identical_footprint_heading_flipped_by_pi_gives_one():
    a = np.array([[1.0, 2.0, 0.0, 4.0, 1.5, 1.6, 0.4]])
    b = a.copy()
    b[0, 6] += np.pi
    assert boxes_iou3d(a, b)[0] == pytest.approx(1.0, abs=1e-12)


def test_disjoint_boxes_give_zero():
    a = np.array([[0, 0, 0, 2, 2, 2, 0.0],
                  [0, 0, 0, 2, 2, 2, 0.7],   # far in BEV
                  [0, 0, 0, 4, 1, 2, 0.0]])   # BEV circles overlap, rectangles do not
    b = np.array([[10, 0, 0, 2, 2, 2, 0.0],
                  [0, 0, 5, 2, 2, 2, 0.7],   # same footprint, stacked above
                  [2.6, 1.2, 0, 4, 1, 2, np.pi / 2]])
    assert np.array_equal(boxes_iou3d(a, b), np.zeros(3))


def test_touching_boxes_give_zero():
    heading = 0.3
    a = np.array([[5.0, -3.0, 0.2, 4.0, 1.8, 1.5, heading]] * 4)
    b = a.copy()
    direction = np.array([np.cos(heading), np.sin(heading)])
    b[0, :2] += 4.0 * direction                       # share the front face
    b[1, :2] += 1.8 * np.array([-direction[1], direction[0]])  # share a side face
    b[2, 2] += 1.5                                    # share the top face
    b[3, :2] += 4.0 * direction + 1.8 * np.array([-direction[1], direction[0]])  # share an edge
    assert np.array_equal(boxes_iou3d(a, b), np.zeros(4))
    assert np.array_equal(boxes_iou_bev(a[:2], b[:2]), np.zeros(2))
    axis_a = np.array([[0, 0, 0, 2, 2, 2, 0.0], [0, 0, 0, 2, 2, 2, 0.0]])
    axis_b = np.array([[2, 0, 0, 2, 2, 2, 0.0], [2, 2, 0, 2, 2, 2, 0.0]])  # face, corner
    assert np.array_equal(boxes_iou3d(axis_a, axis_b), np.zeros(2))


def test_axis_aligned_hand_cases():
    a = np.array([[0, 0, 0, 2, 2, 2, 0.0],
                  [0, 0, 0, 2, 2, 2, 0.0],
                  [0, 0, 0, 2, 2, 2, 0.0],
                  [0, 0, 0, 4, 2, 2, 0.0]])
    b = np.array([[1, 0, 0, 2, 2, 2, 0.0],          # half along x: 4 / (8 + 8 - 4)
                  [1, 1, 1, 2, 2, 2, 0.0],          # an eighth: 1 / (16 - 1)
                  [0, 0, 0, 1, 1, 1, 0.0],          # nested: 1 / 8
                  [0, 0, 0, 4, 2, 2, np.pi / 2]])   # cross: 2x2x2 / (16 + 16 - 8)
    expected = np.array([4 / 12, 1 / 15, 1 / 8, 8 / 24])
    np.testing.assert_allclose(boxes_iou3d(a, b), expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(boxes_iou_bev(a, b), [2 / 6, 1 / 7, 1 / 4, 4 / 12], rtol=0, atol=1e-12)


def test_square_rotated_45_degrees_in_itself():
    # Unit square vs the same square turned by 45 degrees: the intersection is a regular
    # octagon of area 2 * (sqrt(2) - 1).
    a = np.array([[0, 0, 0, 1, 1, 1, 0.0]])
    b = np.array([[0, 0, 0, 1, 1, 1, np.pi / 4]])
    inter = 2 * (np.sqrt(2) - 1)
    assert boxes_iou3d(a, b)[0] == pytest.approx(inter / (2 - inter), abs=1e-12)


def test_symmetric():
    rng = np.random.default_rng(3)
    a, b = random_pairs(rng, 500)
    np.testing.assert_allclose(boxes_iou3d(a, b), boxes_iou3d(b, a), rtol=0, atol=1e-12)


def test_matrix_agrees_with_pairwise():
    rng = np.random.default_rng(4)
    a, b = random_pairs(rng, 40)
    b = b[:25]
    mat = boxes_iou3d_matrix(a, b)
    assert mat.shape == (40, 25)
    ii, jj = np.meshgrid(np.arange(40), np.arange(25), indexing='ij')
    pairwise = boxes_iou3d(a[ii.ravel()], b[jj.ravel()]).reshape(40, 25)
    assert np.array_equal(mat, pairwise)
    assert (mat > 0).any()


def test_degenerate_boxes_give_zero_not_nan():
    a = np.array([[0, 0, 0, 0, 0, 0, 0.0],
                  [0, 0, 0, 2, 2, 0, 0.0],
                  [0, 0, 0, 0, 2, 2, 0.3]])
    b = np.array([[0, 0, 0, 0, 0, 0, 0.0],
                  [0, 0, 0, 2, 2, 2, 0.0],
                  [0, 0, 0, 2, 2, 2, 0.3]])
    assert np.array_equal(boxes_iou3d(a, b), np.zeros(3))
    assert np.array_equal(boxes_iou_bev(a[:1], b[:1]), np.zeros(1))


def test_empty_input():
    assert boxes_iou3d(np.zeros((0, 7)), np.zeros((0, 7))).shape == (0,)
    assert boxes_iou3d_matrix(np.zeros((0, 7)), np.zeros((3, 7))).shape == (0, 3)


def test_bad_input_is_rejected_with_a_clear_error():
    good = np.zeros((3, 7))
    good[:, 3:6] = 1.0
    with pytest.raises(ValueError, match=r'boxes_a must have shape \(N, 7\).*\(3, 6\)'):
        boxes_iou3d(np.zeros((3, 6)), good)
    with pytest.raises(ValueError, match=r'boxes_b must have shape \(N, 7\).*\(7,\)'):
        boxes_iou3d_matrix(good, np.zeros(7))
    with pytest.raises(ValueError, match='pair up row by row, got 3 and 2'):
        boxes_iou3d(good, good[:2])
    nan = good.copy()
    nan[1, 6] = np.nan
    with pytest.raises(ValueError, match='boxes_b holds a non-finite value at row 1, column 6'):
        boxes_iou_bev(good, nan)
    neg = good.copy()
    neg[2, 4] = -1.0
    with pytest.raises(ValueError, match='boxes_a has a negative size at row 2'):
        boxes_iou3d(neg, good)
