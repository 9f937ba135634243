"""Bootstrap intervals over tracklets (pcdet_sot/tracking/bootstrap.py) against a direct
resampling of the records, done here the slow way."""
import numpy as np
import pytest

from pcdet_sot.tracking.bootstrap import add_intervals, bootstrap_interval, format_intervals, paired_difference
from pcdet_sot.tracking.evaluator import summarize_records
from pcdet_sot.tracking.metrics import precision_auc, success_auc


def _records(seed, num_tracklets=12, category='Car', shift=0.0):
    rng = np.random.default_rng(seed)
    out = []
    for t in range(num_tracklets):
        quality = rng.uniform(0.1, 0.9)
        for k in range(int(rng.integers(3, 40))):
            iou = float(np.clip(quality + shift + rng.normal(0, 0.15), 0, 1))
            out.append({'tracklet': t, 'frame_index': k, 'category': category, 'iou': iou,
                        'distance': float(abs(rng.normal(0, 1.5 * (1 - iou) + 0.05)))})
    return out


def _direct(records, draws, seed, level=0.95, other=None):
    """Resample tracklets with the bootstrap's draws, pool the records, recompute the metrics."""
    keys = sorted({r['tracklet'] for r in records})
    picks = np.random.default_rng(seed).integers(0, len(keys), size=(draws, len(keys)))
    s, p = [], []
    for row in picks:
        chosen = [keys[i] for i in row]
        for side, sign in ((records, 1.0), (other, -1.0)) if other is not None else ((records, 1.0),):
            ious = [r['iou'] for k in chosen for r in side if r['tracklet'] == k]
            dist = [r['distance'] for k in chosen for r in side if r['tracklet'] == k]
            if sign > 0:
                s.append(success_auc(ious))
                p.append(precision_auc(dist))
            else:
                s[-1] -= success_auc(ious)
                p[-1] -= precision_auc(dist)
    q = [50 * (1 - level), 50 * (1 + level)]
    return list(np.percentile(s, q)), list(np.percentile(p, q))


def test_interval_equals_direct_resampling():
    records = _records(0)
    ci = bootstrap_interval(records, draws=200, seed=3)
    s, p = _direct(records, 200, 3)
    np.testing.assert_allclose(ci['success'], s, atol=1e-9)
    np.testing.assert_allclose(ci['precision'], p, atol=1e-9)
    assert ci['tracklets'] == 12 and ci['success'][0] < success_auc([r['iou'] for r in records]) < ci['success'][1]


def test_paired_difference_equals_direct_resampling():
    a, b = _records(1, shift=0.1), _records(1)
    diff = paired_difference(a, b, draws=150, seed=5)
    s, p = _direct(a, 150, 5, other=b)
    np.testing.assert_allclose(diff['success_interval'], s, atol=1e-9)
    np.testing.assert_allclose(diff['precision_interval'], p, atol=1e-9)
    assert diff['success'] == pytest.approx(success_auc([r['iou'] for r in a]) - success_auc([r['iou'] for r in b]))
    # a better tracker on every tracklet: the paired interval is above zero
    assert diff['success_interval'][0] > 0
    same = paired_difference(b, b, draws=50)
    assert same['success'] == 0 and same['success_interval'] == [0.0, 0.0]


def test_paired_difference_needs_the_same_tracklets():
    with pytest.raises(ValueError, match='same tracklets'):
        paired_difference(_records(0), _records(0, num_tracklets=11))


def test_seeded_and_wider_with_fewer_tracklets():
    records = _records(2, num_tracklets=40)
    assert bootstrap_interval(records, seed=1) == bootstrap_interval(records, seed=1)
    few = [r for r in records if r['tracklet'] < 5]
    width = lambda ci: ci['success'][1] - ci['success'][0]  # noqa: E731
    assert width(bootstrap_interval(few)) > width(bootstrap_interval(records))


def test_summary_gains_intervals_per_class_and_by_frame():
    records = _records(4) + [dict(r, tracklet=r['tracklet'] + 100, category='Pedestrian') for r in _records(5)]
    summary = add_intervals(summarize_records(records, ['Car', 'Pedestrian', 'Van']), records, draws=100)
    car = summary['classes']['Car']
    assert car['success_interval'] == bootstrap_interval([r for r in records if r['category'] == 'Car'],
                                                         draws=100)['success']
    assert 'success_interval' not in summary['classes']['Van']  # missing class: no interval
    lo, hi = summary['mean_by_frame']['success_interval']
    assert lo < summary['mean_by_frame']['success'] < hi
    text = format_intervals(summary)
    assert 'Car: Success' in text and 'Pedestrian: Success' in text and '100 draws' in text
