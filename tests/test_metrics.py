import numpy as np
import pytest

from pcdet_sot.tracking.metrics import (TrackingMetrics, format_table, frame_errors, precision_auc,
                                        precision_curve, success_auc, success_curve, summarize)

# Hand rule used below. Success thresholds are t_k = 0.05 k (k = 0..20). A frame whose IoU
# passes t_0..t_K (K < 20) adds a curve that is 1 on K full intervals and falls from 1 to 0 on
# the next one, so its trapezoid area is 0.05 K + 0.025, i.e. Success 5 K + 2.5 (K = 20:
# 100). Precision thresholds are d_k = 0.1 k; a frame first passing at d_J (J >= 1) has area
# 0.1 (20 - J) + 0.05, i.e. Precision 50 * that = 102.5 - 5 J (J = 0: 100, never: 0). Both
# AUCs are linear in the curve, so pooled numbers are the mean of these per-frame values.


def test_all_iou_one_gives_success_100():
    assert success_auc(np.ones(17)) == pytest.approx(100.0, abs=1e-9)


def test_all_iou_half_gives_exact_auc():
    # Fraction is 1 at t = 0, 0.05, ..., 0.5 (11 thresholds, IoU >= t counts) and 0 at
    # t = 0.55 .. 1. Trapezoid with spacing 0.05: 10 full intervals = 0.5, plus the falling
    # interval (1 + 0) / 2 * 0.05 = 0.025, total 0.525 -> Success 52.5.
    thresholds, fraction = success_curve(np.full(9, 0.5))
    assert np.array_equal(fraction, np.r_[np.ones(11), np.zeros(10)])
    assert success_auc(np.full(9, 0.5)) == pytest.approx(52.5, abs=1e-9)


def test_all_iou_zero_still_passes_threshold_zero():
    # Only t = 0 counts: the falling first interval, 0.025 -> 2.5.
    assert success_auc(np.zeros(5)) == pytest.approx(2.5, abs=1e-9)


def test_distances_zero_give_precision_100_and_far_give_0():
    assert precision_auc(np.zeros(8)) == pytest.approx(100.0, abs=1e-9)
    assert precision_auc(np.full(8, 2.5)) == 0.0


def test_distance_on_a_threshold_counts():
    # Distance 1.0 first passes d_10 = 1.0 (<= counts): 102.5 - 50 = 52.5.
    _, fraction = precision_curve([1.0])
    assert np.array_equal(fraction, np.r_[np.zeros(10), np.ones(11)])
    assert precision_auc([1.0]) == pytest.approx(52.5, abs=1e-9)


def test_exact_decimal_values_count_at_their_threshold():
    # Every decimal k/20 (IoU) and k/10 (distance) written as a literal counts at threshold k
    # and not at k + 1 (np.linspace's thresholds are 1 ulp above 0.15, 0.3, ... and miss them).
    for k in range(21):
        iou = float(f'{k * 0.05:.2f}')
        _, fraction = success_curve([iou])
        assert np.array_equal(fraction, np.r_[np.ones(k + 1), np.zeros(20 - k)]), iou
        distance = float(f'{k * 0.1:.1f}')
        _, fraction = precision_curve([distance])
        assert np.array_equal(fraction, np.r_[np.zeros(k), np.ones(21 - k)]), distance
    assert success_auc([0.15]) == pytest.approx(17.5, abs=1e-9)  # K = 3: 5 * 3 + 2.5
    # a hair above 0.7 m first counts at 0.8 m: J = 8 -> 102.5 - 40
    assert precision_auc([np.nextafter(0.7, 1.0)]) == pytest.approx(62.5, abs=1e-9)
    assert precision_auc([0.7]) == pytest.approx(67.5, abs=1e-9)


def test_mixed_frames_are_pooled():
    # IoU 1 -> 100, 0.5 -> K=10 -> 52.5, 0 -> 2.5, 0.32 -> K=6 -> 32.5; mean 46.875.
    assert success_auc([1.0, 0.5, 0.0, 0.32]) == pytest.approx(46.875, abs=1e-9)
    # Distance 0 -> 100, 0.25 -> J=3 -> 87.5, 3.0 -> 0, 1.05 -> J=11 -> 47.5; mean 58.75.
    assert precision_auc([0.0, 0.25, 3.0, 1.05]) == pytest.approx(58.75, abs=1e-9)


def test_pooling_two_tracklets_equals_concatenation():
    metrics = TrackingMetrics(['Car'])
    metrics.add('Car', [1.0, 0.5], [0.0, 0.25])
    metrics.add('Car', [0.0, 0.32], [3.0, 1.05])
    car = metrics.summary()['classes']['Car']
    assert car['frames'] == 4
    assert car['success'] == pytest.approx(46.875, abs=1e-9)
    assert car['precision'] == pytest.approx(58.75, abs=1e-9)


def test_mean_by_frame_and_mean_by_class_differ_on_uneven_classes():
    # Car: 3 perfect frames (100 / 100). Pedestrian: 1 frame, IoU 0 and 3 m off (2.5 / 0).
    summary = summarize({'Car': {'ious': [1.0, 1.0, 1.0], 'distances': [0.0, 0.0, 0.0]},
                         'Pedestrian': {'ious': [0.0], 'distances': [3.0]}})
    assert summary['classes']['Pedestrian']['success'] == pytest.approx(2.5, abs=1e-9)
    by_class, by_frame = summary['mean_by_class'], summary['mean_by_frame']
    assert by_class['success'] == pytest.approx((100 + 2.5) / 2, abs=1e-9)
    assert by_class['precision'] == pytest.approx(50.0, abs=1e-9)
    assert by_class['classes'] == 2
    assert by_frame['success'] == pytest.approx((3 * 100 + 2.5) / 4, abs=1e-9)
    assert by_frame['precision'] == pytest.approx(75.0, abs=1e-9)
    assert by_frame['frames'] == 4


def test_class_without_frames_is_missing_and_left_out_of_the_means():
    metrics = TrackingMetrics(['Car', 'Van', 'Cyclist'])
    metrics.add('Car', [0.5, 0.5], [1.0, 1.0])
    metrics.add('Cyclist', [], [])
    summary = metrics.summary()
    assert summary['missing'] == ['Van', 'Cyclist']
    assert summary['classes']['Van'] == {'success': None, 'precision': None, 'frames': 0}
    assert summary['mean_by_class']['classes'] == 1
    assert summary['mean_by_class']['success'] == pytest.approx(52.5, abs=1e-9)
    assert summary['mean_by_frame']['precision'] == pytest.approx(52.5, abs=1e-9)
    table = format_table(summary)
    assert 'Van' in table and 'missing' in table and '52.50' in table


def test_everything_missing_gives_no_means():
    summary = TrackingMetrics(['Car']).summary()
    assert summary['missing'] == ['Car']
    assert summary['mean_by_class']['success'] is None
    assert summary['mean_by_frame'] == {'success': None, 'precision': None, 'frames': 0}
    assert 'missing' in format_table(summary)


def test_frame_errors_from_boxes():
    gt = np.array([[0, 0, 0, 10, 10, 2, 0.0], [5, 5, 1, 4, 2, 1.5, 0.3]])
    pred = gt.copy()
    pred[0, :3] += [3.0, 4.0, 0.0]  # overlap 7 x 6 x 2 = 84 of union 400 - 84
    ious, distances = frame_errors(pred, gt)
    np.testing.assert_allclose(ious, [84 / 316, 1.0], atol=1e-12)
    np.testing.assert_allclose(distances, [5.0, 0.0], atol=1e-12)
    metrics = TrackingMetrics()
    metrics.add_boxes('Car', pred, gt)
    assert metrics.summary()['classes']['Car']['frames'] == 2


def test_bad_values_are_rejected():
    with pytest.raises(ValueError, match=r'ious\[1\] = 1.2 is outside \[0, 1.0\]'):
        success_auc([0.5, 1.2])
    with pytest.raises(ValueError, match=r'distances\[0\] = nan'):
        precision_auc([np.nan])
    with pytest.raises(ValueError, match='ious is empty'):
        success_auc([])
    with pytest.raises(ValueError, match="class 'Car'"):
        TrackingMetrics().add('Car', [1.0, 1.0], [0.0])
    with pytest.raises(ValueError, match="class 'Van': 2 ious but 1 distances"):
        summarize({'Van': {'ious': [1.0, 1.0], 'distances': [0.0]}})


def test_negative_and_above_one_values_are_rejected_everywhere():
    for bad in (-0.5, -1e-9):
        with pytest.raises(ValueError, match='is outside'):
            success_auc([0.5, bad])
        with pytest.raises(ValueError, match='is outside'):
            precision_auc([bad])
        with pytest.raises(ValueError, match='is outside'):
            TrackingMetrics().add('Car', [bad], [0.0])
        with pytest.raises(ValueError, match='is outside'):
            TrackingMetrics().add('Car', [1.0], [bad])
    with pytest.raises(ValueError, match=r'ious\[0\] = 1.5 is outside'):
        TrackingMetrics().add('Car', [1.5], [0.0])


def test_no_class_at_all_gives_empty_means():
    summary = summarize({})
    assert summary['classes'] == {} and summary['missing'] == []
    assert summary['mean_by_frame'] == {'success': None, 'precision': None, 'frames': 0}
    assert summary['mean_by_class'] == {'success': None, 'precision': None, 'classes': 0}


def test_table_layout():
    """Class column as wide as the longest row name, numbers right-aligned in 9 characters with
    two decimals, a rule under the header and one above the two means."""
    summary = summarize({'Car': {'ious': [0.5, 0.5], 'distances': [1.0, 1.0]}}, ['Car', 'Pedestrian'])
    assert format_table(summary).splitlines() == [
        'class            Success  Precision      frames',
        '-----------------------------------------------',
        'Car                52.50      52.50           2',
        'Pedestrian       missing    missing           0',
        '-----------------------------------------------',
        'mean by class      52.50      52.50   1 classes',
        'mean by frame      52.50      52.50           2']


def test_success_thresholds_are_the_twenty_one_steps_of_0_05():
    thresholds, _ = success_curve([0.5])
    np.testing.assert_array_equal(thresholds * 20, np.arange(21))
    # an IoU between the last two thresholds (0.95, 1] passes 20 of 21: Success 97.5, not 100
    assert success_auc([0.97]) == pytest.approx(97.5, abs=1e-9)
